"""The track strategies on a surface map: one :class:`ofdpath.paths.toolpath.Toolpath` each.

``contour`` (closed rings, O-grid ``ξ`` lines), ``spiral`` (one continuous piece between the
same rings), ``radial`` (O-grid rays, inserted hierarchically) and ``zigzag`` (H-grid lines at
the angle ``α``, boustrophedon). :func:`plan_tracks` builds the grid
(:mod:`ofdpath.paths.grid`), spaces its lines by the strip width
(:mod:`ofdpath.paths.spacing`), orders and links the pieces (:mod:`ofdpath.paths.linking`) and
packs the result (:func:`ofdpath.paths.toolpath.build_toolpath`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from matplotlib.path import Path as _MplPath

from ofdpath._types import FloatArray
from ofdpath.config import ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.paths import grid as G
from ofdpath.paths.grid import polygon_centroid
from ofdpath.paths.linking import domain_polygon, link_pieces, order_pieces, ordered_pieces
from ofdpath.paths.spacing import (
    SAFETY, TrackFamily, TrackSamples, apply_trim, cut_pieces, decimate, family_from_grid,
    level_tracks, map_uv, merge_samples, sample_on_lattice, sample_tracks, trim_redundant,
    unit_tangents,
)
from ofdpath.paths.toolpath import Piece, Toolpath, build_toolpath
from ofdpath.paths.width import WidthModel, track_widths

__all__ = ["STRATEGIES", "plan_tracks"]

STRATEGIES = ("contour", "spiral", "radial", "zigzag")

# Tracks a link may go to from the end of a piece: after trimming, the piece that continues
# the cut is often a few tracks away.
_NEIGHBOURS = (1, -1, 2, -2, 3, -3, 4, -4)


def plan_tracks(smap, *, strategy: str, tool: ToolConfig, curv=None,
                centre_uv=None, alpha_deg: float = 0.0, chord_tol_mm: float = 0.005,
                max_step_mm: float | None = None, spiral: bool = False,
                width_fn: Callable[[FloatArray], FloatArray] | None = None,
                axis: FloatArray | None = None,
                link_max_mm: float | None = None, refine: bool = True,
                trim: bool = False) -> Toolpath:
    """Plan the tracks of one strategy on a surface map.

    Parameters
    ----------
    smap : surface.locate.SurfaceMap
        The UV <-> surface maps (its ``boundary_uv[0]`` is the outer outline; other loops are
        holes, which split the tracks).
    strategy : ``"contour"``, ``"spiral"``, ``"radial"`` or ``"zigzag"``.
    tool : ToolConfig — ball radius and scallop height for eq 2.1.
    curv : Curvature or None — per-vertex curvature of ``smap``'s mesh (None: flat widths).
    centre_uv : (2,) O-grid centre (contour, spiral, radial); default the UV centroid.
    alpha_deg : zigzag line direction in UV, degrees from +u.
    chord_tol_mm, max_step_mm : CC spacing along a track: chordal deviation and the longest
        step (default ``min(2, 2 sqrt(8 h r))`` mm).
    spiral : with ``strategy="contour"``, cut the rings as one spiral instead.
    width_fn : ``kappa -> w`` override of :func:`ofdpath.field.ofd.strip_width`.
    axis : a flat or bull-nose cutter's fixed axis (:class:`~ofdpath.paths.width.WidthModel`).
    link_max_mm : longest fed link between pieces (default 2 strip widths, flat).
    refine : run the paper's bisection check after the predicted spacing.
    trim : EXPERIMENTAL, off by default: drop the stretches of contour/zigzag tracks that their
        neighbours already cover (:func:`trim_redundant`). It shortens an off-centre contour on
        the demo surface three-fold with full coverage, but leaves gaps on the crown 19.stl.

    Returns
    -------
    Toolpath
    """
    if strategy not in STRATEGIES:
        raise ConfigError(f"--strategy: expected one of {', '.join(STRATEGIES)}, got {strategy!r}")
    for name, v in (("--chord-tol", chord_tol_mm), ("--max-step", max_step_mm)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise ConfigError(f"{name}: must be a positive number of mm, got {v!r}")
    if not np.isfinite(alpha_deg):
        raise ConfigError(f"--angle: must be finite, got {alpha_deg!r}")
    width = WidthModel(tool, curv, smap.F, width_fn=width_fn, axis=axis)
    wflat = width.flat
    max_step = float(max_step_mm) if max_step_mm is not None else min(2.0, 2.0 * wflat)
    dense = min(max_step, wflat) / 4.0
    # The spacing check measures point-to-polyline distances, so it can sample coarser.
    coarse = min(max_step, wflat) / 2.0
    link_max = float(link_max_mm) if link_max_mm is not None else 2.0 * wflat
    outer = _outer(smap)
    domain = domain_polygon(smap)
    if strategy == "contour" and spiral:
        strategy = "spiral"

    if strategy == "zigzag":
        grid = G.h_grid(outer, alpha_deg)
        fam = family_from_grid(grid, along="xi", name="zigzag")
        A = level_tracks(smap, fam, width, step_mm=coarse, refine=refine)
        drop = trim_redundant(A) if trim else np.zeros_like(A.inside)
        A = apply_trim(sample_tracks(smap, fam, A.s, step_mm=dense), A, drop)
        per = cut_pieces(A, closed=False)
        order = order_pieces(per, link_max_mm=link_max, domain=domain, smap=smap,
                                     neighbours=_NEIGHBOURS if trim else (1, -1))
    else:
        c = _grid_centre(smap, outer, centre_uv)
        grid = G.o_grid(c, outer)
        if strategy in ("contour", "spiral"):
            fam = family_from_grid(grid, along="eta", reverse_s=True, name="contour")
            A = level_tracks(smap, fam, width, step_mm=coarse, refine=refine)
            if strategy == "contour":
                drop = trim_redundant(A) if trim else np.zeros_like(A.inside)
                A = apply_trim(sample_tracks(smap, fam, A.s, step_mm=dense), A, drop)
                per = cut_pieces(A, closed=True)
                order = order_pieces(per, link_max_mm=link_max, domain=domain, smap=smap,
                                     neighbours=_NEIGHBOURS if trim else (1, -1))
            else:
                S = _spiral_samples(smap, fam, A.s, width, step_mm=dense)
                per = cut_pieces(S, closed=False)
                order = ordered_pieces(per, boustrophedon=False)
        else:  # radial
            fam = family_from_grid(grid, along="xi", name="radial")
            A = _radial_rays(smap, fam, width, step_mm=dense)
            per = cut_pieces(A, closed=False)
            order = order_pieces(per, link_max_mm=max(link_max, 8.0 * wflat), domain=domain,
                                 smap=smap, cyclic=True)
            link_max = max(link_max, 8.0 * wflat)
    order = _with_widths(smap, [_thin(p, chord_tol_mm, max_step) for p in order], width)
    arrays = link_pieces(smap, order, width=width, link_max_mm=link_max, step_mm=max_step)
    meta = {"levels": np.asarray(A.s), "grid": grid.kind}
    if strategy == "spiral":
        meta["laps"] = len(A.s) + 1
    return build_toolpath(arrays, strategy, **meta)


def _outer(smap) -> FloatArray:
    loops = smap.boundary_uv
    if not loops:
        raise ConfigError("tracks: the surface has no boundary loop to build a grid on")
    return np.asarray(loops[0], float)


def _default_centre(smap, outer: FloatArray) -> FloatArray:
    c = polygon_centroid(outer)
    _, face, _, inside = smap.to_3d(c[None])
    if inside[0]:
        return c
    # The centroid may fall into a hole or outside a non-convex outline: nearest vertex in UV.
    d = np.linalg.norm(smap.UV - c, axis=1)
    return smap.UV[int(np.argmin(d))].copy()


def _grid_centre(smap, outer: FloatArray, centre_uv) -> FloatArray:
    """The O-grid centre: ``centre_uv`` if it lies on the surface, else pulled inside."""
    if centre_uv is None:
        return _default_centre(smap, outer)
    c = np.asarray(centre_uv, dtype=np.float64).reshape(-1)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ConfigError(f"centre_uv: expected two finite numbers, got {centre_uv!r}")
    if _MplPath(outer).contains_point(c):
        return c
    # A detected centre off the domain: the nearest domain point, nudged toward the centroid
    # so that the rings around it do not start on the outline.
    q = smap.nearest_inside(c[None])[0][0]
    return q + 0.05 * (polygon_centroid(outer) - q)


def _thin(p: Piece, chord_tol_mm: float, max_step_mm: float) -> Piece:
    return p.take(decimate(p.P, chord_tol_mm=chord_tol_mm, max_step_mm=max_step_mm))


def _with_widths(smap, pieces: list[Piece], width: WidthModel) -> list[Piece]:
    """Fill every piece's ``width`` at its (thinned) points, one batch for all pieces."""
    if not pieces:
        return pieces
    cat = lambda name: np.concatenate([getattr(p, name) for p in pieces])  # noqa: E731
    w = track_widths(smap, width, cat("face"), cat("bary"), cat("normal"), cat("tangent"))
    w = np.where(np.isfinite(w), w, width.flat)
    cuts = np.cumsum([len(p.face) for p in pieces])[:-1]
    for p, wp in zip(pieces, np.split(w, cuts)):
        p.width = wp
    return pieces


def _spiral_samples(smap, fam: TrackFamily, levels: FloatArray, width: WidthModel, *,
                    step_mm: float) -> TrackSamples:
    """One spiral through the ring levels, sampled as a single track.

    Lap ``j`` runs once around while the level goes linearly from ring ``j − 1`` to ring ``j``,
    so the gap between two laps at any angle is a blend of two ring gaps (each within ``w``).
    The first lap starts next to the boundary and the last one winds into the centre, so the
    spiral never touches itself.
    """
    L = np.asarray(levels, float)
    a = np.concatenate([[0.1 * L[0]], L])
    b = np.concatenate([L, [L[-1] + 0.9 * (1.0 - L[-1])]])
    ring = sample_tracks(smap, fam, L, step_mm=step_mm, width=None)
    t = ring.t
    S = a[:, None] + (b - a)[:, None] * t[None, :]
    uv = fam.fn(S, t[None, :])                                 # (laps, m, 2)
    # Chain the laps (drop each lap's duplicate last sample) into one track.
    uv1 = np.concatenate([uv[:, :-1].reshape(-1, 2), uv[-1:, -1]], 0)[None]
    P, face, bary, inside = map_uv(smap, uv1)
    nrm = np.full_like(P, np.nan)
    if inside.any():
        nrm[inside] = smap.normals_at(face[inside], bary[inside])
    tan = unit_tangents(P, False)
    tt = np.linspace(0.0, 1.0, uv1.shape[1])
    return TrackSamples(s=np.array([0.0]), t=tt, uv=uv1, P=P, face=face, bary=bary,
                        inside=inside, normal=nrm, tangent=tan, width=np.full(face.shape, np.nan))


def _radial_rays(smap, fam: TrackFamily, width: WidthModel, *, step_mm: float,
                 k0: int = 8, max_levels: int = 12) -> TrackSamples:
    """Rays of the O-grid inserted level by level where two neighbours are farther than ``w``.

    A ray inserted at level ``L`` starts (toward the centre) only where its two neighbours are
    more than ``w`` apart, so the rays do not crowd at the centre. Outside its span a ray is
    marked outside.
    """
    eta = np.arange(k0) / k0
    base = sample_tracks(smap, fam, eta, step_mm=step_mm, width=width)
    t = base.t
    A = base
    for _ in range(max_levels):
        K = len(A.s)
        j = (np.arange(K) + 1) % K
        d = np.linalg.norm(A.P[j] - A.P, axis=-1)             # partner distance at equal ξ
        both = A.inside & A.inside[j]
        wmin = np.fmin(A.width, A.width[j])
        over = both & (d > SAFETY * wmin)
        need = over.any(axis=1)
        if not need.any():
            break
        gaps = np.flatnonzero(need)
        s_next = np.where(j == 0, A.s[0] + 1.0, A.s[j])
        new_s = 0.5 * (A.s[gaps] + s_next[gaps])
        first = np.argmax(over[gaps], axis=1)
        start = np.maximum(first - 1, 0)
        B = sample_on_lattice(smap, fam, np.mod(new_s, 1.0), t, width)
        span = np.arange(len(t))[None, :] >= start[:, None]
        B.inside &= span
        for key in ("P", "bary", "normal", "tangent"):
            getattr(B, key)[~B.inside] = np.nan
        B.face[~B.inside] = -1
        B.width[~B.inside] = np.nan
        A = merge_samples(A, B)
    return A
