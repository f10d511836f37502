"""The stage products: ``Analysis`` -> ``Toolpath`` -> ``Program``, and the ``Plan`` of a run.

Each is a frozen dataclass made once by one stage and only read after that:

- :class:`Analysis` (:func:`ofdpath.plan.analyse.analyse`): the surface and what the paper
  derives from it before any track exists: curvature, the harmonic map, the feed field, the
  orientation field, the detected pattern and the pattern regions.
- :class:`ofdpath.paths.toolpath.Toolpath` (a track generator of :mod:`ofdpath.paths`): CC points
  in cut order.
- :class:`Program` (:func:`ofdpath.plan.realise.realise`): a toolpath carried through the tool
  axis, cutter location, kinematics, time and G-code, and (once settled) its verification.
- :class:`Plan` (:func:`ofdpath.plan.planner.plan`): the analysis, the program kept and what
  the planner weighed on the way; ``summary()`` is plan.json.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ofdpath.check.verify import VerifyResult
from ofdpath.config import PlanConfig
from ofdpath.field.moments import Detection
from ofdpath.field.ofd import FeedField
from ofdpath.field.raster import OrientationField
from ofdpath.field.regions import Region
from ofdpath.machine.axis import AxisResult, feed_directions
from ofdpath.machine.controller_model import ModelTime
from ofdpath.machine.machines import Machine
from ofdpath.machine.shape import lead_tilt
from ofdpath.machine.timing import Timing
from ofdpath.paths.isoscallop import smallest_curvature
from ofdpath.paths.toolpath import Toolpath
from ofdpath.surface.curvature import Curvature
from ofdpath.surface.harmonic import Flattening
from ofdpath.surface.intake import Mesh
from ofdpath.surface.locate import SurfaceMap
from ofdpath.surface.proximity import MeshDistance

__all__ = ["Analysis", "Program", "Plan", "jsonable", "rounded"]


@dataclass(frozen=True, eq=False)
class Analysis:
    """The analysed surface: what every track generator and the planner read.

    Attributes
    ----------
    mesh : the intake-validated mesh, placed on the table (part coordinates, +Z to the tool).
    config : the run's options.
    machine : the machine the program is for.
    curvature : principal curvatures and directions per vertex.
    flattening : the harmonic map's result (``uv (n, 2)``, boundary kind, distortion).
    smap : point maps between the parameter plane and the surface of ``flattening``.
    square_smap : the harmonic SQUARE map (iso-u / iso-v), ``smap`` itself when the
        flattening is square; None when no strategy of the run needs it.
    feed : optimal feed directions and strip widths per vertex (eq 2.1-2.2).
    field : the feed directions rasterised in the parameter plane.
    detection : the pattern of the field (moment invariants).
    regions : the pattern regions of the detection map (two or more: ``regions`` strategy).
    distance : closest-point queries on the design surface.
    time_floor_s : lower bound of the cutting time of any program keeping eq 2.1's strip
        width (:func:`ofdpath.machine.timing.time_floor`), s.
    part : the whole part when ``mesh`` is a selection of its faces (same coordinates), else
        None; the faces it holds beyond ``mesh`` are never finished but stay in every
        collision and gouge check.
    part_distance : closest-point queries on ``part`` (None without a part).
    tool_axis : the fixed axis (unit, part coordinates) a flat or bull-nose cutter is held on
        (``--axis fixed``): the feed directions, strip widths and tracks are planned for it.
        None where the axis follows the surface (a ball's every mode, an inclined cutter's
        lead).
    """

    mesh: Mesh
    config: PlanConfig
    machine: Machine
    curvature: Curvature
    flattening: Flattening
    smap: SurfaceMap
    square_smap: SurfaceMap | None
    feed: FeedField
    field: OrientationField
    detection: Detection
    regions: tuple[Region, ...]
    distance: MeshDistance
    time_floor_s: float
    part: Mesh | None = None
    part_distance: MeshDistance | None = None
    tool_axis: tuple[float, float, float] | None = None

    @cached_property
    def face_kappa_min(self) -> np.ndarray:
        """(m,) float, 1/mm: the smaller normal curvature of every face at its centre
        (:func:`ofdpath.paths.isoscallop.smallest_curvature`), the same for every iso-scallop
        solve of the plan (each candidate and settling step)."""
        fid, centre, nrm = self.smap.face_centres
        return smallest_curvature(self.curvature, self.mesh.F, fid, centre, nrm)

    @property
    def obstacle(self) -> Mesh:
        """The surface the tool must not hit: the whole part, or the design surface itself."""
        return self.part if self.part is not None else self.mesh

    @property
    def clear_distance(self) -> MeshDistance:
        """Closest-point queries on :attr:`obstacle` (the collision and gouge checks)."""
        return self.part_distance if self.part_distance is not None else self.distance


@dataclass(frozen=True, eq=False)
class Program:
    """One toolpath carried through tool axes, cutter location, kinematics, time and G-code.

    Attributes
    ----------
    strategy, alpha_deg : the track strategy and its angle (zigzag, iso-planar), degrees.
    toolpath : the tracks the program was made from.
    axes : the tool-axis stage's result on ``toolpath`` (mode, reachability, tilt).
    cc, normal, axis, centre : (N, 3) contact points, surface normals, tool axes and ball
        centres in cut order (after lifts, inserted points and turns), mm.
    track : (N,) int track id; link : (N,) int8 how the tool arrives (0 cut, 1 fed link,
        2 retract).
    joints : (N, 5) machine joints (X Y Z mm, two rotaries in degrees).
    timing : eq 2.8-2.9 times of the program (the paper's figure).
    controller : the program's time on LinuxCNC 2.9's trajectory planner, predicted by
        :mod:`ofdpath.machine.controller_model` from the G-code; ``time_s`` is its total, the
        time the planner minimises and a user reads.
    gcode : the program text ('' for a quick estimate).
    safe_z_mm : machine Z above which any table rotation is clear.
    lift_mm : (N,) how far the ball was lifted out of a groove at each point.
    n_dropped, n_turned, n_blocked_ends : CC points left out, retract ends turned in place,
        retract ends no axis clears.
    width_factor : the spacing as a multiple of the strip width (settling changes it).
    verify : the simulation of ``gcode`` (None until verified).
    """

    strategy: str
    alpha_deg: float | None
    toolpath: Toolpath
    axes: AxisResult
    cc: np.ndarray
    normal: np.ndarray
    axis: np.ndarray
    centre: np.ndarray
    track: np.ndarray
    link: np.ndarray
    joints: np.ndarray
    timing: Timing
    controller: ModelTime
    gcode: str
    safe_z_mm: float
    lift_mm: np.ndarray
    n_dropped: int = 0
    n_turned: int = 0
    n_blocked_ends: int = 0
    width_factor: float = 1.0
    verify: VerifyResult | None = None

    @property
    def time_s(self) -> float:
        """The machine's time: the controller model's total (s)."""
        return float(self.controller.time_s)

    def time_causes(self) -> dict:
        """Where the controller's time goes, against eq 2.9 (s).

        ``feed_moves``: the cutting and fed-link moves, split into those that turn the rotaries
        (LinuxCNC 2.9 blends them parabolically, each planned to stop, with half the
        acceleration) and those in X Y Z only (accelerations, tangent and arc blends within
        ``G64 P``); ``links``: retracts, rapids and plunges; ``axis_capped_s``: what eq 2.8's
        axis speed caps already take from the programmed feed (inside eq 2.9's figure). The
        controller's time per program line (the model's) gives the split.
        """
        t, c = self.timing, self.controller
        fed = self.link[1:] != 2
        turns = fed & (np.abs(np.diff(self.joints[:, 3:], axis=0)) > 1e-9).any(axis=1)
        eq_rot = float(t.segment_time_s[turns].sum())
        eq_fed = float(t.cut_time_s + t.link_time_s)
        eq_links = float(t.rapid_time_s)
        lines = self.gcode.split("\n")
        rapid = np.array([ln.startswith("G0") for ln in lines] + [False])
        # A plunge is the G1 line right after the rapid that ends over its point.
        plunge = np.concatenate([[False], rapid[:-1]]) & ~rapid
        link_line = rapid | plunge
        ln = np.fromiter(c.line_time_s.keys(), dtype=np.int64, count=len(c.line_time_s))
        sec = np.fromiter(c.line_time_s.values(), dtype=np.float64, count=len(c.line_time_s))
        ok = (ln >= 1) & (ln <= len(lines))
        ctrl_links = float(sec[ok][link_line[ln[ok] - 1]].sum())
        ctrl_fed = c.time_s - ctrl_links
        ctrl_xyz = ctrl_fed - c.rotary_s

        def part(ctrl: float, eq: float) -> dict:
            return {"controller_s": rounded(ctrl, 3), "eq29_s": rounded(eq, 3),
                    "lost_s": rounded(ctrl - eq, 3)}

        return {
            "feed_moves": part(ctrl_fed, eq_fed),
            "rotary_moves": part(c.rotary_s, eq_rot),
            "xyz_moves": part(ctrl_xyz, eq_fed - eq_rot),
            "links": part(ctrl_links, eq_links),
            "axis_capped_s": rounded(float(t.capped_s.sum()), 3),
        }

    def lead_tilt_deg(self) -> tuple[np.ndarray, np.ndarray]:
        """The lead and tilt of the program's tool axes to the surface at each point, degrees
        (:func:`ofdpath.machine.shape.lead_tilt`; the feed direction from the path's central
        differences inside each cut piece); NaN where a point has no feed direction (a piece
        of one point)."""
        piece = np.cumsum(self.link != 0)
        lead, tilt = lead_tilt(self.normal, self.axis, feed_directions(self.cc, self.normal, piece))
        return np.degrees(lead), np.degrees(tilt)

    def lead_tilt_summary(self) -> dict:
        """``{"lead_deg": {min, median, max}, "tilt_deg": {min, median, max}}`` over the
        points that have a feed direction (plan.json's ``tool_axis`` for an inclined cutter)."""
        lead, tilt = self.lead_tilt_deg()
        ok = np.isfinite(lead)

        def stats(v: np.ndarray) -> dict:
            v = v[ok]
            if not len(v):
                return {"min": None, "median": None, "max": None}
            return {"min": rounded(v.min(), 3), "median": rounded(np.median(v), 3),
                    "max": rounded(v.max(), 3)}

        return {"lead_deg": stats(lead), "tilt_deg": stats(tilt)}

    def row(self) -> dict:
        """The compare.json / plan.json candidate row of this program (without the
        improvement)."""
        t = self.timing
        v = self.verify.to_json() if self.verify is not None else {}
        return {
            "strategy": self.strategy,
            "angle_deg": rounded(self.alpha_deg, 2),
            "n_cc": int(len(self.cc)),
            "n_tracks": int(len(np.unique(self.track))),
            "length_mm": rounded(t.length_mm, 2),
            "time_s": rounded(self.time_s, 2),
            "time_eq29_s": rounded(t.time_s, 2),
            "time_accel_s": rounded(t.time_accel_s, 2),
            "retracts": int(np.sum(self.link == 2)),
            "max_scallop_mm": v.get("max_scallop_mm"),
            "scallop_ok_fraction": v.get("scallop_ok_fraction"),
            "max_gouge_mm": v.get("max_gouge_mm"),
            "lifted_points": int(np.sum(self.lift_mm > 0)),
            "dropped_points": self.n_dropped,
            "turned_ends": self.n_turned,
            "blocked_ends": self.n_blocked_ends,
            "axis_mode": self.axes.mode,
            "max_tilt_deg": rounded(self.axes.max_tilt_deg, 2),
            "rotary_travel_deg": rounded(float(np.abs(np.diff(self.joints[:, 3:], axis=0)).sum()), 1),
        }


@dataclass(frozen=True, eq=False)
class Plan:
    """What one run of the planner produced: the analysis, the program kept, the candidates it
    weighed (plan.json rows), what it did to settle them (notes) and the stage timings.

    ``intake_options`` are the load options as the command line gave them (plan.json records
    them so that a run can be repeated); the planner leaves them empty.
    """

    analysis: Analysis
    program: Program
    candidates: tuple[dict, ...] = ()
    notes: tuple[str, ...] = ()
    timings_s: dict = field(default_factory=dict)
    intake_options: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """plan.json (SPEC §3)."""
        a, p = self.analysis, self.program
        det, tp, m = a.detection, p.timing, a.mesh
        return {
            "version": 1,
            "mesh": {
                "path": str(m.path),
                "vertices": int(len(m.V)),
                "faces": int(len(m.F)),
                "bbox_mm": [round(float(x), 4) for x in m.bbox_mm],
                "intake": jsonable(m.intake),
            },
            "params": jsonable({**a.config.to_dict(), "intake": self.intake_options}),
            "settings_sha256": settings_hash({**a.config.to_dict(), "intake": self.intake_options},
                                             m.intake.get("sha256")),
            "machine": a.machine.name,
            "pattern": {
                "name": det.pattern,
                "alpha_deg": rounded(det.alpha_deg),
                "beta_deg": rounded(det.beta_deg),
                "centre_xy": jsonable(det.centre_xy),
                "distances": {k: rounded(v, 5) for k, v in det.distances.items()},
                "confidence": rounded(det.confidence, 4),
                "nearest": det.nearest,
            },
            "strategy": p.strategy,
            "strategy_angle_deg": rounded(p.alpha_deg),
            "candidates": list(self.candidates),
            "regions": ([{"id": i, **jsonable(r)} for i, r in enumerate(p.toolpath.meta["regions"])]
                        if p.strategy == "regions" else
                        [{"id": 0, "pattern": det.pattern, "strategy": p.strategy,
                          "faces": int(len(m.F))}]),
            "regions_found": [{"pattern": r.pattern, "strategy": r.strategy,
                               "area_frac": rounded(r.area_frac, 3), "alpha_deg": rounded(r.alpha_deg, 2)}
                              for r in a.regions],
            "flatten": {
                "method": a.flattening.method,
                "boundary": a.flattening.boundary,
                "flipped": int(a.flattening.flipped),
                "angle_distortion_p95": rounded(a.flattening.angle_distortion_p95),
            },
            "feed_directions": {
                "mode": a.feed.mode,
                "no_fit_vertices": int(a.feed.n_no_fit),
                "isotropic_fraction": rounded(float(np.mean(a.feed.isotropic)), 4),
                "strip_width_mm_p50": rounded(float(np.nanmedian(a.feed.w_mm)), 4),
            },
            # An inclined cutter's strip width follows its lead: plan.json says how far it
            # leaned (a ball's summary is as it always was).
            "tool_axis": (p.axes.summary() if a.config.tool.is_ball
                          else {**p.axes.summary(), **p.lead_tilt_summary()}),
            "cutter_location": {
                "lifted_points": int(np.sum(p.lift_mm > 0)),
                "max_lift_mm": rounded(float(p.lift_mm.max()) if len(p.lift_mm) else 0.0),
                "dropped_points": int(p.n_dropped),
            },
            "toolpath": {
                "n_cc": int(len(p.cc)),
                "n_tracks": int(len(np.unique(p.track))),
                "length_mm": rounded(tp.length_mm, 3),
                "time_s": rounded(p.time_s, 3),
                "time_eq29_s": rounded(tp.time_s, 3),
                "time_accel_s": rounded(tp.time_accel_s, 3),
                # LinuxCNC 2.9's planner (the controller model): where its time goes.
                "controller": {
                    "model": "LinuxCNC 2.9 trajectory planner (ofdpath.machine.controller_model)",
                    "rapid_s": rounded(p.controller.rapid_s, 3),
                    "rotary_s": rounded(p.controller.rotary_s, 3),
                    "xyz_s": rounded(p.controller.xyz_s, 3),
                    "blocks": int(p.controller.blocks),
                    "segments": int(p.controller.segments),
                    "blend_arcs": int(p.controller.arcs),
                    "time_lost_s": p.time_causes(),
                },
                "cut_time_s": rounded(tp.cut_time_s, 3),
                "link_time_s": rounded(tp.link_time_s, 3),
                "rapid_time_s": rounded(tp.rapid_time_s, 3),
                "feed_mean_mm_s": rounded(tp.feed_mean_mm_s, 3),
                # Time the fed moves lose to each axis' speed limit (eq 2.8).
                "axis_capped_s": {name: rounded(float(v), 3) for name, v in
                                  zip(a.machine.axis_names, tp.capped_s)},
                "retracts": int(np.sum(p.link == 2)),
                "safe_z_mm": rounded(p.safe_z_mm, 3),
                "spacing_factor": rounded(p.width_factor, 3),
                "time_floor_s": rounded(a.time_floor_s, 3),
                "floor_ratio": rounded(a.time_floor_s / p.time_s if p.time_s else None, 4),
            },
            "verify": p.verify.to_json() if p.verify is not None else None,
            "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
            "notes": list(self.notes),
        }


def settings_hash(params: dict, mesh_sha256: str | None) -> str:
    """The hash of what a plan depends on: its settings (``params`` as plan.json records
    them), the mesh file's bytes (``mesh_sha256``) and the ofdpath version. Equal hashes mean
    a rerun would plan the same part with the same settings (``batch --resume``)."""
    from ofdpath import __version__

    blob = json.dumps({"params": jsonable(params), "mesh_sha256": mesh_sha256,
                       "ofdpath": __version__}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def rounded(v, nd: int = 4):
    """``v`` rounded to ``nd`` decimals as a float; None stays None, a non-number as it is."""
    if v is None:
        return None
    try:
        return round(float(v), nd)
    except (TypeError, ValueError):
        return v


def jsonable(obj):
    """``obj`` with numpy arrays and scalars turned into JSON's lists and numbers."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj)
    if isinstance(obj, (np.integer, int)) and not isinstance(obj, bool):
        return int(obj)
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    return obj
