"""``plan(mesh, config) -> Plan``: the only place where the stages meet.

intake (done by the caller) -> curvature -> flattening -> feed directions -> orientation field
-> pattern detection -> tracks -> tool axes -> kinematics -> G-code -> time -> verification.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field as dc_field
from typing import Any, Callable

import numpy as np

from ofdpath.config import PlanConfig
from ofdpath.errors import ConfigError, MachineError, MeshError
from ofdpath.check.verify import GOUGE_BAR_MM, SCALLOP_OK_BAR  # the quality bar, kept with the simulation

# Detected pattern -> track strategy (SPEC §1).
PATTERN_STRATEGY = {"curl": "contour", "spiral": "spiral", "star": "radial", "shear": "zigzag"}

ProgressFn = Callable[[str], None]


@dataclass
class Plan:
    """Everything one run produced; arrays stay in memory, ``summary()`` goes to plan.json."""

    mesh: Any
    config: PlanConfig
    machine: Any
    curvature: Any = None
    flattening: Any = None
    smap: Any = None
    feed: Any = None
    field: Any = None
    detection: Any = None
    strategy: str = ""
    alpha_deg: float | None = None
    toolpath: Any = None
    axes: Any = None
    cc: Any = None
    normal: Any = None
    axis: Any = None
    centre: Any = None
    track: Any = None
    link: Any = None
    joints: Any = None
    timing: Any = None
    program: str = ""
    safe_z_mm: float = 0.0
    verify: Any = None
    candidates: list = dc_field(default_factory=list)
    timings_s: dict = dc_field(default_factory=dict)
    notes: list = dc_field(default_factory=list)
    intake_options: dict = dc_field(default_factory=dict)
    chosen: Any = None
    regions: list = dc_field(default_factory=list)
    _distance: Any = None
    _floor: Any = None

    @property
    def distance(self):
        """Closest-point queries on the design surface (built once)."""
        if self._distance is None:
            from ofdpath.surface.proximity import MeshDistance

            self._distance = MeshDistance(self.mesh.V, self.mesh.F)
        return self._distance

    @property
    def time_floor_s(self) -> float:
        """Lower bound of the cutting time of any program on this surface
        (:func:`timing.time_floor` of the feed field), s."""
        if self._floor is None:
            from ofdpath.machine.timing import time_floor

            self._floor = time_floor(self.mesh.V, self.mesh.F, self.feed.mrr)
        return self._floor

    def summary(self) -> dict:
        det = self.detection
        tp = self.timing
        m = self.mesh
        out = {
            "version": 1,
            "mesh": {
                "path": str(m.path),
                "vertices": int(len(m.V)),
                "faces": int(len(m.F)),
                "bbox_mm": [round(float(x), 4) for x in m.bbox_mm],
                "intake": _jsonable(m.intake),
            },
            "params": _jsonable({**self.config.to_dict(), "intake": self.intake_options}),
            "machine": self.machine.name,
            "pattern": {
                "name": det.pattern,
                "alpha_deg": _r(det.alpha_deg),
                "beta_deg": _r(getattr(det, "beta_deg", None)),
                "centre_xy": _jsonable(getattr(det, "centre_xy", None)),
                "distances": {k: _r(v, 5) for k, v in det.distances.items()},
            },
            "strategy": self.strategy,
            "strategy_angle_deg": _r(self.alpha_deg),
            "candidates": self.candidates,
            "regions": ([{"id": i, **_jsonable(r)} for i, r in enumerate(self.toolpath.meta["regions"])]
                        if self.strategy == "regions" else
                        [{"id": 0, "pattern": det.pattern, "strategy": self.strategy,
                          "faces": int(len(m.F))}]),
            "regions_found": [{"pattern": r.pattern, "strategy": r.strategy,
                               "area_frac": _r(r.area_frac, 3), "alpha_deg": _r(r.alpha_deg, 2)}
                              for r in self.regions],
            "flatten": {
                "method": self.flattening.method,
                "boundary": self.flattening.boundary,
                "flipped": int(self.flattening.flipped),
                "angle_distortion_p95": _r(self.flattening.angle_distortion_p95),
            },
            "feed_directions": {
                "mode": self.feed.mode,
                "no_fit_vertices": int(self.feed.n_no_fit),
                "isotropic_fraction": _r(float(np.mean(self.feed.isotropic)), 4),
                "strip_width_mm_p50": _r(float(np.nanmedian(self.feed.w_mm)), 4),
            },
            "tool_axis": self.axes.summary(),
            "cutter_location": {
                "lifted_points": int(np.sum(self.chosen.lift_mm > 0)),
                "max_lift_mm": _r(float(self.chosen.lift_mm.max()) if len(self.chosen.lift_mm) else 0.0),
                "dropped_points": int(self.chosen.n_dropped),
            },
            "toolpath": {
                "n_cc": int(len(self.cc)),
                "n_tracks": int(len(np.unique(self.track))),
                "length_mm": _r(tp.length_mm, 3),
                "time_s": _r(tp.time_s, 3),
                "time_accel_s": _r(tp.time_accel_s, 3),
                "cut_time_s": _r(tp.cut_time_s, 3),
                "link_time_s": _r(tp.link_time_s, 3),
                "rapid_time_s": _r(tp.rapid_time_s, 3),
                "feed_mean_mm_s": _r(tp.feed_mean_mm_s, 3),
                # Time the fed moves lose to each axis' speed limit (eq 2.8).
                "axis_capped_s": {name: _r(float(v), 3) for name, v in
                                  zip(self.machine.axis_names, tp.capped_s)},
                "retracts": int(np.sum(self.link == 2)),
                "safe_z_mm": _r(self.safe_z_mm, 3),
                "spacing_factor": _r(getattr(self.chosen, "width_factor", 1.0), 3),
                "time_floor_s": _r(self.time_floor_s, 3),
                "floor_ratio": _r(self.time_floor_s / tp.time_s if tp.time_s else None, 4),
            },
            "verify": self.verify.to_json() if self.verify is not None else None,
            "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
            "notes": self.notes,
        }
        return out


def _r(v, nd: int = 4):
    if v is None:
        return None
    try:
        return round(float(v), nd)
    except (TypeError, ValueError):
        return v


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj)
    if isinstance(obj, (np.integer, int)) and not isinstance(obj, bool):
        return int(obj)
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    return obj


class _Stages:
    def __init__(self, timings: dict, progress: ProgressFn | None) -> None:
        self.timings = timings
        self.progress = progress

    @contextmanager
    def __call__(self, name: str):
        if self.progress:
            self.progress(name)
        t0 = time.perf_counter()
        yield
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def field_angle_deg(field) -> float:
    """Dominant orientation of a field (argument of the weighted mean doubled vector)."""
    z = (field.vx + 1j * field.vy) ** 2
    w = field.mask * (field.weight if getattr(field, "weight", None) is not None else 1.0)
    s = np.sum(z * w)
    return float(np.degrees(np.angle(s) / 2)) if abs(s) > 0 else 0.0


def sharp_corners(P: np.ndarray, *, min_turn_deg: float = 50.0, scale: float = 0.02) -> np.ndarray:
    """Indices of the sharp corners of a closed polyline ``P (k, 3)``.

    The turning angle at each vertex is measured between the chords to the points one
    ``scale`` of the perimeter before and after it, so that mesh noise does not count; each
    run of vertices above ``min_turn_deg`` is one corner (its sharpest vertex).
    """
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    L = s[-1]
    if L <= 0 or len(P) < 8:
        return np.zeros(0, np.int64)
    d = scale * L
    k = len(P)
    si = s[:-1]

    def at(q):
        q = np.mod(q, L)
        j = np.clip(np.searchsorted(s, q, side="right") - 1, 0, k - 1)
        f = ((q - s[j]) / np.maximum(seg[j], 1e-300))[:, None]
        return P[j] * (1 - f) + P[(j + 1) % k] * f

    a = P - at(si - d)
    b = at(si + d) - P
    cosang = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
    turn = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    hot = turn > min_turn_deg
    if hot.all() or not hot.any():
        return np.zeros(0, np.int64)
    # Runs of hot vertices on the closed loop, starting after a cold one.
    start = int(np.flatnonzero(~hot)[0])
    order = (np.arange(k) + start) % k
    h = hot[order]
    run_id = np.cumsum(np.diff(np.concatenate([[0], h.astype(int)])) == 1)
    out = []
    for r in np.unique(run_id[h]):
        idx = order[h & (run_id == r)]
        out.append(idx[np.argmax(turn[idx])])
    return np.asarray(out, np.int64)


def choose_flatten(mesh) -> str:
    """``harmonic-square`` for a four-cornered outline (a patch), else ``harmonic-circle``."""
    loop = mesh.boundary_loops[0]
    return "harmonic-square" if len(sharp_corners(mesh.V[loop])) == 4 else "harmonic-circle"


def analyse(mesh, config: PlanConfig, machine, stage: _Stages, plan: Plan) -> None:
    """Curvature, flattening, feed directions, orientation field and pattern detection."""
    from ofdpath.surface.curvature import principal_curvature
    from ofdpath.field.raster import rasterise
    from ofdpath.surface.harmonic import harmonic
    from ofdpath.surface.locate import SurfaceMap
    from ofdpath.field.moments import detect
    from ofdpath.field.ofd import optimal_feed

    V, F, N = mesh.V, mesh.F, mesh.vertex_normals
    with stage("curvature"):
        plan.curvature = principal_curvature(V, F, N)
    with stage("flatten"):
        method = config.flatten if config.flatten != "auto" else choose_flatten(mesh)
        boundary = "square" if method == "harmonic-square" else "circle"
        plan.flattening = harmonic(V, F, mesh.boundary_loops[0], boundary=boundary)
        plan.smap = SurfaceMap(V, F, plan.flattening.uv, N, loops=mesh.boundary_loops)
    with stage("feed_directions"):
        plan.feed = optimal_feed(plan.curvature, tool=config.tool, mode=config.ofd,
                                 points=V, machine=machine)
    with stage("field"):
        plan.field = rasterise(plan.smap, plan.feed, size=config.field_size)
    with stage("detect"):
        plan.detection = detect(plan.field.vx, plan.field.vy, plan.field.mask, with_map=True)
    with stage("regions"):
        from ofdpath.paths.regions import segment

        plan.regions = segment(plan.field, plan.detection)


@dataclass
class Program:
    """One strategy carried through tool axes, kinematics, time and G-code."""

    strategy: str
    alpha_deg: float | None
    toolpath: Any
    axes: Any
    cc: Any
    normal: Any
    axis: Any
    track: Any
    link: Any
    joints: Any
    timing: Any
    program: str
    safe_z_mm: float
    verify: Any = None
    width_factor: float = 1.0
    centre: Any = None
    lift_mm: Any = None
    n_dropped: int = 0
    n_turned: int = 0
    n_blocked_ends: int = 0

    def row(self) -> dict:
        """The compare.json row of this program (without the improvement)."""
        t = self.timing
        v = self.verify.to_json() if self.verify is not None else {}
        return {
            "strategy": self.strategy,
            "angle_deg": _r(self.alpha_deg, 2),
            "n_cc": int(len(self.cc)),
            "n_tracks": int(len(np.unique(self.track))),
            "length_mm": _r(t.length_mm, 2),
            "time_s": _r(t.time_s, 2),
            "time_accel_s": _r(t.time_accel_s, 2),
            "retracts": int(np.sum(self.link == 2)),
            "max_scallop_mm": v.get("max_scallop_mm"),
            "scallop_ok_fraction": v.get("scallop_ok_fraction"),
            "max_gouge_mm": v.get("max_gouge_mm"),
            "lifted_points": int(np.sum(self.lift_mm > 0)),
            "dropped_points": self.n_dropped,
            "turned_ends": self.n_turned,
            "blocked_ends": self.n_blocked_ends,
            "axis_mode": self.axes.mode,
            "max_tilt_deg": _r(self.axes.max_tilt_deg, 2),
            "rotary_travel_deg": _r(float(np.abs(np.diff(self.joints[:, 3:], axis=0)).sum()), 1),
        }


def _centre_uv(result: "Plan"):
    det = result.detection
    if getattr(det, "centre_xy", None) is not None:
        return tuple(result.field.cell_to_uv(np.asarray(det.centre_xy, float)))
    return None


def make_tracks(result: "Plan", strategy: str, alpha_deg: float | None, *, width_factor: float = 1.0,
                local_factor=None):
    """Tracks of any strategy (pattern strategies from ``tracks``, baselines from ``baselines``).

    ``local_factor (m,)``: per-face factor on the strip width (iso-scallop only)."""
    from ofdpath.paths.tracks import STRATEGIES as TRACK_STRATEGIES, plan_tracks

    config = result.config
    width_fn = None
    if width_factor != 1.0:
        from ofdpath.field.ofd import strip_width

        def width_fn(kappa):
            return width_factor * strip_width(kappa, tool=config.tool)

    if strategy == "regions":
        from ofdpath.paths.regions import plan_regions, segment

        regions = result.regions or segment(result.field, result.detection)
        return plan_regions(result, regions, width_fn=width_fn)
    if strategy in TRACK_STRATEGIES:
        return plan_tracks(result.smap, strategy=strategy, tool=config.tool, curv=result.curvature,
                           centre_uv=_centre_uv(result), alpha_deg=float(alpha_deg or 0.0),
                           chord_tol_mm=config.chord_tol_mm, max_step_mm=config.max_step_mm,
                           width_fn=width_fn)
    if strategy == "iso-scallop":
        from ofdpath.paths.isoscallop import isoscallop_tracks
        from ofdpath.paths.tracks import WidthModel

        width = WidthModel(config.tool, result.curvature, result.mesh.F, width_fn=width_fn)
        return isoscallop_tracks(result.smap, width, chord_tol_mm=config.chord_tol_mm,
                                 max_step_mm=config.max_step_mm, local_factor=local_factor)
    from ofdpath.paths.baselines import baseline_tracks

    return baseline_tracks(result, strategy, width_fn=width_fn)


def realise(result: "Plan", toolpath, strategy: str, alpha_deg: float | None, stage: "_Stages", *,
            verify: bool, quick: bool = False, axis_mode: str | None = None) -> Program:
    """Tool axes -> cutter location -> kinematics -> time -> G-code (-> verification).

    ``quick=True`` ranks a candidate only: no collision check, no refinement of centre
    segments and no G-code; the time (eq 2.8) is then an estimate of the full program's.
    Should the min-rotation axes spread for an even table turn (``AxisConfig.spread_c``) leave
    the machine's range where the plain ones stay inside it, the plain ones are used.
    """
    kw = dict(verify=verify, quick=quick, axis_mode=axis_mode)
    try:
        return _realise(result, toolpath, strategy, alpha_deg, stage, spread_c=True, **kw)
    except MachineError:
        if (axis_mode or result.config.axis) != "min-rotation":
            raise
    return _realise(result, toolpath, strategy, alpha_deg, stage, spread_c=False, **kw)


def _realise(result: "Plan", toolpath, strategy: str, alpha_deg: float | None, stage: "_Stages", *,
             verify: bool, quick: bool, axis_mode: str | None, spread_c: bool) -> Program:
    from ofdpath.machine.gcode import write_program
    from ofdpath.machine.kinematics import ik, refine_path, tool_axis
    from ofdpath.machine.axis import AxisConfig, tool_axes
    from ofdpath.machine.timing import machining_time

    config, machine, mesh = result.config, result.machine, result.mesh
    r = config.tool.radius_mm
    tp = toolpath
    with stage("tool_axis"):
        axis_cfg = AxisConfig(mode=axis_mode or config.axis, lead_deg=config.lead_deg,
                              tilt_deg=config.tilt_deg,
                              collision_check=config.collision_check and not quick,
                              max_tilt_deg=config.max_tilt_deg, min_lead_deg=config.min_lead_deg,
                              axis_tol_deg=config.axis_tol_deg, spread_c=spread_c)
        piece = np.cumsum(tp.link != 0)
        axes = tool_axes(tp.cc, tp.normal, piece, V=mesh.V, F=mesh.F, tool=config.tool,
                         config=axis_cfg, tilt_limits_deg=tuple(machine.tilt_limits_deg),
                         run=np.cumsum(tp.link == 2))
    with stage("cutter_location"):
        from ofdpath.machine.cutter import lift_clear

        lifted = lift_clear(tp.cc + r * tp.normal, axes.axis, result.distance, r)
        import dataclasses

        # Points in cut order; a point left out (unreachable, or no clear lift) forces a
        # retract before the next one kept, as does every patch change of an indexed program.
        sel, link = dataclasses.replace(axes, reachable=axes.reachable & lifted.ok).select(tp.link)
        if not len(sel):
            raise ConfigError("no CC point can be reached by the tool without collision "
                              "(check --tool-radius and the tool sizes)")
        cc, normal, axis = tp.cc[sel], tp.normal[sel], axes.axis[sel]
        centre, lift_mm = lifted.centre[sel], lifted.lift_mm[sel]
        track = tp.track[sel]
        from ofdpath.machine.cutter import refine_segments

        if quick:
            pos = np.arange(len(centre), dtype=float)
            contact, cnormal = cc, normal
            broken = np.zeros(len(centre), bool)
        else:
            zmax = max(abs(float(a)) for a in machine.tilt_limits_deg)
            pos, centre, axis, contact, cnormal, broken = refine_segments(
                centre, axis, link, result.distance, r, max_tilt_from_z_deg=zmax)
        inserted = pos != np.floor(pos)
        prev_i, next_i = np.floor(pos).astype(np.int64), np.ceil(pos).astype(np.int64)
        lift_mm = np.where(inserted, np.linalg.norm(centre - (contact + r * cnormal), axis=1),
                           lift_mm[prev_i])
        # Where the ball was lifted (or a point inserted) the contact is no longer the planned
        # CC point but the closest point of the surface to the ball centre.
        moved = inserted | (lift_mm > 0)
        cc = np.where(moved[:, None], contact, cc[prev_i])
        normal = np.where(moved[:, None], cnormal, normal[prev_i])
        track = track[prev_i]
        link = np.where(inserted, link[next_i], link[prev_i]).astype(np.int8)
        link[broken] = 2      # a fed move nothing clears: retract over it instead
        # Consecutive coincident centres (a lift that met the previous one) are one point.
        step = np.linalg.norm(np.diff(centre, axis=0), axis=1)
        keep = np.concatenate([[True], (step > 1e-6) | (link[1:] == 2)])
        cc, normal, axis, centre = cc[keep], normal[keep], axis[keep], centre[keep]
        lift_mm, track, link = lift_mm[keep], track[keep], link[keep]
        if not quick:
            # Retracts, approaches and plunges run straight along the tool axis: turn the
            # tool in place where that line would meet the part.
            from ofdpath.machine.cutter import clear_retracts
            from ofdpath.machine.axis import Clearance

            collides = Clearance(mesh.V, mesh.F, config.tool).collides \
                if config.collision_check else None
            box = (mesh.V.min(axis=0), mesh.V.max(axis=0))
            n_blocked = 0
            for attempt in range(4):
                src, axis2, link2, turned, left = clear_retracts(
                    centre, axis, normal, link, result.distance, r, box=box,
                    max_tilt_from_z_deg=zmax, collides=collides)
                if not len(left) or attempt == 3 or len(left) >= len(centre):
                    break
                # An end no axis clears is left out: the tool retracts from (or plunges to)
                # its neighbour instead, whose line is checked in the next round.
                n_blocked += len(left)
                keep = np.ones(len(centre), bool)
                keep[left] = False
                after_gap = np.concatenate([[True], ~keep[:-1]])[keep]
                cc, normal, axis, centre = cc[keep], normal[keep], axis[keep], centre[keep]
                lift_mm, track, link = lift_mm[keep], track[keep], link[keep]
                link[after_gap] = 2
            axis, link = axis2, link2
            cc, normal, centre = cc[src], normal[src], centre[src]
            lift_mm, track = lift_mm[src], track[src]
    with stage("kinematics"):
        tip = centre - r * axis
        # The axis tolerance of the IK bends axes by up to axis_tol_deg; where the tool leaves
        # or reaches the part along its axis, a bent line may meet the part although the
        # planned one is clear. Such ends (and the turned ones) keep their exact axis.
        exact = np.zeros(len(link), bool) if quick else turned.copy()
        if not quick:
            from ofdpath.machine.cutter import ray_clear, retract_ends

            ends = np.unique(np.concatenate(retract_ends(link)))
        for _ in range(3):
            try:
                joints = ik(machine, tip, axis, tool_radius_mm=r,
                            axis_tol_deg=axis_cfg.axis_tol_deg, link=link, exact=exact)
            except MachineError as exc:
                # A surface that wraps past the table's tilt range: say which part and what
                # to try.
                raise MachineError(f"{mesh.name}: {strategy} toolpath: {exc} (the surface wraps "
                                   "past the tilt range; try another --tool-side)") from None
            if quick:
                break
            a_end = tool_axis(machine, joints[ends])
            bent = ends[~exact[ends] & ~ray_clear(centre[ends], a_end, result.distance, r, box=box)]
            if not len(bent):
                break
            exact[bent] = True
        # Kinematic error: insert points where the joint-linear motion leaves the path.
        ref = refine_path(machine, joints, link, tool_radius_mm=r, centres=centre, tol_mm=config.kin_tol_mm)
        joints = ref.joints
        cc, normal, centre = ref.take(cc), ref.take(normal, unit=True), ref.take(centre)
        lift_mm, track, link = ref.take(lift_mm), ref.take_int(track), ref.take_link(link)
        axis = tool_axis(machine, joints)
        # Above this machine Z any table rotation is clear: the part's radius about the pivot,
        # the ball, the approach distance and a clearance.
        pivot = np.asarray(machine.pivot_offset_mm, float)
        safe_z = float(np.linalg.norm(mesh.V - pivot, axis=1).max() + pivot[2]) + 2 * r + 2.0 + 10.0
    with stage("time"):
        # l_k between CC points (eq 2.8); where the ball is lifted out of a groove its contact
        # jumps between the rims or stands still, and the ball-centre step is the path length.
        l_cc = np.linalg.norm(np.diff(cc, axis=0), axis=1)
        l_c = np.linalg.norm(np.diff(centre, axis=0), axis=1)
        big = lift_mm > 0.05 * r
        lifted_seg = big[1:] | big[:-1]
        length = np.where(lifted_seg | (l_cc <= 0.05 * l_c), l_c, l_cc)
        timing = machining_time(machine, cc, joints, config.tool.feed_mm_s, link, safe_z_mm=safe_z,
                                length_mm=length)
    text = ""
    if quick:
        return Program(strategy=strategy, alpha_deg=alpha_deg, toolpath=tp, axes=axes, cc=cc,
                       normal=normal, axis=axis, track=track, link=link, joints=joints,
                       timing=timing, program=text, safe_z_mm=safe_z, centre=centre,
                       lift_mm=lift_mm, n_dropped=int(len(tp.cc) - len(sel)))
    with stage("gcode"):
        comments = [f"ofdpath plan: {mesh.path}",
                    f"strategy {strategy}" + (f" at {alpha_deg:.2f} deg" if alpha_deg is not None else ""),
                    f"ball r {r:g} mm, scallop {config.tool.scallop_mm:g} mm, "
                    f"F0 {config.tool.feed_mm_s:g} mm/s, machine {machine.name}"]
        # A turn of the tool in place (its contact moves less than TURN_MM) is timed by its
        # rotary axes; its F word is F0, not its length over its time (which prints as ~0).
        feed_in = np.concatenate([[config.tool.feed_mm_s],
                                  np.where(length > TURN_MM, timing.feed_mm_s,
                                           config.tool.feed_mm_s)])
        text = write_program(joints, feed_in, link, machine=machine, safe_z_mm=safe_z,
                             inverse_time=config.inverse_time, comments=comments)
    prog = Program(strategy=strategy, alpha_deg=alpha_deg, toolpath=tp, axes=axes, cc=cc,
                   normal=normal, axis=axis, track=track, link=link, joints=joints, timing=timing,
                   program=text, safe_z_mm=safe_z, centre=centre, lift_mm=lift_mm,
                   n_dropped=int(len(tp.cc) - len(sel)), n_turned=int(turned.sum()),
                   n_blocked_ends=n_blocked)
    if verify:
        from ofdpath.check.verify import verify_program

        with stage("verify"):
            prog.verify = verify_program(mesh, text, tool=config.tool, machine=machine,
                                         samples=config.verify_samples, seed=config.seed)
    return prog


def settle_spacing(result: "Plan", prog: Program, stage: "_Stages", *,
                   label: str = "") -> tuple[Program, list[str]]:
    """Bring a verified program's spacing to what the simulation says it may be.

    Where the scallop bar is missed the tracks are planned again tightened by
    :data:`REPAIR_FACTORS` in turn until it is met, or until a step gains too little
    (:data:`TIGHTEN_MIN_GAIN`); rest passes (:func:`ofdpath.paths.rest.with_rest_pass`, up to
    :data:`REST_ROUNDS`, each kept only if it helps without gouging) visit the samples still
    above h, first of all when the bar is missed by at most :data:`REST_FIRST_GAP`. Where the
    program has clear slack
    (:data:`WIDEN_FROM_OK` of the samples within h) the spacing is widened by
    :data:`WIDEN_FACTORS` in turn while both bars still hold and the program gets faster.
    Returns the program to keep and the notes that say what was done (each prefixed by
    ``label``).
    """
    notes: list[str] = []

    def again(factor: float, local=None) -> Program:
        local = prog.toolpath.meta.get("local_factor") if local is None else local
        with stage("tracks"):
            tp = make_tracks(result, prog.strategy, prog.alpha_deg, width_factor=factor,
                             local_factor=local)
        angle = prog.alpha_deg if prog.alpha_deg is not None else tp.meta.get("angle_deg")
        out = realise(result, tp, prog.strategy, angle, stage, verify=True,
                      axis_mode=prog.axes.mode)
        out.width_factor = factor
        return out

    def rest_passes(prog: Program) -> tuple[Program, list[str]]:
        """Up to REST_ROUNDS rest passes on ``prog``, each kept only if it helps."""
        from ofdpath.paths.rest import with_rest_pass

        out: list[str] = []
        for _ in range(REST_ROUNDS):
            v = prog.verify
            if v.scallop_ok_fraction >= SCALLOP_OK_BAR:
                break
            # As many spots as lift the program REST_MARGIN past the bar, linked by fed moves
            # only where one takes less time than a retract of this program does.
            retract_s = prog.timing.rapid_time_s / max(int(np.sum(prog.link == 2)), 1)
            with stage("tracks"):
                tp = with_rest_pass(result, prog.toolpath, v,
                                    target_ok=min(SCALLOP_OK_BAR + REST_MARGIN, 1.0),
                                    retract_s=retract_s)
            if tp is None:
                break
            trial = realise(result, tp, prog.strategy, prog.alpha_deg, stage, verify=True,
                            axis_mode=prog.axes.mode)
            trial.width_factor = prog.width_factor
            tv = trial.verify
            n_rest = tp.meta["rest_points"] - prog.toolpath.meta.get("rest_points", 0)
            if (tv.scallop_ok_fraction <= v.scallop_ok_fraction
                    or tv.max_gouge_mm > max(GOUGE_BAR_MM, v.max_gouge_mm)
                    or tv.rapid_contacts > v.rapid_contacts):
                out.append(f"{label}repair: a rest pass through {n_rest} points gave "
                           f"{100 * tv.scallop_ok_fraction:.2f} % within h (was "
                           f"{100 * v.scallop_ok_fraction:.2f} %), gouge {tv.max_gouge_mm:.3f} "
                           f"mm, {tv.rapid_contacts} rapid contacts: not kept")
                break
            out.append(
                f"{label}repair: rest pass through {n_rest} points where samples were above h "
                f"(spacing {prog.width_factor:g} x): {100 * v.scallop_ok_fraction:.2f} % -> "
                f"{100 * tv.scallop_ok_fraction:.2f} % of reachable samples within h, "
                f"{prog.timing.time_s:.1f} s -> {trial.timing.time_s:.1f} s")
            prog = trial
        return prog, out

    tried: list[tuple[Program, tuple[Program, list[str]]]] = []

    def rest_once(p: Program) -> tuple[Program, list[str]]:
        # Rest passes depend on the program only: never run them twice on the same one.
        for q, out in tried:
            if q is p:
                return out
        tried.append((p, rest_passes(p)))
        return tried[-1][1]

    if prog.strategy == "iso-scallop":
        prog, anotes = _adapt_locally(result, prog, again, label)
        notes.extend(anotes)
    rested = False
    factors = list(REPAIR_FACTORS)
    while prog.verify.scallop_ok_fraction < SCALLOP_OK_BAR:
        v = prog.verify
        if SCALLOP_OK_BAR - v.scallop_ok_fraction <= REST_FIRST_GAP:
            # A few spots miss: rest passes there, if they meet the bar, cost less than
            # tightening the whole program.
            fixed, rnotes = rest_once(prog)
            if fixed.verify.scallop_ok_fraction >= SCALLOP_OK_BAR:
                # Unless one tightening step that meets the bar costs less (a rest pass
                # retracts between distant spots).
                if factors and fixed is not prog:
                    trial = again(factors[0])
                    if trial.verify.passed and trial.timing.time_s < fixed.timing.time_s:
                        notes.append(
                            f"{label}repair: {100 * v.scallop_ok_fraction:.2f} % of reachable "
                            f"samples within the scallop height: spacing {factors[0]:g} x the "
                            f"strip width ({100 * trial.verify.scallop_ok_fraction:.2f} %, "
                            f"{trial.timing.time_s:.1f} s) costs less than a rest pass "
                            f"({fixed.timing.time_s:.1f} s)")
                        prog = trial
                        break
                notes.extend(rnotes)
                prog, rested = fixed, True
                break
        if not factors:
            break
        factor = factors.pop(0)
        trial = again(factor)
        gain = trial.verify.scallop_ok_fraction - v.scallop_ok_fraction
        if gain < TIGHTEN_MIN_GAIN * (SCALLOP_OK_BAR - v.scallop_ok_fraction):
            notes.append(
                f"{label}repair: {100 * v.scallop_ok_fraction:.2f} % of reachable samples within "
                f"the scallop height; spacing {factor:g} x the strip width gave "
                f"{100 * trial.verify.scallop_ok_fraction:.2f} %: the misses are local, spacing "
                f"kept at {prog.width_factor:g} x")
            break
        notes.append(
            f"{label}repair: {100 * v.scallop_ok_fraction:.2f} % of reachable samples within the "
            f"scallop height (bar {100 * SCALLOP_OK_BAR:.1f} %): spacing tightened to "
            f"{factor:g} x the strip width")
        prog = trial
    if not rested and prog.verify.scallop_ok_fraction < SCALLOP_OK_BAR:
        fixed, rnotes = rest_once(prog)
        notes.extend(rnotes)
        rested = fixed is not prog
        prog = fixed
    v = prog.verify
    if (rested or prog.width_factor != 1.0 or v.scallop_ok_fraction < WIDEN_FROM_OK
            or not v.passed):
        return prog, notes
    for factor in WIDEN_FACTORS:
        trial = again(factor)
        tv = trial.verify
        if not tv.passed or trial.timing.time_s >= prog.timing.time_s:
            break
        notes.append(
            f"{label}slack: {100 * v.scallop_ok_fraction:.2f} % of reachable samples within the "
            f"scallop height; spacing widened to {factor:g} x the strip width: "
            f"{100 * tv.scallop_ok_fraction:.2f} % within h, {prog.timing.time_s:.1f} s -> "
            f"{trial.timing.time_s:.1f} s")
        prog, v = trial, tv
    return prog, notes


def _adapt_locally(result: "Plan", prog: Program, again, label: str) -> tuple[Program, list[str]]:
    """Iso-scallop rings spaced by the simulation: up to :data:`ADAPT_ROUNDS` re-plans with the
    strip width scaled face by face by what the residual heights allow
    (:func:`ofdpath.paths.isoscallop.local_factors`), each kept if it meets both bars and is faster
    (or meets them where the program did not). When none meets the bar, the round nearest to
    it is returned for the repairs to go on from."""
    from ofdpath.paths.isoscallop import local_factors

    notes: list[str] = []
    tool = result.config.tool
    best = cur = closest = prog
    for _ in range(ADAPT_ROUNDS):
        lf = local_factors(result.mesh.V, result.mesh.F, cur.verify, scallop_mm=tool.scallop_mm,
                           radius_mm=tool.radius_mm,
                           previous=cur.toolpath.meta.get("local_factor"))
        trial = again(prog.width_factor, lf)
        trial.width_factor = prog.width_factor
        tv = trial.verify
        better = tv.passed and (not best.verify.passed or trial.timing.time_s < best.timing.time_s)
        notes.append(
            f"{label}spacing from the simulation: strip width scaled face by face "
            f"({float(np.percentile(lf, 5)):.2f}-{float(np.percentile(lf, 95)):.2f} x, 5-95 %): "
            f"{100 * tv.scallop_ok_fraction:.2f} % within h, {cur.timing.time_s:.1f} s -> "
            f"{trial.timing.time_s:.1f} s" + (": kept" if better else ""))
        if better:
            best = trial
        elif not best.verify.passed and tv.scallop_ok_fraction > closest.verify.scallop_ok_fraction:
            closest = trial
        # The next round starts from this one either way: where it widened too far, its own
        # residual narrows it again.
        cur = trial
    if not best.verify.passed and closest is not prog:
        # No round met the bar: the repairs go on from the round nearest to it, whose local
        # spacing has already closed most of the gap.
        notes.append(f"{label}spacing from the simulation: no round met the bar; the repairs "
                     f"start from the one at {100 * closest.verify.scallop_ok_fraction:.2f} % "
                     f"({closest.timing.time_s:.1f} s)")
        return closest, notes
    return best, notes


def _adopt(result: "Plan", prog: Program) -> None:
    result.strategy, result.alpha_deg = prog.strategy, prog.alpha_deg
    result.toolpath, result.axes = prog.toolpath, prog.axes
    result.cc, result.normal, result.axis = prog.cc, prog.normal, prog.axis
    result.track, result.link, result.joints = prog.track, prog.link, prog.joints
    result.timing, result.program, result.safe_z_mm = prog.timing, prog.program, prog.safe_z_mm
    result.verify = prog.verify
    result.chosen = prog
    result.centre = prog.centre


def auto_candidates(result: "Plan") -> list[tuple[str, float | None]]:
    """Strategies ``auto`` weighs: the detected pattern's (or the nearest template's when none
    matched), zigzag along and across the field's dominant orientation, every baseline (so
    that auto is never slower than a strategy the tool could have planned) and iso-scallop
    rings (:mod:`ofdpath.paths.isoscallop`)."""
    det = result.detection
    alpha = det.alpha_deg if det.alpha_deg is not None else field_angle_deg(result.field)
    if det.pattern in PATTERN_STRATEGY:
        primary = PATTERN_STRATEGY[det.pattern]
    else:
        nearest = min(det.distances, key=det.distances.get)
        primary = PATTERN_STRATEGY[nearest]
    def wrap(a: float) -> float:
        return round(((a + 90.0) % 180.0) - 90.0, 6)

    cands: list[tuple[str, float | None]] = [(primary, wrap(alpha) if primary == "zigzag" else None)]
    for a in (alpha, alpha + 90.0):
        if ("zigzag", wrap(a)) not in cands:
            cands.append(("zigzag", wrap(a)))
    from ofdpath.paths.baselines import BASELINES

    cands += [(b, None) for b in BASELINES]
    # Beyond the paper: rings one local strip width apart on the surface (iso-scallop).
    cands.append(("iso-scallop", None))
    if len(result.regions) >= 2:
        # Several patterns: each region machined with its own strategy.
        cands.append(("regions", None))
    return cands


# A segment whose contact moves less than this (mm) is a turn of the tool in place.
TURN_MM = 1e-3
# Candidates whose quick estimate is within this factor of the fastest are planned in full.
QUICK_MARGIN = 1.2

# Repairs when the simulation finds the scallop bar missed: tighten the spacing by these
# factors of the strip width, in turn.
REPAIR_FACTORS = (0.9, 0.8, 0.7)
# A tightening step that closes less than this share of the gap to the bar is not kept: the
# misses are local (a stretched flattening, points no axis reaches) and rest passes follow.
TIGHTEN_MIN_GAIN = 0.1
# Rest passes (ofdpath.paths.rest) through the samples still above h, at most this many.
REST_ROUNDS = 2
# Within this share of samples of the bar, rest passes are tried before any tightening.
REST_FIRST_GAP = 0.01
#: A rest pass visits the failing spots that lift the program this far past the scallop bar
#: (the densest spots first); a second round adds more if the simulation falls short.
REST_MARGIN = 0.002
# Where the simulation finds clear slack (nearly every sample within h) the spacing is widened
# by these factors in turn while the simulated program still meets both bars: eq 2.1 and the
# strategies' safety margins are conservative on some surfaces, and the bar is the simulation.
# The steps stop at the first that misses a bar or is no faster (on the crown 19.stl the SFC
# still meets the bar at 1.3 x and not at 1.35 x).
WIDEN_FACTORS = (1.05, 1.1, 1.2, 1.3, 1.4, 1.5)
WIDEN_FROM_OK = 0.999
# Re-plans of iso-scallop rings with the spacing the simulation allows face by face.
ADAPT_ROUNDS = 3
# After the choice, runners-up whose time is within this factor of the fastest settled
# program are settled as well, at most SETTLE_MAX programs in all (a rest pass may cost a
# candidate its lead: on nefertiti iso-scallop's 161.6 s became 196.4 s, iso-planar's 188.4 s
# became 180.6 s).
SETTLE_MARGIN = 1.1
SETTLE_MAX = 3


def plan(mesh, config: PlanConfig = PlanConfig(), *, progress: ProgressFn | None = None) -> Plan:
    """Run the whole pipeline on an intake-validated mesh (part coordinates, +Z toward the tool).

    The mesh is placed on the table (bounding-box bottom centre at the pivot) unless
    ``config.origin == "as-is"``. With ``strategy="auto"`` the candidates of
    :func:`auto_candidates` are each planned and timed (eq 2.8-2.9) and the fastest is kept. The
    kept program is verified by simulation; if it misses the scallop bar the spacing is
    tightened and the program planned again (recorded in ``notes``).
    """
    from ofdpath.machine.kinematics import load_machine
    from ofdpath.surface.intake import place_on_table

    timings: dict[str, float] = {}
    stage = _Stages(timings, progress)
    with stage("setup"):
        machine = load_machine(config.machine)
        mesh = place_on_table(mesh, origin=config.origin)
    result = Plan(mesh=mesh, config=config, machine=machine, timings_s=timings)
    analyse(mesh, config, machine, stage, result)
    det = result.detection

    if config.strategy == "auto":
        cands = auto_candidates(result)
        if config.angle_deg is not None:
            cands = [(s, config.angle_deg if s == "zigzag" else a) for s, a in cands]
        if det.pattern == "none":
            result.notes.append("no template matched within the threshold: auto weighed the "
                                "nearest template's strategy and zigzag along/across the field")
    else:
        a = config.angle_deg
        if a is None and config.strategy in ("zigzag", "iso-planar"):
            a = det.alpha_deg if det.alpha_deg is not None else field_angle_deg(result.field)
        cands = [(config.strategy, a)]

    if len(cands) == 1:
        strategy, alpha = cands[0]
        with stage("tracks"):
            tp = make_tracks(result, strategy, alpha)
        best = realise(result, tp, strategy, alpha, stage, verify=False)
    else:
        # Rank every candidate by a quick estimate, then carry those within QUICK_MARGIN of the
        # fastest estimate through the full stages (collisions, centre-segment refinement,
        # kinematic error) and keep the fastest program.
        quick = []
        for strategy, alpha in cands:
            with stage("tracks"):
                tp = make_tracks(result, strategy, alpha)
            quick.append((realise(result, tp, strategy, alpha, stage, verify=False, quick=True), tp))
        order = sorted(range(len(quick)), key=lambda i: quick[i][0].timing.time_s)
        t_best = quick[order[0]][0].timing.time_s
        finalists = [i for i in order if quick[i][0].timing.time_s <= QUICK_MARGIN * t_best][:4]
        full = {i: realise(result, quick[i][1], quick[i][0].strategy, quick[i][0].alpha_deg, stage,
                           verify=False) for i in finalists}
        bi = min(full, key=lambda i: full[i].timing.time_s)
        best = full[bi]
        result.candidates = []
        for i, (qp, _) in enumerate(quick):
            row = (full[i] if i in full else qp).row()
            row["estimate"] = i not in full
            row["chosen"] = i == bi
            if i not in full:
                for k in ("max_scallop_mm", "scallop_ok_fraction", "max_gouge_mm"):
                    row.pop(k, None)
            result.candidates.append(row)

    if config.strategy == "auto" and config.axis == "min-rotation":
        # auto also weighs the other multi-axis modes on the chosen tracks (3-axis "fixed"
        # is left to an explicit --axis: it leaves steep walls unreachable).
        others = [realise(result, best.toolpath, best.strategy, best.alpha_deg, stage,
                          verify=False, axis_mode=m) for m in ("normal", "indexed")]
        for o in others:
            result.candidates.append(o.row() | {"estimate": False, "chosen": False})
        fastest = min([best] + others, key=lambda p: p.timing.time_s)
        if fastest is not best:
            for c in result.candidates:
                c["chosen"] = (c["strategy"] == fastest.strategy and c["axis_mode"] == fastest.axes.mode
                               and c["time_s"] == _r(fastest.timing.time_s, 2))
            best = fastest

    if config.verify:
        from ofdpath.check.verify import verify_program

        # Settling may change a program's time either way (a rest pass, a tightened or widened
        # spacing): the runners-up within SETTLE_MARGIN of the fastest settled program are
        # settled too (at most SETTLE_MAX programs), and the fastest that meets both bars is
        # kept.
        pool = [best]
        if config.strategy == "auto":
            progs = list(full.values()) if len(cands) > 1 else [best]
            if config.axis == "min-rotation":
                progs += others
            pool = sorted(progs, key=lambda p: p.timing.time_s)
            # Another axis mode may give the very same program (on a gentle surface indexed
            # and min-rotation both keep the axis vertical): settle it once.
            uniq: list[Program] = []
            for p in pool:
                if not any(q.strategy == p.strategy and q.joints.shape == p.joints.shape
                           and np.array_equal(q.joints, p.joints) for q in uniq):
                    uniq.append(p)
            pool = uniq
        settled: list[tuple[Program, list[str]]] = []
        for p in pool[:SETTLE_MAX]:
            done = [q for q, _ in settled if q.verify.passed]
            if done and p.timing.time_s > SETTLE_MARGIN * min(q.timing.time_s for q in done):
                break
            with stage("verify"):
                p.verify = verify_program(mesh, p.program, tool=config.tool, machine=machine,
                                          samples=config.verify_samples, seed=config.seed)
            settled.append(settle_spacing(result, p, stage))
        ok = [sn for sn in settled if sn[0].verify.passed] or settled[:1]
        best, notes = min(ok, key=lambda sn: sn[0].timing.time_s)
        result.notes.extend(notes)
        if len(settled) > 1:
            result.notes.append(
                "auto: settled " + ", ".join(
                    f"{q.strategy} ({q.axes.mode}) {q.timing.time_s:.1f} s"
                    + ("" if q.verify.passed else " [misses a bar]") for q, _ in settled)
                + f"; kept {best.strategy} ({best.axes.mode})")
            for c in result.candidates:
                c["chosen"] = (c["strategy"] == best.strategy and c["axis_mode"] == best.axes.mode
                               and c["angle_deg"] == _r(best.alpha_deg, 2))
        v = best.verify
        if v.max_gouge_mm > GOUGE_BAR_MM or v.rapid_contacts:
            # Never hand out a program the simulation finds cutting into the part.
            what = [f"gouges {v.max_gouge_mm:.3f} mm (bar {GOUGE_BAR_MM:g} mm) on "
                    f"{100 * v.gouge_fraction:.2f} % of the surface"] if v.max_gouge_mm > GOUGE_BAR_MM else []
            if v.rapid_contacts:
                what.append(f"{v.rapid_contacts} rapid moves touch the part")
            raise MeshError(f"{mesh.name}: the simulated {best.strategy} program "
                            f"{' and '.join(what)}: nothing written (parts of the surface face "
                            "away from the tool; try another --tool-side)")
    _adopt(result, best)
    return result
