"""The strategies the planner weighs, and the one door from a strategy name to its tracks.

:func:`make_tracks` sends a strategy to its track generator (the pattern strategies of
:mod:`ofdpath.paths.strategies`, the baselines, iso-scallop rings, regions); every generator
returns a :class:`Toolpath` and none builds a program. :func:`auto_candidates` lists what
``auto`` weighs; :func:`planar_angle` weighs iso-planar's plane angles the way zigzag angles
are weighed, by the quick estimate of each angle's program.
"""

from __future__ import annotations

import numpy as np

from ofdpath.field.ofd import widths
from ofdpath.field.regions import dominant_angle_deg, segment
from ofdpath.machine.shape import fixed_width
from ofdpath.paths.baselines import BASELINES, PLANAR_ANGLES_DEG, baseline_tracks
from ofdpath.paths.isoscallop import isoscallop_tracks
from ofdpath.paths.regions import plan_regions
from ofdpath.paths.strategies import STRATEGIES as TRACK_STRATEGIES
from ofdpath.paths.strategies import plan_tracks
from ofdpath.paths.toolpath import Toolpath
from ofdpath.paths.width import WidthModel
from ofdpath.plan.products import Analysis
from ofdpath.plan.realise import realise
from ofdpath.plan.stages import StageTimer

__all__ = ["PATTERN_STRATEGY", "auto_candidates", "make_tracks", "planar_angle",
           "needs_square_map"]

#: Detected pattern -> track strategy (SPEC §1).
PATTERN_STRATEGY = {"curl": "contour", "spiral": "spiral", "star": "radial", "shear": "zigzag"}


def needs_square_map(strategies) -> bool:
    """Whether any of ``strategies`` runs on the harmonic square map (iso-u, iso-v; auto
    weighs both)."""
    return any(s in ("auto", "iso-u", "iso-v") for s in strategies)


def _centre_uv(analysis: Analysis):
    det = analysis.detection
    if det.centre_xy is not None:
        return tuple(analysis.field.cell_to_uv(np.asarray(det.centre_xy, float)))
    return None


def make_tracks(analysis: Analysis, strategy: str, alpha_deg: float | None, *,
                width_factor: float = 1.0, local_factor=None) -> Toolpath:
    """Tracks of any strategy on the analysed surface.

    Parameters
    ----------
    strategy : a pattern strategy (contour, spiral, radial, zigzag), a baseline, ``iso-scallop``
        or ``regions``.
    alpha_deg : the zigzag or iso-planar angle, degrees (iso-planar needs one: see
        :func:`planar_angle`).
    width_factor : the spacing as a multiple of the strip width (settling passes it).
    local_factor : (m,) per-face factor on the strip width (iso-scallop only).
    """
    config = analysis.config
    axis = analysis.tool_axis
    if width_factor == 1.0:
        width_fn = None
    elif axis is not None:
        def width_fn(kappa, incl, beta, k_along):
            return width_factor * fixed_width(config.tool, incl, beta, kappa, k_along)
    else:
        def width_fn(kappa, k_along=0.0):
            return width_factor * widths(kappa, k_along, tool=config.tool)[0]

    if strategy == "regions":
        regions = list(analysis.regions) or segment(analysis.field, analysis.detection)
        return plan_regions(analysis, regions, width_fn=width_fn)
    if strategy in TRACK_STRATEGIES:
        return plan_tracks(analysis.smap, strategy=strategy, tool=config.tool,
                           curv=analysis.curvature, centre_uv=_centre_uv(analysis),
                           alpha_deg=float(alpha_deg or 0.0), chord_tol_mm=config.chord_tol_mm,
                           max_step_mm=config.max_step_mm, width_fn=width_fn, axis=axis)
    if strategy == "iso-scallop":
        width = WidthModel(config.tool, analysis.curvature, analysis.mesh.F, width_fn=width_fn,
                           axis=axis)
        return isoscallop_tracks(analysis.smap, width, chord_tol_mm=config.chord_tol_mm,
                                 max_step_mm=config.max_step_mm, local_factor=local_factor,
                                 kappa_min=None if axis is not None else analysis.face_kappa_min)
    return baseline_tracks(analysis, strategy, angle_deg=alpha_deg, width_fn=width_fn)


def planar_angle(analysis: Analysis, stage: StageTimer) -> tuple[float, Toolpath]:
    """Iso-planar's plane angle and its tracks: the user's ``--angle`` when iso-planar is the
    strategy asked for, else the angle of :data:`PLANAR_ANGLES_DEG` whose program the quick
    estimate (eq 2.8, :func:`realise` with ``quick=True``) finds fastest."""
    config = analysis.config
    if config.strategy == "iso-planar" and config.angle_deg is not None:
        angles: tuple[float, ...] = (float(config.angle_deg),)
    else:
        angles = PLANAR_ANGLES_DEG
    best = None
    for a in angles:
        with stage("tracks"):
            tp = make_tracks(analysis, "iso-planar", a)
        if len(angles) == 1:
            return a, tp
        t = realise(analysis, tp, "iso-planar", a, stage, verify=False, quick=True).time_s
        if best is None or t < best[0]:
            best = (t, a, tp)
    return best[1], best[2]


def auto_candidates(analysis: Analysis) -> list[tuple[str, float | None]]:
    """Strategies ``auto`` weighs, as ``(strategy, angle)``: the detected pattern's (or the
    nearest template's when none matched), zigzag along and across the field's dominant
    orientation, every baseline (so that auto is never slower than a strategy the tool could
    have planned; iso-planar's angle None: :func:`planar_angle` chooses it), iso-scallop rings
    and, where the detection map holds two or more patterns, ``regions``."""
    det = analysis.detection
    alpha = det.alpha_deg if det.alpha_deg is not None else dominant_angle_deg(analysis.field)
    if det.pattern in PATTERN_STRATEGY:
        primary = PATTERN_STRATEGY[det.pattern]
    else:
        nearest = det.nearest or min(det.distances, key=det.distances.get)
        primary = PATTERN_STRATEGY[nearest]

    def wrap(a: float) -> float:
        return round(((a + 90.0) % 180.0) - 90.0, 6)

    cands: list[tuple[str, float | None]] = [(primary, wrap(alpha) if primary == "zigzag" else None)]
    for a in (alpha, alpha + 90.0):
        if ("zigzag", wrap(a)) not in cands:
            cands.append(("zigzag", wrap(a)))
    cands += [(b, None) for b in BASELINES]
    # Beyond the paper: rings one local strip width apart on the surface (iso-scallop).
    cands.append(("iso-scallop", None))
    if len(analysis.regions) >= 2:
        # Several patterns: each region machined with its own strategy.
        cands.append(("regions", None))
    return cands
