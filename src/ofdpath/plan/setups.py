"""Whole parts: the setups that reach a part's faces, their patches and programs.

``plan_part(part, selection, config) -> PartPlan``: the faces to finish (a
:class:`ofdpath.surface.select.Selection` of the whole part) are split into setups and patches
(:func:`ofdpath.surface.patches.split_setups`); each patch goes through today's pipeline
(:func:`ofdpath.plan.planner.plan`, its own pattern and strategy) with the whole part, in that
setup's placement, as the obstacle of every collision and gouge check; the patches of a setup
are joined into one program (:func:`ofdpath.machine.gcode.join_programs`). With more than one
setup or patch, every sample of the finished faces is then simulated against the program of
every setup in its own placement (:func:`verify_part`): a sample is as high as the lowest any
setup leaves it, the deepest gouge of any setup counts, and the rapids of every setup.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ofdpath._types import IntArray
from ofdpath.check.verify import GOUGE_BAR_MM, SCALLOP_OK_BAR, verify_moves
from ofdpath.config import PlanConfig
from ofdpath.errors import ConfigError, OfdpathError
from ofdpath.machine.controller_model import predict_time
from ofdpath.machine.gcode import join_programs, read_program
from ofdpath.machine.machines import Machine, load_machine
from ofdpath.plan.planner import plan
from ofdpath.plan.products import Plan, jsonable, rounded
from ofdpath.plan.stages import ProgressFn
from ofdpath.surface.intake import Mesh, place_on_table
from ofdpath.surface.patches import MIN_PATCH_SHARE, Placement, split_setups
from ofdpath.surface.select import Selection, submesh

__all__ = ["PatchPlan", "SetupPlan", "PartPlan", "plan_part", "verify_part", "setup_part",
           "OVERLAP_FACTOR"]

#: Patches overlap across a seam by this many ball radii (the judged samples of a patch end
#: one radius inside its boundary; the overlap takes the neighbour's cut past it).
OVERLAP_FACTOR = 2.0


@dataclass(frozen=True, eq=False)
class PatchPlan:
    """One patch: ``faces`` (the part's faces it finishes, overlap included), its area and
    the plan of today's pipeline on it (``plan.analysis.part`` is the whole part in the
    setup's placement)."""

    faces: IntArray
    area_mm2: float
    plan: Plan


@dataclass(frozen=True, eq=False)
class SetupPlan:
    """One setup: how the part stands (``placement``), the part in that placement (``part``,
    placed on the table), its patches and the one program that runs them (``gcode``, its time
    on the controller model ``time_s``)."""

    index: int
    placement: Placement
    part: Mesh
    patches: tuple[PatchPlan, ...]
    gcode: str
    time_s: float

    @property
    def faces(self) -> IntArray:
        """The part's faces this setup finishes."""
        return np.unique(np.concatenate([p.faces for p in self.patches]))


@dataclass(frozen=True, eq=False)
class PartPlan:
    """A whole part planned: the part (setup 1's placement, on the table), the selection, the
    setups, the faces to finish no setup reaches, the whole-part verification (``verify``:
    plan.json's figures, None without verification), notes and stage timings."""

    part: Mesh
    selection: Selection
    machine: Machine
    config: PlanConfig
    setups: tuple[SetupPlan, ...]
    unreached: IntArray
    verify: dict | None = None
    notes: tuple[str, ...] = ()
    timings_s: dict = field(default_factory=dict)
    intake_options: dict = field(default_factory=dict)

    @property
    def single(self) -> Plan | None:
        """The one patch's plan when one setup with one patch finishes the part (today's
        outputs), else None."""
        if len(self.setups) == 1 and len(self.setups[0].patches) == 1:
            return self.setups[0].patches[0].plan
        return None

    def with_intake_options(self, options: dict) -> "PartPlan":
        setups = tuple(dataclasses.replace(s, patches=tuple(
            dataclasses.replace(p, plan=dataclasses.replace(p.plan, intake_options=options))
            for p in s.patches)) for s in self.setups)
        return dataclasses.replace(self, setups=setups, intake_options=options)

    def part_summary(self) -> dict:
        """The ``part`` object of plan.json: selection, setups, patches, what no setup reaches
        and the whole-part verification."""
        A = self.part.face_areas
        fin = self.selection.faces
        area_fin = float(A[fin].sum())
        setups = []
        for s in self.setups:
            setups.append({
                "id": s.index,
                "placement": s.placement.statement,
                "rotation": jsonable(np.asarray(s.placement.rotation).tolist()),
                "translation_mm": jsonable(s.part.intake.get("translation_mm")),
                "program": "toolpath.nc" if self.single else f"setup{s.index}/toolpath.nc",
                "time_s": rounded(s.time_s, 3),
                "faces": int(len(s.faces)),
                "area_mm2": rounded(float(A[s.faces].sum()), 2),
                "patches": [{
                    "id": k + 1,
                    "faces": int(len(p.faces)),
                    "area_mm2": rounded(p.area_mm2, 2),
                    "strategy": p.plan.program.strategy,
                    "axis_mode": p.plan.program.axes.mode,
                    "time_s": rounded(p.plan.program.time_s, 3),
                    "boundary_loops": int(len(p.plan.analysis.mesh.boundary_loops)),
                    "verify": (p.plan.program.verify.to_json()
                               if p.plan.program.verify is not None else None),
                } for k, p in enumerate(s.patches)],
            })
        return {
            "selection": {"how": self.selection.how, "faces": int(len(fin)),
                          "of": int(len(self.part.F)), "area_mm2": rounded(area_fin, 2),
                          "excluded_faces": int(len(self.selection.excluded)),
                          "excluded_area_mm2": rounded(float(A[self.selection.excluded].sum()), 2)},
            "setups": setups,
            "unreached": {"faces": int(len(self.unreached)),
                          "area_mm2": rounded(float(A[self.unreached].sum()), 2),
                          "share": rounded(float(A[self.unreached].sum()) / area_fin
                                           if area_fin else 0.0, 6)},
            "verify": self.verify,
            "notes": list(self.notes),
        }

    def summary(self) -> dict:
        """plan.json: today's keys of the one patch's plan with a ``part`` object; with several
        setups or patches, the part's keys and its setups."""
        one = self.single
        if one is not None:
            return one.summary() | {"part": jsonable(self.part_summary())}
        m = self.part
        return jsonable({
            "version": 1,
            "mesh": {"path": str(m.path), "vertices": int(len(m.V)), "faces": int(len(m.F)),
                     "bbox_mm": [round(float(x), 4) for x in m.bbox_mm], "intake": m.intake},
            "params": {**self.config.to_dict(), "intake": self.intake_options},
            "machine": self.machine.name,
            "part": self.part_summary(),
            "timings_s": {k: round(float(v), 4) for k, v in self.timings_s.items()},
        })


def setup_part(part: Mesh, placement: Placement, origin: str) -> Mesh:
    """The part turned into a setup's placement and placed on the table (a rotation keeps
    the winding; the rotation is recorded in ``intake["setup_rotation"]``)."""
    R = np.asarray(placement.rotation, float)
    if np.allclose(R, np.eye(3)):
        return place_on_table(part, origin=origin)
    intake = dict(part.intake)
    intake["setup_rotation"] = R.tolist()
    intake.pop("translation_mm", None)
    return place_on_table(Mesh(part.V @ R.T, part.F, part.path, intake), origin="table")


def plan_part(part: Mesh, selection: Selection, config: PlanConfig = PlanConfig(), *,
              progress: ProgressFn | None = None, largest_component: bool = False) -> PartPlan:
    """Plan the selected faces of a whole part in as few setups as reach them.

    ``part``: the whole part (closed or open) placed on the table; ``selection``: its faces to
    finish. One line and :class:`ConfigError` when no setup reaches any selected face.
    """
    import time

    t0 = time.perf_counter()
    machine = load_machine(config.machine)
    tilt = max(abs(float(a)) for a in machine.tilt_limits_deg)
    A = part.face_areas
    finish = np.zeros(len(part.F), bool)
    finish[selection.faces] = True
    r = config.tool.radius_mm
    splits, unreached = split_setups(part.V, part.F, part.face_normals, A, finish,
                                     tilt_max_deg=tilt, overlap_mm=OVERLAP_FACTOR * r)
    total = float(A[finish].sum())
    if not splits:
        raise ConfigError(f"{part.name}: no setup reaches the selected faces ({selection.how}): "
                          f"they face more than {tilt:g} deg away from the tool in every placement")
    notes: list[str] = []
    setups: list[SetupPlan] = []
    lost: list[IntArray] = [unreached]
    timings = {"setups": 0.0}
    for sf in splits:
        index = len(setups) + 1
        part_s = setup_part(part, sf.placement, config.origin if index == 1 else "table")
        patches: list[PatchPlan] = []
        for k, faces in enumerate(sf.patches):
            area = float(A[faces].sum())
            if len(sf.patches) > 1 and area < MIN_PATCH_SHARE * total:
                lost.append(np.intersect1d(faces, sf.own))
                notes.append(f"setup {index}: a patch of {len(faces)} faces ({area:.1f} mm2) is "
                             "too small to plan on its own; left unfinished")
                continue
            sub = submesh(part_s, faces, name=f"{part.name} setup {index} patch {k + 1}",
                          largest_component=True)
            try:
                p = plan(sub, config, progress=progress, part=part_s)
            except OfdpathError as exc:
                if len(splits) == 1 and len(sf.patches) == 1:
                    raise
                lost.append(np.intersect1d(faces, sf.own))
                notes.append(f"setup {index} patch {k + 1} ({len(faces)} faces): not planned: {exc}")
                continue
            for key, v in p.timings_s.items():
                timings[key] = timings.get(key, 0.0) + float(v)
            patches.append(PatchPlan(faces=faces, area_mm2=area, plan=p))
        if not patches:
            continue
        if len(patches) == 1:
            gcode = patches[0].plan.program.gcode
            t_s = patches[0].plan.program.time_s
        else:
            gcode = join_programs([p.plan.program.gcode for p in patches],
                                  [f"patch {j + 1}: {p.plan.program.strategy}, {len(p.faces)} faces"
                                   for j, p in enumerate(patches)])
            t_s = float(predict_time(gcode, machine).time_s)
        setups.append(SetupPlan(index=index, placement=sf.placement, part=part_s,
                                patches=tuple(patches), gcode=gcode, time_s=t_s))
    if not setups:
        raise ConfigError(f"{part.name}: no patch of the selected faces ({selection.how}) could "
                          "be planned: " + "; ".join(notes))
    done = np.unique(np.concatenate([s.faces for s in setups]))
    unreached = np.setdiff1d(np.unique(np.concatenate(lost)), done)
    out = PartPlan(part=part, selection=selection, machine=machine, config=config,
                   setups=tuple(setups), unreached=unreached, notes=tuple(notes))
    if out.single is not None:
        v = out.single.program.verify
        whole = _figures(v.to_json(), v.passed) if v is not None else None
    elif config.verify:
        whole = verify_part(out)
    else:
        whole = None
    if whole is not None:
        # The share of the area to finish that some setup reaches (its faces within the tilt
        # range in that setup's placement).
        whole["reachable_share"] = rounded(1.0 - float(A[unreached].sum()) / total, 6)
    timings["total"] = time.perf_counter() - t0
    return dataclasses.replace(out, verify=whole, timings_s=timings)


def _figures(d: dict, passed: bool) -> dict:
    return {k: d[k] for k in ("max_scallop_mm", "scallop_ok_fraction", "uncut_fraction",
                              "max_gouge_mm", "gouge_fraction", "rapid_contacts",
                              "a_limit_violations", "samples") if k in d} | {"passed": bool(passed)}


def verify_part(pp: PartPlan) -> dict:
    """Every sample of the finished faces against every setup's program in its own placement.

    The samples are drawn once on the faces the setups finish (the same faces, the same
    seed, in each placement: the same points turned with the part); a sample's residual height
    is the lowest any setup leaves; gouges are the deepest of any setup (its ball centres
    against every face of the part), rapid contacts and tilt violations add up. The scallop
    bar is judged on the samples every placement finds reachable and at least r from the
    boundary of the finished faces.
    """
    cfg = pp.config
    fin = np.unique(np.concatenate([s.faces for s in pp.setups]))
    res = None
    judged = None
    max_gouge, rapids, a_viol, gouge_n = 0.0, 0, 0, None
    first_points = None
    for s in pp.setups:
        V, F = s.part.V, s.part.F
        sub = Mesh(V, F[fin], s.part.path, {})
        moves = read_program(s.gcode, pp.machine, name=f"setup {s.index}")
        v = verify_moves(sub.V, sub.F, sub.vertex_normals, moves.joints, moves.rapid,
                         tool=cfg.tool, machine=pp.machine, samples=cfg.verify_samples,
                         seed=cfg.seed, obstacle=(V, F))
        if first_points is None:
            first_points = v.points
            res = v.residual.copy()
            judged = v.reachable & v.counted
            counted = v.counted
            ball = v.reachable & v.counted
        else:
            # The same samples turned with the part: back into setup 1's placement.
            R = np.asarray(s.placement.rotation, float)
            t = s.part.V[0] - R @ pp.setups[0].part.V[0]
            same = len(v.points) == len(first_points)
            if same:
                back = (v.points - t) @ R
                match = np.linalg.norm(back - first_points, axis=1) < 1e-6 * (1 + np.abs(back).max())
            if not same or match.mean() < 0.99:
                raise ConfigError("whole-part verification: the placements drew different samples")
            res = np.minimum(res, v.residual)
            judged &= v.reachable & match
        max_gouge = max(max_gouge, v.max_gouge_mm)
        rapids += v.rapid_contacts
        a_viol += v.a_limit_violations
        g = v.residual < -GOUGE_BAR_MM
        gouge_n = g if gouge_n is None else (gouge_n | g)
    h = cfg.tool.scallop_mm
    rj = res[judged]
    fin_ok = np.isfinite(rj)
    ok = float(np.count_nonzero(rj <= h + 1e-9) / len(rj)) if len(rj) else 0.0
    passed = (len(rj) >= 200 and ok >= SCALLOP_OK_BAR and max_gouge <= GOUGE_BAR_MM
              and rapids == 0 and a_viol == 0)
    return {
        "max_scallop_mm": rounded(float(rj[fin_ok].max()) if fin_ok.any() else 0.0, 6),
        "scallop_ok_fraction": rounded(ok, 6),
        "uncut_fraction": rounded(float(np.count_nonzero(~fin_ok) / len(rj)) if len(rj) else 0.0, 6),
        "max_gouge_mm": rounded(max_gouge, 6),
        "gouge_fraction": rounded(float(np.count_nonzero(gouge_n[counted]) / max(1, counted.sum())), 6),
        "rapid_contacts": int(rapids),
        "a_limit_violations": int(a_viol),
        "samples": int(len(res)),
        "judged_samples": int(len(rj)),
        # SPEC 5's reach: the ball at p + (r + h) n meets no other face (narrow crevices fail
        # it in every placement), over the samples at least r from the finished faces' edge.
        "ball_reachable_fraction": rounded(float(ball.sum() / max(1, counted.sum())), 6),
        "passed": bool(passed),
    }
