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
from ofdpath.errors import ConfigError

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
            "regions": [{"id": 0, "pattern": det.pattern, "strategy": self.strategy,
                         "faces": int(len(m.F))}],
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
                "retracts": int(np.sum(self.link == 2)),
                "safe_z_mm": _r(self.safe_z_mm, 3),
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
    from ofdpath.curvature import principal_curvature
    from ofdpath.field import rasterise
    from ofdpath.flatten import SurfaceMap, harmonic
    from ofdpath.moments import detect
    from ofdpath.ofd import optimal_feed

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


def plan(mesh, config: PlanConfig = PlanConfig(), *, progress: ProgressFn | None = None) -> Plan:
    """Run the whole pipeline on an intake-validated mesh (part coordinates, +Z toward the tool).

    The mesh is placed on the table (bounding-box bottom centre at the pivot) unless
    ``config.origin == "as-is"``.
    """
    from ofdpath.gcode import write_program
    from ofdpath.kinematics import ik, load_machine
    from ofdpath.mesh import place_on_table
    from ofdpath.orient import AxisConfig, tool_axes
    from ofdpath.timing import machining_time
    from ofdpath.tracks import plan_tracks

    timings: dict[str, float] = {}
    stage = _Stages(timings, progress)
    with stage("setup"):
        machine = load_machine(config.machine)
        axis_cfg = AxisConfig(mode=config.axis, lead_deg=config.lead_deg, tilt_deg=config.tilt_deg,
                              collision_check=config.collision_check)
        mesh = place_on_table(mesh, origin=config.origin)
    result = Plan(mesh=mesh, config=config, machine=machine, timings_s=timings)
    analyse(mesh, config, machine, stage, result)
    det = result.detection

    strategy = config.strategy
    if strategy == "auto":
        strategy = PATTERN_STRATEGY.get(det.pattern, "zigzag")
        if det.pattern == "none":
            result.notes.append("no template matched within the threshold: zigzag along the "
                                "field's dominant orientation")
    alpha = config.angle_deg
    if alpha is None:
        alpha = det.alpha_deg if det.alpha_deg is not None else field_angle_deg(result.field)
    centre_uv = None
    if getattr(det, "centre_xy", None) is not None:
        centre_uv = tuple(result.field.cell_to_uv(np.asarray(det.centre_xy, float)))
    result.strategy, result.alpha_deg = strategy, float(alpha)

    with stage("tracks"):
        tp = plan_tracks(result.smap, strategy=strategy, tool=config.tool, curv=result.curvature,
                         centre_uv=centre_uv, alpha_deg=float(alpha),
                         chord_tol_mm=config.chord_tol_mm, max_step_mm=config.max_step_mm)
        result.toolpath = tp
    with stage("tool_axis"):
        piece = np.cumsum(tp.link != 0)
        axes = tool_axes(tp.cc, tp.normal, piece, V=mesh.V, F=mesh.F, tool=config.tool,
                         config=axis_cfg, tilt_limits_deg=tuple(machine.tilt_limits_deg))
        result.axes = axes
        keep = axes.reachable
        link = tp.link.copy()
        # A point left out forces a retract before the next point that is kept.
        dropped = ~keep
        if dropped.any():
            prev_dropped = np.concatenate([[True], dropped[:-1]])
            link = np.where(prev_dropped & keep, 2, link)
            result.notes.append(f"{int(dropped.sum())} CC points unreachable without collision: "
                                "skipped with a retract")
        sel = np.flatnonzero(keep)
        if not len(sel):
            raise ConfigError("no CC point can be reached by the tool without collision "
                              "(check --tool-radius and the tool sizes)")
        result.cc, result.normal, result.axis = tp.cc[sel], tp.normal[sel], axes.axis[sel]
        result.track, result.link = tp.track[sel], link[sel].astype(np.int8)
        result.link[0] = 2
    with stage("kinematics"):
        r = config.tool.radius_mm
        tip = result.cc + r * result.normal - r * result.axis
        result.joints = ik(machine, tip, result.axis, tool_radius_mm=r)
        # Above this machine Z any table rotation is clear: the part's radius about the pivot,
        # the ball, the approach distance and a clearance.
        pivot = np.asarray(machine.pivot_offset_mm, float)
        result.safe_z_mm = float(np.linalg.norm(mesh.V - pivot, axis=1).max() + pivot[2]) + 2 * r + 2.0 + 10.0
    with stage("time"):
        result.timing = machining_time(machine, result.cc, result.joints, config.tool.feed_mm_s,
                                       result.link, safe_z_mm=result.safe_z_mm)
    with stage("gcode"):
        comments = [f"ofdpath plan: {mesh.path}", f"strategy {strategy} at {alpha:.2f} deg",
                    f"ball r {r:g} mm, scallop {config.tool.scallop_mm:g} mm, F0 {config.tool.feed_mm_s:g} mm/s"]
        feed_in = np.concatenate([[config.tool.feed_mm_s], result.timing.feed_mm_s])
        result.program = write_program(result.joints, feed_in, result.link,
                                       machine=machine, safe_z_mm=result.safe_z_mm,
                                       inverse_time=config.inverse_time, comments=comments)
    if config.verify:
        from ofdpath.verify import verify_program

        with stage("verify"):
            result.verify = verify_program(mesh, result.program, tool=config.tool, machine=machine,
                                           samples=config.verify_samples, seed=config.seed)
    return result
