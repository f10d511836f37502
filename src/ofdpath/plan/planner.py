"""``plan(mesh, config) -> Plan``: the only place where the stages meet.

intake (done by the caller) -> :func:`analyse` (curvature, flattening, feed directions,
orientation field, detection, regions) -> the candidates' tracks (:func:`make_tracks`) ->
:func:`realise` (tool axes, cutter location, kinematics, time, G-code) -> verification and
:func:`settle_spacing` -> the program kept.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ofdpath.check.verify import GOUGE_BAR_MM, prepare_samples
from ofdpath.config import MAX_CC_POINTS, PlanConfig
from ofdpath.errors import ConfigError, MeshError
from ofdpath.field.ofd import flat_strip_width
from ofdpath.field.regions import dominant_angle_deg
from ofdpath.machine.machines import Machine, load_machine
from ofdpath.plan.analyse import analyse
from ofdpath.plan.candidates import auto_candidates, make_tracks, needs_square_map, planar_angle
from ofdpath.plan.products import Analysis, Plan, Program, rounded
from ofdpath.plan.realise import realise, verified
from ofdpath.plan.settle import settle_spacing
from ofdpath.plan.stages import ProgressFn, StageTimer
from ofdpath.plan.workers import fork_map, jobs
from ofdpath.surface.intake import Mesh, place_on_table
from ofdpath.surface.proximity import ray_mesh, support_points
from ofdpath.surface.select import translate

__all__ = ["plan", "prepare", "check_fits", "choose", "tracks_for", "QUICK_MARGIN", "SETTLE_MARGIN",
           "SETTLE_MAX", "QUICK_FLOOR", "QUICK_COST"]

# Candidates whose quick estimate is within this factor of the fastest are planned in full.
# The quick program (no collision swing, no centre-segment refinement) runs short of the full
# one where the table turns a lot: camelhead --fit 60, sfc 666 s quick / 961 s full,
# iso-scallop 878 / 1019 s; the margin covers that spread.
QUICK_MARGIN = 1.35
# After the choice, runners-up whose time is within this factor of the fastest settled
# program are settled as well, at most SETTLE_MAX programs in all (a rest pass may cost a
# candidate its lead: on nefertiti iso-scallop's 161.6 s became 196.4 s, iso-planar's 188.4 s
# became 180.6 s).
SETTLE_MARGIN = 1.1
SETTLE_MAX = 3
#: The least a program's full time can be, as a share of its quick estimate, per axis mode.
#: A candidate whose bound (quick time x this) already exceeds the time it must beat is not
#: planned in full: it could be neither chosen nor settled. bench/quick_bounds.py on the
#: shared meshes (demo, crown, nefertiti, inspired_mesh) found full / quick of 0.9996-1.1605
#: (min-rotation, 13 programs), 1.0021-1.1065 (normal, 4), 0.9996-1.0939 (indexed, 4): the
#: collision check and the refinement the quick estimate leaves out add time, almost never
#: take any. The floors leave 5 % below the smallest.
QUICK_FLOOR = {"min-rotation": 0.95, "normal": 0.95, "indexed": 0.95}
#: What a candidate's tracks and quick program cost, against a zigzag's (CPU seconds on the
#: 1M-triangle bench field, bench/bench_plan.py): the worker processes take the costliest
#: first (iso-planar weighs every angle of PLANAR_ANGLES_DEG). Only the order of the work.
QUICK_COST = {"iso-planar": 7.0, "regions": 7.0, "offset": 3.0, "iso-scallop": 2.5,
              "radial": 2.0, "sfc": 2.0}


def plan(mesh: Mesh, config: PlanConfig = PlanConfig(), *, progress: ProgressFn | None = None,
         also: tuple[str, ...] = (), part: Mesh | None = None) -> Plan:
    """Run the whole pipeline on an intake-validated mesh (part coordinates, +Z toward the tool).

    The mesh is placed on the table (bounding-box bottom centre at the pivot) unless
    ``config.origin == "as-is"``. With ``strategy="auto"`` the candidates of
    :func:`auto_candidates` are each planned and timed (eq 2.8-2.9) and the fastest is kept
    (:func:`choose`). The kept program is verified by simulation and settled
    (:func:`settle_spacing`). ``also`` names strategies a caller will ask for tracks of later
    (``compare``), so that the analysis holds what they need. ``part``: the whole part when
    ``mesh`` is a selection of its faces (same coordinates); it is placed on the table and
    ``mesh`` moved with it, and the tool must not hit any of its faces.
    """
    timings: dict[str, float] = {}
    stage = StageTimer(timings, progress)
    analysis = prepare(mesh, config, also=also, stage=stage, part=part)
    program, candidates, notes = choose(analysis, stage)
    return Plan(analysis=analysis, program=program, candidates=tuple(candidates),
                notes=tuple(notes), timings_s=timings)


def prepare(mesh: Mesh, config: PlanConfig = PlanConfig(), *, also: tuple[str, ...] = (),
            stage: StageTimer | None = None, part: Mesh | None = None) -> Analysis:
    """The machine loaded, the mesh placed on the table and analysed: everything
    :func:`plan` does before the first track. ``also``, ``part``: as in :func:`plan`."""
    stage = stage or StageTimer()
    with stage("setup"):
        machine = load_machine(config.machine)
        check_fits(mesh if part is None else part, config, machine)
        if part is None:
            mesh = place_on_table(mesh, origin=config.origin)
        else:
            placed = place_on_table(part, origin=config.origin)
            mesh = translate(mesh, placed.V[0] - part.V[0])
            part = placed
    return analyse(mesh, config, machine, stage=stage,
                   square=needs_square_map((config.strategy, *also)), part=part)


def check_fits(mesh: Mesh, config: PlanConfig, machine: Machine) -> None:
    """Refuse, before any stage runs, a part the machine cannot hold or the planner cannot
    hold in memory: a part longer than the machine's longest axis travel (when its file gives
    ``[travel_mm]``), a ball wider than the part, and a strip so narrow for the part that the
    tracks would need more than :data:`~ofdpath.config.MAX_CC_POINTS` CC points (the part's
    area over the flat strip width ``sqrt(8 h r)`` and the CC step).

    Raises
    ------
    ConfigError
        The message names the option or the machine and the limit.
    """
    size = float(mesh.bbox_mm.max())
    if machine.travel_mm is not None:
        span = machine.travel_mm[:, 1] - machine.travel_mm[:, 0]
        k = int(np.argmax(span))
        if size > span[k]:
            raise ConfigError(f"{mesh.name}: the part is {size:.1f} mm across, longer than the "
                              f"longest axis travel of machine {machine.name!r} "
                              f"({'XYZ'[k]}, {span[k]:g} mm)")
    tool = config.tool
    if 2.0 * tool.radius_mm > size:
        opt, what = ("--tool-radius", "ball") if tool.is_ball else ("--tool", "cutter")
        raise ConfigError(f"{opt}: a {2 * tool.radius_mm:g} mm {what} is wider than the "
                          f"part {mesh.name} ({size:.3g} mm across)")
    w = flat_strip_width(tool)
    step = config.max_step_mm if config.max_step_mm is not None else min(2.0, 2.0 * w)
    estimate = mesh.area_mm2 / (w * step)
    if estimate > MAX_CC_POINTS:
        what = (f"--max-step {config.max_step_mm:g}" if config.max_step_mm is not None else
                f"--scallop {tool.scallop_mm:g} with --tool {tool.label()}")
        raise ConfigError(f"{what}: "
                          f"a {w:.3g} mm strip over {mesh.name} ({mesh.area_mm2:.4g} mm²) needs "
                          f"about {estimate:.3g} CC points, more than the {MAX_CC_POINTS:.0e} "
                          "the planner holds (a larger --scallop or --max-step)")


def tracks_for(analysis: Analysis, strategy: str, alpha_deg: float | None, stage: StageTimer):
    """``(alpha_deg, Toolpath)`` of one candidate; iso-planar without an angle gets the one
    :func:`planar_angle` chooses."""
    if strategy == "iso-planar" and alpha_deg is None:
        return planar_angle(analysis, stage)
    with stage("tracks"):
        return alpha_deg, make_tracks(analysis, strategy, alpha_deg)


def choose(analysis: Analysis, stage: StageTimer) -> tuple[Program, list[dict], list[str]]:
    """The program to keep, the candidate rows of plan.json and the notes.

    With ``auto``: every candidate is ranked by a quick estimate; those within
    :data:`QUICK_MARGIN` of the fastest are carried through the full stages (collisions,
    centre-segment refinement, kinematic error); the other multi-axis modes are weighed on the
    fastest one's tracks; the runners-up within :data:`SETTLE_MARGIN` are verified and settled
    too (at most :data:`SETTLE_MAX`), and the fastest that meets both bars is kept.
    """
    config, det = analysis.config, analysis.detection
    notes: list[str] = []
    candidates: list[dict] = []
    if config.strategy == "auto":
        cands = auto_candidates(analysis)
        if config.angle_deg is not None:
            cands = [(s, config.angle_deg if s == "zigzag" else a) for s, a in cands]
        if det.pattern == "none":
            notes.append("no template matched within the threshold: auto weighed the "
                         "nearest template's strategy and zigzag along/across the field")
    else:
        a = config.angle_deg
        if a is None and config.strategy == "zigzag":
            a = det.alpha_deg if det.alpha_deg is not None else dominant_angle_deg(analysis.field)
        cands = [(config.strategy, a)]

    if len(cands) > 1 and jobs() > 1:
        _warm(analysis)
    full: dict[int, Program] = {}
    lazy: list[_Lazy] = []
    # auto also weighs the other multi-axis modes on the fastest program's tracks (below).
    weigh_modes = config.strategy == "auto" and config.axis == "min-rotation" and config.tool.is_ball
    ahead_of: _Lazy | None = None
    best_l: _Lazy | None = None
    if len(cands) == 1:
        alpha, tp = tracks_for(analysis, *cands[0], stage)
        best = realise(analysis, tp, cands[0][0], alpha, stage, verify=False)
    else:
        def quick_one(cand, st: StageTimer) -> Program:
            alpha, tp = tracks_for(analysis, *cand, st)
            return realise(analysis, tp, cand[0], alpha, st, verify=False, quick=True)

        # The candidates' tracks and quick programs in worker processes, the costliest first;
        # meanwhile the ray scene and the verification's samples, which the full programs
        # and the settling read, are made here for the later workers to inherit.
        quick = [(q, q.toolpath) for q in fork_map(quick_one, cands, stage,
                                                   cost=lambda c: QUICK_COST.get(c[0], 1.0),
                                                   meanwhile=lambda: _warm_full(analysis))]
        order = sorted(range(len(quick)), key=lambda i: quick[i][0].time_s)
        t_best = quick[order[0]][0].time_s
        finalists = [i for i in order if quick[i][0].time_s <= QUICK_MARGIN * t_best][:4]
        # The finalists are planned in full in the order of their bounds, and only those that
        # may still be the fastest (a bound at most the fastest full time so far): the others
        # cannot be chosen here, and are planned in full later only if the settling reaches
        # them (_next_to_settle).
        lazy = [_Lazy(analysis, stage, quick[i][0], quick[i][1], row_at=i) for i in finalists]
        if weigh_modes and jobs() > 1:
            # The finalist planned in full first (the smallest bound) is most often the
            # fastest: its full program and the other axis modes' estimates on its tracks are
            # made side by side ahead (used below where it is the fastest).
            ahead_of = min(lazy, key=lambda e: e.bound)
            got = fork_map(lambda job, st: _ahead(ahead_of, job, st), (None, *OTHER_MODES),
                           stage, cost=lambda job: 3.0 if job is None else 1.0)
            ahead_of.ahead = got[0]
            mode_estimates = dict(zip(OTHER_MODES, got[1:]))
        best_l = _fastest(lazy)
        full = {i: e.full for i, e in zip(finalists, lazy) if e.full is not None}
        bi = finalists[lazy.index(best_l)]
        best = best_l.full
        for i, (qp, _) in enumerate(quick):
            row = (full[i] if i in full else qp).row()
            row["estimate"] = i not in full
            row["chosen"] = i == bi
            if i not in full:
                for k in ("max_scallop_mm", "scallop_ok_fraction", "max_gouge_mm"):
                    row.pop(k, None)
            candidates.append(row)

    others: list[_Lazy] = []
    if weigh_modes:
        # auto also weighs the other multi-axis modes on the chosen tracks (3-axis "fixed"
        # is left to an explicit --axis: it leaves steep walls unreachable): each estimated
        # first, planned in full where its bound does not exceed the chosen program's time.
        # A flat or bull-nose cutter has one axis mode (its axis follows the lead): the
        # others would be the chosen program again.
        modes = OTHER_MODES
        if ahead_of is not None and best_l is ahead_of:
            estimates = [mode_estimates[m] for m in modes]
        else:
            estimates = fork_map(lambda m, st: realise(analysis, best.toolpath, best.strategy,
                                                       best.alpha_deg, st, verify=False,
                                                       quick=True, axis_mode=m), modes, stage)
        others = [_Lazy(analysis, stage, q, best.toolpath, axis_mode=m,
                        row_at=len(candidates) + j)
                  for j, (m, q) in enumerate(zip(modes, estimates))]
        for o in others:
            if o.bound <= best.time_s:
                o.realise()
        fastest = min([best] + [o.full for o in others if o.full is not None],
                      key=lambda p: p.time_s)
        for o in others:
            candidates.append(o.row() | {"chosen": False})
        if fastest is not best:
            for c in candidates:
                c["chosen"] = (c["strategy"] == fastest.strategy and c["axis_mode"] == fastest.axes.mode
                               and c["time_s"] == rounded(fastest.time_s, 2))
            best = fastest

    if not config.verify:
        return best, candidates, notes
    # Settling may change a program's time either way (a rest pass, a tightened or widened
    # spacing): the runners-up within SETTLE_MARGIN of the fastest settled program are
    # settled too (at most SETTLE_MAX programs), and the fastest that meets both bars is kept.
    # They are taken in the order of their full times; a program only estimated so far is
    # planned in full when its bound says it may come next (_next_to_settle).
    if config.strategy == "auto":
        pool = lazy + others if len(cands) > 1 else [_Lazy.of(best)] + others
    else:
        pool = [_Lazy.of(best)]

    def settle_one(p: Program, st: StageTimer) -> tuple[Program, list[str]]:
        p = verified(analysis, p, st)
        if p.verify.evidence_problem is not None:
            # The judged samples depend on the surface, the ball and the samples, not on the
            # program: no other candidate can do better, and a pass on no evidence is no pass.
            raise MeshError(f"{analysis.mesh.name}: the simulated program cannot be verified: "
                            f"{p.verify.evidence_problem}; nothing written")
        return settle_spacing(analysis, p, st)

    def plan_and_settle(e: _Lazy, st: StageTimer) -> tuple[Program, tuple[Program, list[str]]]:
        e.stage = st
        p = e.realise()
        return p, settle_one(p, st)

    # The programs the loop below is likely to settle are planned in full and settled side by
    # side first, each in a worker process; the loop then takes their results where it
    # reaches them (and drops the others), so that what it chooses, and the rows it reports
    # as planned in full, are those of settling one after the other.
    ahead: dict[int, tuple[Program, list[str]]] = {}
    likely = _likely_settled(pool)
    if len(likely) > 1 and jobs() > 1:
        _warm_full(analysis)    # (made during the candidates' weighing: found, not made)
        for e, (p, r) in zip(likely, fork_map(plan_and_settle, likely, stage)):
            if e.full is None:
                e.ahead = p
            ahead[id(e.full or p)] = r
    settled: list[tuple[Program, list[str]]] = []
    seen: list[Program] = []
    while len(seen) < SETTLE_MAX:
        done = [q for q, _ in settled if q.verify.passed]
        bar = SETTLE_MARGIN * min(q.time_s for q in done) if done else np.inf
        p = _next_to_settle(pool, bar)
        if p is None:
            break
        # Another axis mode may give the very same program (on a gentle surface indexed
        # and min-rotation both keep the axis vertical): settle it once.
        if any(q.strategy == p.strategy and q.joints.shape == p.joints.shape
               and np.array_equal(q.joints, p.joints) for q in seen):
            continue
        seen.append(p)
        if p.time_s > bar:
            break
        settled.append(ahead.pop(id(p)) if id(p) in ahead else settle_one(p, stage))
    if lazy or others:
        # The rows of the programs the settling planned in full.
        for e in lazy + others:
            if e.full is not None and e.row_at is not None:
                candidates[e.row_at] = e.row() | {"chosen": candidates[e.row_at]["chosen"]}
    ok = [sn for sn in settled if sn[0].verify.passed] or settled[:1]
    best, snotes = min(ok, key=lambda sn: sn[0].time_s)
    notes.extend(snotes)
    if len(settled) > 1:
        notes.append(
            "auto: settled " + ", ".join(
                f"{q.strategy} ({q.axes.mode}) {q.time_s:.1f} s"
                + ("" if q.verify.passed else " [misses a bar]") for q, _ in settled)
            + f"; kept {best.strategy} ({best.axes.mode})")
        for c in candidates:
            c["chosen"] = (c["strategy"] == best.strategy and c["axis_mode"] == best.axes.mode
                           and c["angle_deg"] == rounded(best.alpha_deg, 2))
    v = best.verify
    if v.max_gouge_mm > GOUGE_BAR_MM or v.rapid_contacts:
        # Never hand out a program the simulation finds cutting into the part.
        what = [f"gouges {v.max_gouge_mm:.3f} mm (bar {GOUGE_BAR_MM:g} mm) on "
                f"{100 * v.gouge_fraction:.2f} % of the surface"] if v.max_gouge_mm > GOUGE_BAR_MM else []
        if v.rapid_contacts:
            what.append(f"{v.rapid_contacts} rapid moves touch the part")
        raise MeshError(f"{analysis.mesh.name}: the simulated {best.strategy} program "
                        f"{' and '.join(what)}: nothing written (parts of the surface face "
                        "away from the tool; try another --tool-side)")
    return best, candidates, notes


def _warm(analysis: Analysis) -> None:
    """Build, before the planner forks its workers, what most of them would otherwise each
    build again for themselves (each is built once and then read): the parameter map's face
    gradient operator and vertex-face table (the level-set and iso-scallop generators) and
    the faces' smallest normal curvature (iso-scallop widths); the part's hull vertices
    (retract heights)."""
    smap = analysis.smap
    smap.gradient_operator
    smap.vertex_faces
    support_points(analysis.obstacle.V, analysis.obstacle.F)
    if analysis.tool_axis is None:
        analysis.face_kappa_min


def _warm_full(analysis: Analysis) -> None:
    """What the full programs and their verification read, built once for the workers that
    plan and settle them: the part's ray scene (the collision check, the wall thickness) and
    the verification's judged samples."""
    config = analysis.config
    if config.collision_check or config.verify:
        ray_mesh(analysis.obstacle.V, analysis.obstacle.F)
    if config.verify:
        prepare_samples(analysis.mesh, tool=config.tool, samples=config.verify_samples,
                        seed=config.seed, part=analysis.part)


#: The axis modes auto weighs on the fastest program's tracks besides min-rotation.
OTHER_MODES = ("normal", "indexed")


def _ahead(e: "_Lazy", job: str | None, st: StageTimer) -> Program:
    """In a worker: the entry's full program (``job`` None) or the quick program of axis mode
    ``job`` on its tracks."""
    if job is None:
        e.stage = st
        return e.realise()
    q = e.quick
    return realise(e.analysis, e.tracks, q.strategy, q.alpha_deg, st, verify=False, quick=True,
                   axis_mode=job)


class _Lazy:
    """A candidate program known by its quick estimate, planned in full on demand.

    ``bound`` is its full time once planned, before that the least its full time can be
    (:data:`QUICK_FLOOR` of its axis mode times the quick time). ``row_at``: its row in the
    candidate rows."""

    def __init__(self, analysis: Analysis | None, stage: StageTimer | None, quick: Program | None,
                 tracks, *, axis_mode: str | None = None, row_at: int | None = None,
                 full: Program | None = None) -> None:
        self.analysis, self.stage, self.quick, self.tracks = analysis, stage, quick, tracks
        self.axis_mode, self.row_at, self.full = axis_mode, row_at, full
        self.taken = False
        # The full program, when a worker planned it ahead (see choose): realise() takes it.
        self.ahead: Program | None = None

    @classmethod
    def of(cls, prog: Program) -> "_Lazy":
        return cls(None, None, None, prog.toolpath, full=prog)

    @property
    def bound(self) -> float:
        if self.full is not None:
            return self.full.time_s
        return QUICK_FLOOR.get(self.quick.axes.mode, 0.0) * self.quick.time_s

    def realise(self) -> Program:
        if self.full is None and self.ahead is not None:
            self.full, self.ahead = self.ahead, None
        elif self.full is None:
            q = self.quick
            self.full = realise(self.analysis, self.tracks, q.strategy, q.alpha_deg, self.stage,
                                verify=False, axis_mode=self.axis_mode)
        return self.full

    def row(self) -> dict:
        if self.full is not None:
            return self.full.row() | {"estimate": False}
        row = self.quick.row() | {"estimate": True}
        for k in ("max_scallop_mm", "scallop_ok_fraction", "max_gouge_mm"):
            row.pop(k, None)
        return row


def _fastest(entries: list[_Lazy]) -> _Lazy:
    """The entry with the smallest full time (the first of equals), planning in full only
    those whose bound does not exceed the fastest full time found so far."""
    best: _Lazy | None = None
    for e in sorted(entries, key=lambda e: e.bound):
        if best is not None and e.bound > best.full.time_s:
            break
        e.realise()
        if best is None or e.full.time_s < best.full.time_s or (
                e.full.time_s == best.full.time_s and entries.index(e) < entries.index(best)):
            best = e
    return best


def _likely_settled(pool: list[_Lazy]) -> list[_Lazy]:
    """The entries of ``pool`` the settling loop of :func:`choose` is likely to take first,
    in its order: by their bounds (:attr:`_Lazy.bound`), those within :data:`SETTLE_MARGIN`
    of the first, one of programs planned with the same joints, at most :data:`SETTLE_MAX`.
    Whether the loop takes the second and third depends on the first's settled time: this is
    a guess, which changes what is computed ahead, never the choice."""
    out: list[_Lazy] = []
    for _, k in sorted((e.bound, k) for k, e in enumerate(pool) if not e.taken):
        e = pool[k]
        if out and e.bound > SETTLE_MARGIN * out[0].bound:
            break
        p = e.full
        if p is not None and any(
                q.full is not None and q.full.strategy == p.strategy
                and q.full.joints.shape == p.joints.shape
                and np.array_equal(q.full.joints, p.joints) for q in out):
            continue
        out.append(e)
        if len(out) == SETTLE_MAX:
            break
    return out


def _next_to_settle(pool: list[_Lazy], bar: float) -> Program | None:
    """The program of ``pool`` with the smallest full time among those not taken yet (the
    first of equals), taken; None when none is left or when every one left has a bound above
    ``bar`` (none of them would be settled). Entries are planned in full only where their
    bound says they may come first."""
    while True:
        left = [(e.bound, k) for k, e in enumerate(pool) if not e.taken]
        if not left:
            return None
        _, k = min(left)
        e = pool[k]
        if e.full is None:
            if e.bound > bar:
                return None
            e.realise()
            continue
        e.taken = True
        return e.full
