"""The competing strategies of the paper's comparisons, built on the track stage
(:mod:`ofdpath.paths.spacing`, :mod:`ofdpath.paths.linking`).

Every baseline returns a :class:`ofdpath.paths.toolpath.Toolpath`; the caller carries it through
the same tool-axis, kinematics, time and G-code stages as the planned strategies
(:func:`ofdpath.plan.realise.realise`), so a comparison differs only in the tracks.

- ``iso-u`` / ``iso-v``: zigzag along the coordinate lines ``v = const`` / ``u = const`` of the
  harmonic SQUARE map, spaced by the strip-width rule (:func:`ofdpath.paths.spacing.level_tracks`).
- ``iso-planar``: the "parallel finishing" of commercial CAM: the surface cut by parallel
  vertical planes (normal ``(cos θ, sin θ, 0)``); the planner weighs several angles θ by
  machining time (eq 2.8) as it weighs zigzag angles. The planes are spaced so that the 3D gap between neighbouring cuts ALONG THE
  SURFACE stays within the strip width: ``Δc = w · |∇_S φ|`` (``φ = d·x``).
- ``sfc``: an adaptive Hilbert curve in UV through quadtree cells whose 3D size is about the
  strip width (after Anotaipaiboon & Makhanov), clipped to the domain and linked.
- ``offset``: contour-parallel rings, level sets of the distance to the boundary along the
  surface (edge-graph Dijkstra), spaced by the strip-width rule; our stand-in for NX's
  "follow periphery".

The level-set baselines (``iso-planar``, ``offset``) share :func:`level_set_tracks`: any
per-vertex scalar ``φ``, linear on each face, gives tracks as its level sets (exactly the
mesh/plane intersection for ``φ = d·x``), with levels placed by integrating the density
``max 1 / (w |∇_S φ|)`` over the range of ``φ``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ofdpath import _jit
from ofdpath._types import FloatArray, IntArray
from ofdpath.config import BASELINES
from ofdpath.errors import ConfigError
from ofdpath.geom import face_gradients, unit
from ofdpath.paths.linking import domain_polygon, link_pieces, order_pieces
from ofdpath.paths.spacing import (
    TrackFamily, TrackSamples, cut_pieces, decimate, level_tracks, sample_tracks,
)
from ofdpath.paths.toolpath import Piece, Toolpath, build_toolpath
from ofdpath.paths.width import WidthModel, every, track_widths
from ofdpath.surface.proximity import mesh_cached

__all__ = ["BASELINES", "PLANAR_ANGLES_DEG", "baseline_tracks", "iso_tracks",
           "planar_tracks", "sfc_tracks", "offset_tracks", "level_set_tracks", "hilbert_curve",
           "adaptive_hilbert", "boundary_distance", "level_contours"]

PLANAR_ANGLES_DEG = (0.0, 45.0, 90.0, 135.0)

# Share of the strip width the level spacing uses (the level-set baselines have no
# bisection check, so the margin is a little larger than spacing.SAFETY, 0.995).
_SAFETY = 0.95
# Smallest surface gradient of a level-set scalar that the spacing honours (a wall within
# about 11 degrees of facing the planes is cut at the spacing of this gradient).
_MIN_GRADIENT = 0.2

WidthFn = Callable[[FloatArray], FloatArray]


# ----------------------------------------------------------------------------------------------
# Entry point
# ----------------------------------------------------------------------------------------------

def baseline_tracks(analysis, strategy: str, *, angle_deg: float | None = None,
                    width_fn: WidthFn | None = None) -> Toolpath:
    """Tracks of baseline ``strategy`` on an analysed surface.

    Parameters
    ----------
    analysis : ofdpath.plan.products.Analysis
        Its ``mesh``, ``config``, ``curvature``, ``smap`` and, for ``iso-u`` / ``iso-v``,
        ``square_smap`` (the harmonic square map) are used.
    strategy : one of :data:`BASELINES`.
    angle_deg : plane angle of ``iso-planar``, degrees from +X (required there; the planner
        chooses it among :data:`PLANAR_ANGLES_DEG` unless the user gave one).
    width_fn : ``kappa (k,) -> w (k,)`` mm, override of the strip width (the repair loop passes
        a multiple of :func:`ofdpath.field.ofd.strip_width`).

    Returns
    -------
    Toolpath
        ``meta["angle_deg"]`` holds the plane angle for ``iso-planar``.
    """
    if strategy not in BASELINES:
        raise ConfigError(f"--strategy: expected one of {', '.join(BASELINES)}, got {strategy!r}")
    cfg = analysis.config
    width = WidthModel(cfg.tool, analysis.curvature, analysis.mesh.F, width_fn=width_fn,
                       axis=analysis.tool_axis)
    kw = dict(chord_tol_mm=cfg.chord_tol_mm, max_step_mm=cfg.max_step_mm)
    if strategy in ("iso-u", "iso-v"):
        if analysis.square_smap is None:
            raise ValueError(f"{strategy} needs the analysis' square map (analyse(..., square=True))")
        return iso_tracks(analysis.square_smap, width, along=strategy[-1], **kw)
    if strategy == "sfc":
        return sfc_tracks(analysis.smap, width, **kw)
    if strategy == "offset":
        mesh = analysis.mesh
        # The same for every offset program of a plan (each settling step plans them again):
        # computed once per mesh.
        phi = mesh_cached("edge-boundary-distance", mesh.V, mesh.F,
                          lambda: _frozen(boundary_distance(mesh.V, mesh.F, mesh.boundary_loops)))
        return offset_tracks(analysis.smap, width, phi, **kw)
    if angle_deg is None:
        raise ValueError("iso-planar needs its plane angle")
    return planar_tracks(analysis.smap, width, float(angle_deg), **kw)


# ----------------------------------------------------------------------------------------------
# Shared assembly
# ----------------------------------------------------------------------------------------------

def _defaults(width: WidthModel, max_step_mm: float | None) -> tuple[float, float, float]:
    """(max step, dense sampling step, longest fed link), mm — as
    :func:`ofdpath.paths.strategies.plan_tracks`."""
    wflat = width.flat
    max_step = float(max_step_mm) if max_step_mm is not None else min(2.0, 2.0 * wflat)
    return max_step, min(max_step, wflat) / 4.0, 2.0 * wflat


def _finish(smap, order: list[Piece], width: WidthModel, *, strategy: str, chord_tol_mm: float,
            max_step_mm: float, link_max_mm: float, **meta) -> Toolpath:
    """Thin pieces to CC points, fill their widths, link them and pack the toolpath."""
    order = [p.take(decimate(p.P, chord_tol_mm=chord_tol_mm, max_step_mm=max_step_mm))
             for p in order]
    if order:
        cat = lambda name: np.concatenate([getattr(p, name) for p in order])  # noqa: E731
        w = track_widths(smap, width, cat("face"), cat("bary"), cat("normal"), cat("tangent"))
        w = np.where(np.isfinite(w), w, width.flat)
        for p, wp in zip(order, np.split(w, np.cumsum([len(p.face) for p in order])[:-1])):
            p.width = wp
    arrays = link_pieces(smap, order, width=width, link_max_mm=link_max_mm, step_mm=max_step_mm)
    return build_toolpath(arrays, strategy, **meta)


def _polyline_tangents(P: FloatArray) -> FloatArray:
    """Unit tangents of a polyline ``(k, 3)`` (central differences, one-sided at the ends)."""
    d = np.empty_like(P)
    if len(P) < 2:
        return np.zeros_like(P)
    d[1:-1] = P[2:] - P[:-2]
    d[0] = P[1] - P[0]
    d[-1] = P[-1] - P[-2]
    return unit(d)


# ----------------------------------------------------------------------------------------------
# iso-u / iso-v
# ----------------------------------------------------------------------------------------------

def iso_tracks(smap, width: WidthModel, *, along: str, chord_tol_mm: float = 0.005,
               max_step_mm: float | None = None) -> Toolpath:
    """Zigzag along the coordinate lines of a square map ``smap`` (UV domain ``[0, 1]^2``).

    ``along="u"``: tracks are the lines ``v = s`` (they run along ``u``); ``along="v"``: the
    lines ``u = s``. Levels follow the strip-width rule of
    :func:`ofdpath.paths.spacing.level_tracks`.
    """
    if along not in ("u", "v"):
        raise ConfigError(f"iso tracks: along must be 'u' or 'v', got {along!r}")
    if along == "u":
        def fn(s, t):
            s, t = np.broadcast_arrays(np.asarray(s, float), np.asarray(t, float))
            return np.stack([t, s], axis=-1)
    else:
        def fn(s, t):
            s, t = np.broadcast_arrays(np.asarray(s, float), np.asarray(t, float))
            return np.stack([s, t], axis=-1)
    fam = TrackFamily(fn=fn, closed=False, name=f"iso-{along}")
    max_step, dense, link_max = _defaults(width, max_step_mm)
    coarse = min(max_step, width.flat) / 2.0
    A = level_tracks(smap, fam, width, step_mm=coarse)
    B = sample_tracks(smap, fam, A.s, step_mm=dense)
    per = cut_pieces(B, closed=False)
    order = order_pieces(per, link_max_mm=link_max, domain=domain_polygon(smap), smap=smap)
    return _finish(smap, order, width, strategy=f"iso-{along}", chord_tol_mm=chord_tol_mm,
                   max_step_mm=max_step, link_max_mm=link_max, levels=np.asarray(A.s),
                   uv_map="square")


# ----------------------------------------------------------------------------------------------
# Level sets of a per-vertex scalar (iso-planar, offset)
# ----------------------------------------------------------------------------------------------

def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def boundary_distance(V: FloatArray, F: IntArray, loops: list[IntArray]) -> FloatArray:
    """Distance (mm) of every vertex to the mesh boundary along the edge graph (Dijkstra)."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]).astype(np.int64)
    n = len(V)
    # Unique undirected edges, in (min, max) lexicographic order, through one integer key
    # (sorted and thinned here: NumPy 2.4's np.unique of integers hashes, 25 x slower than the
    # sort on the 3M keys of a 1M-face mesh).
    key = np.sort(np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1]))
    key = key[np.concatenate([[True], key[1:] != key[:-1]])]
    e = np.column_stack([key // n, key % n])
    L = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    G = sp.coo_matrix((L, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    src = np.unique(np.concatenate([np.asarray(lp, np.int64) for lp in loops]))
    d = dijkstra(G, directed=False, indices=src, min_only=True)
    return np.where(np.isfinite(d), d, 0.0)


def _face_range(pf: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least and greatest of each row of ``pf (m, 3)``: the same as ``min(axis=1)`` and
    ``max(axis=1)``, several times faster (a reduction along a 3-wide axis is slow)."""
    a, b, c = pf[:, 0], pf[:, 1], pf[:, 2]
    return np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)


def _levels_from_density(phi_v: FloatArray, F: IntArray, q_f: FloatArray, *, bin_width: float,
                         safety: float, margin: float) -> FloatArray:
    """Levels of ``phi`` so that ``∫ q dφ`` between neighbours is ``safety``.

    ``q_f (m,)`` is the needed number of tracks per unit ``phi`` on each face; every bin of
    ``phi`` takes the maximum over the faces whose range of ``phi`` meets it (and its two
    neighbouring bins). The first level lies ``margin`` (in units of ``∫ q``) above the lowest
    value of ``phi`` and the last at most ``margin`` below the highest; the steps are equal.
    """
    lo, hi = float(np.min(phi_v)), float(np.max(phi_v))
    if hi - lo <= 0:
        return np.array([lo])
    fmin, fmax = _face_range(phi_v[F])
    bin_width = max(bin_width, (hi - lo) / 1_000_000)
    while True:
        nb = int(np.ceil((hi - lo) / bin_width))
        b0 = np.clip(((fmin - lo) / bin_width).astype(np.int64), 0, nb - 1)
        b1 = np.clip(((fmax - lo) / bin_width).astype(np.int64), 0, nb - 1)
        cnt = b1 - b0 + 1
        if cnt.sum() <= 20_000_000:
            break
        bin_width *= 2.0
    edges = lo + bin_width * np.arange(nb + 1)
    face = np.repeat(np.arange(len(F)), cnt)
    bins = b0[face] + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    q = np.zeros(nb)
    np.maximum.at(q, bins, q_f[face])
    q = np.maximum(q, np.maximum(np.r_[0.0, q[:-1]], np.r_[q[1:], 0.0]))
    N = np.concatenate([[0.0], np.cumsum(q * bin_width)])
    total = float(N[-1])
    # Equal steps, centred: both ends at most half a strip (in units of ∫ q) from the extremes
    # of phi, which are a point or a boundary (the first and the last track cover them).
    n = int(np.ceil(max(total - 2.0 * margin, 0.0) / safety)) + 1
    targets = 0.5 * (total - (n - 1) * safety) + safety * np.arange(n)
    levels = np.interp(targets, N, edges)
    return np.clip(levels, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))


def _chain_py(nbr, order, starts, closed):  # pragma: no cover - compiled by numba
    """Walk the paths and cycles of a graph of degree <= 2 (``nbr (N, 2)``, -1 for none):
    the node order into ``order``, each chain's first position into ``starts`` and whether it
    is a cycle into ``closed``. Paths first (from an end), then the cycles. Returns the count."""
    n = nbr.shape[0]
    seen = np.zeros(n, np.bool_)
    pos = 0
    k = 0
    for rnd in range(2):
        for s in range(n):
            if seen[s]:
                continue
            if rnd == 0 and nbr[s, 0] >= 0 and nbr[s, 1] >= 0:
                continue                         # an inner node: its path starts elsewhere
            starts[k] = pos
            closed[k] = rnd == 1
            k += 1
            prev = -1
            cur = s
            while cur >= 0 and not seen[cur]:
                seen[cur] = True
                order[pos] = cur
                pos += 1
                nxt = nbr[cur, 0]
                if nxt == prev or nxt < 0 or seen[nxt]:
                    nxt = nbr[cur, 1] if nbr[cur, 1] != prev else -1
                    if nxt >= 0 and seen[nxt]:
                        nxt = -1
                prev = cur
                cur = nxt
    starts[k] = pos
    return k


def level_contours(smap, phi: FloatArray, levels: FloatArray) -> list[list[FloatArray]]:
    """Level-set polylines of ``phi`` in UV, one list per level (closed ones repeat the start).

    Marching triangles: a face is crossed by the levels between its lowest and highest vertex
    (a vertex at the level counts as above it), each crossing is a segment between two of its
    edges at the linear interpolation of ``phi``, and the segments, keyed by (edge, level),
    are chained into paths and loops. O(faces + crossings); every polyline has the higher
    ``phi`` on its left in UV.
    """
    levels = np.asarray(levels, float)
    L = len(levels)
    out: list[list[FloatArray]] = [[] for _ in range(L)]
    F = np.asarray(smap.F, np.int64)
    if L == 0 or not len(F):
        return out
    UV = np.asarray(smap.UV, float)
    phi = np.asarray(phi, float)
    srt = np.argsort(levels, kind="stable")
    lev = levels[srt]
    E, fe = smap.edges
    pf = phi[F]
    lo, hi = _face_range(pf)
    k0 = np.searchsorted(lev, lo, side="right")
    k1 = np.searchsorted(lev, hi, side="right")
    cnt = np.maximum(k1 - k0, 0)
    if not cnt.any():
        return out
    face = np.repeat(np.arange(len(F)), cnt)
    first = np.cumsum(cnt) - cnt
    k = k0[face] + (np.arange(len(face)) - first[face])
    above = pf[face] >= lev[k][:, None]
    cross = above != np.roll(above, -1, axis=1)            # two sides per crossed face
    side = np.argsort(~cross, axis=1, kind="stable")[:, :2]
    e2 = np.take_along_axis(fe[face], side, axis=1)
    # Orient each segment with the higher phi on its left (in the face's UV orientation).
    node = e2 * L + k[:, None]
    uniq, inv = np.unique(node.ravel(), return_inverse=True)
    inv = inv.reshape(-1, 2)
    ea, kk = uniq // L, uniq % L
    va, vb = E[ea, 0], E[ea, 1]
    t = (lev[kk] - phi[va]) / np.where(phi[vb] != phi[va], phi[vb] - phi[va], 1.0)
    P = UV[va] + np.clip(t, 0.0, 1.0)[:, None] * (UV[vb] - UV[va])
    # A face's two crossings: going from the first to the second, is the higher phi on the
    # left? Compare with the face's gradient of phi in UV.
    tri = UV[F[face]]
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    g1, g2 = pf[face, 1] - pf[face, 0], pf[face, 2] - pf[face, 0]
    grad = np.column_stack([g1 * d2[:, 1] - g2 * d1[:, 1], g2 * d1[:, 0] - g1 * d2[:, 0]])
    grad /= np.where(det != 0, det, 1.0)[:, None]
    d = P[inv[:, 1]] - P[inv[:, 0]]
    flip = d[:, 0] * grad[:, 1] - d[:, 1] * grad[:, 0] < 0
    a_n = np.where(flip, inv[:, 1], inv[:, 0])
    b_n = np.where(flip, inv[:, 0], inv[:, 1])
    # The two neighbours of every node (a node is in at most two segments).
    n = len(uniq)
    src = np.concatenate([a_n, b_n])
    dst = np.concatenate([b_n, a_n])
    o = np.argsort(src, kind="stable")
    src, dst = src[o], dst[o]
    slot = np.arange(len(src)) - np.searchsorted(src, src, side="left")
    nbr = np.full((n, 2), -1, np.int64)
    ok = slot < 2
    nbr[src[ok], slot[ok]] = dst[ok]
    order = np.empty(n, np.int64)
    starts = np.empty(n + 1, np.int64)
    closed = np.zeros(n + 1, np.bool_)
    kern = _jit.compiled(globals(), ("_chain_py",)) if n >= _jit.NUMBA_MIN else None
    m = int((kern[0] if kern else _chain_py)(nbr, order, starts, closed))
    starts = starts[: m + 1]
    # Each chain runs the way most of its segments point (higher phi on the left).
    chain = np.repeat(np.arange(m), np.diff(starts))
    same = chain[1:] == chain[:-1]
    fwd = np.sort(a_n * n + b_n)
    pair = order[:-1] * n + order[1:]
    pos = np.clip(np.searchsorted(fwd, pair), 0, len(fwd) - 1)
    along = same & (fwd[pos] == pair)
    vote = np.bincount(chain[:-1][same], weights=np.where(along[same], 1.0, -1.0), minlength=m)
    level_of = kk[order]
    for j in range(m):
        a, b = starts[j], starts[j + 1]
        ids = order[a:b]
        if vote[j] < 0:
            ids = ids[::-1]
        if closed[j]:
            ids = np.append(ids, ids[0])
        if len(ids) < 2:
            continue
        out[int(srt[level_of[a]])].append(P[ids])
    return out


def _pieces_from_polylines(smap, polys: list[list[FloatArray]]) -> list[list[Piece]]:
    """UV polylines -> :class:`ofdpath.paths.toolpath.Piece` per track (one batch through
    ``locate``)."""
    flat = [(k, p) for k, ps in enumerate(polys) for p in ps]
    if not flat:
        raise ConfigError("tracks: no level set meets the surface domain")
    uv = np.concatenate([p for _, p in flat])
    face, bary = smap.locate(uv)
    miss = face < 0
    if miss.any():
        uv[miss], face[miss], bary[miss] = smap.nearest_inside(uv[miss])
    P = smap.point_at(face, bary)
    nrm = smap.normals_at(face, bary)
    cuts = np.cumsum([len(p) for _, p in flat])[:-1]
    per: list[list[Piece]] = [[] for _ in polys]
    for (k, p), sl in zip(flat, np.split(np.arange(len(uv)), cuts)):
        Pk = P[sl]
        closed = len(sl) > 3 and np.allclose(p[0], p[-1], atol=1e-12)
        seg = np.linalg.norm(np.diff(Pk, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-9])        # drop repeated points
        if closed:
            keep[-1] = True
        sl, Pk = sl[keep], Pk[keep]
        if len(sl) < 2:
            continue
        tan = _polyline_tangents(Pk)
        per[k].append(Piece(k, 0.0, uv[sl], Pk, face[sl], bary[sl], nrm[sl],
                            np.full(len(sl), np.nan), tan, bool(closed)))
    return per


def level_set_tracks(smap, width: WidthModel, phi: FloatArray, *, strategy: str,
                     chord_tol_mm: float = 0.005, max_step_mm: float | None = None,
                     safety: float = _SAFETY, min_gradient: float = _MIN_GRADIENT,
                     levels: FloatArray | None = None, **meta) -> Toolpath:
    """Tracks as level sets of a per-vertex scalar ``phi (n,)`` of ``smap``'s mesh.

    Across a level set the surface distance between the levels ``c`` and ``c + Δc`` is
    ``Δc / |∇_S φ|``; with the strip width ``w`` across the track (eq 2.1, curvature along
    ``∇_S φ``) the density of tracks is ``q = 1 / (w |∇_S φ|)`` per unit ``φ``. Levels are equal
    steps of ``∫ q dφ`` (the maximum of ``q`` over each thin band of ``φ``), the first and
    the last half a strip inside the range of ``φ``. ``min_gradient`` caps the density where
    ``|∇_S φ|`` vanishes. Given ``levels``, those are cut instead.
    """
    phi = np.asarray(phi, float)
    V, F = smap.V, smap.F
    if levels is not None:
        return _level_pieces(smap, width, phi, np.asarray(levels, float), strategy=strategy,
                             chord_tol_mm=chord_tol_mm, max_step_mm=max_step_mm, **meta)
    g = face_gradients(V, F, phi, smap.gradient_operator)
    gn = np.linalg.norm(g, axis=1)
    fid, centre, nrm = smap.face_centres
    tangent = unit(np.cross(nrm, g))                   # along the level set
    ok = gn > 1e-12
    wf = np.full(len(F), width.flat)
    sel = every(ok)
    if ok.any():
        wf[sel] = track_widths(smap, width, fid[sel], centre[sel], nrm[sel], tangent[sel])
    # Surface gap between levels c and c + dc: dc / |grad phi|; it must stay within w. Where
    # the gradient vanishes (a wall facing the planes, a ridge of the distance) the density is
    # capped at 1 / (_MIN_GRADIENT w).
    qf = 1.0 / (np.where(np.isfinite(wf), wf, width.flat) * np.maximum(gn, min_gradient))
    wpos = wf[ok & np.isfinite(wf)]
    wlo = float(np.percentile(wpos, 1)) if len(wpos) else width.flat
    # Bins about a quarter strip wide (in phi) where the levels are densest.
    band = 0.25 * wlo * max(float(np.percentile(gn[ok], 1)) if ok.any() else 1.0, min_gradient)
    levels = _levels_from_density(phi, F, qf, bin_width=band, safety=safety,
                                  margin=0.5 * safety)
    return _level_pieces(smap, width, phi, levels, strategy=strategy, chord_tol_mm=chord_tol_mm,
                         max_step_mm=max_step_mm, **meta)


def _level_pieces(smap, width: WidthModel, phi: FloatArray, levels: FloatArray, *, strategy: str,
                  chord_tol_mm: float, max_step_mm: float | None, **meta) -> Toolpath:
    """The level sets ``levels`` of ``phi`` as pieces, ordered, linked and packed."""
    per = _pieces_from_polylines(smap, level_contours(smap, phi, levels))
    max_step, _, link_max = _defaults(width, max_step_mm)
    order = order_pieces(per, link_max_mm=link_max, domain=domain_polygon(smap), smap=smap)
    return _finish(smap, order, width, strategy=strategy, chord_tol_mm=chord_tol_mm,
                   max_step_mm=max_step, link_max_mm=link_max, levels=levels, **meta)


def planar_tracks(smap, width: WidthModel, angle_deg: float, *, chord_tol_mm: float = 0.005,
                  max_step_mm: float | None = None) -> Toolpath:
    """Parallel vertical planes with normal ``(cos θ, sin θ, 0)``, ``θ = angle_deg``.

    The tracks are the intersections of the mesh with the planes (level sets of ``d·x``, linear
    on each face, so every CC point lies in its plane to rounding).
    """
    a = np.radians(float(angle_deg))
    d = np.array([np.cos(a), np.sin(a), 0.0])
    return level_set_tracks(smap, width, smap.V @ d, strategy="iso-planar",
                            chord_tol_mm=chord_tol_mm, max_step_mm=max_step_mm,
                            angle_deg=float(angle_deg), plane_normal=d)


def offset_tracks(smap, width: WidthModel, phi: FloatArray, *, chord_tol_mm: float = 0.005,
                  max_step_mm: float | None = None) -> Toolpath:
    """Contour-parallel rings: level sets of the distance ``phi (n,)`` to the boundary, mm.

    A distance has a unit gradient; where its linear interpolation says less, the faces straddle
    the medial axis (the rings' corners), which the spacing ignores (``min_gradient=1``).
    """
    return level_set_tracks(smap, width, phi, strategy="offset", chord_tol_mm=chord_tol_mm,
                            max_step_mm=max_step_mm, min_gradient=1.0)


# ----------------------------------------------------------------------------------------------
# Space-filling curve
# ----------------------------------------------------------------------------------------------

def hilbert_curve(order: int) -> IntArray:
    """Cells ``(4**order, 2)`` int64 ``(i, j)`` of the Hilbert curve on a ``2**order`` square grid.

    Consecutive cells share an edge; every cell is visited once (vectorised over the curve,
    one loop per bit of the order).
    """
    if not 0 <= order <= 15:
        raise ConfigError(f"hilbert curve: order must be in 0..15, got {order!r}")
    n = 1 << order
    d = np.arange(n * n, dtype=np.int64)
    x = np.zeros_like(d)
    y = np.zeros_like(d)
    t = d.copy()
    s = 1
    while s < n:
        rx = 1 & (t // 2)
        ry = 1 & (t ^ rx)
        # Rotate the quadrant.
        flip = (ry == 0) & (rx == 1)
        x = np.where(flip, s - 1 - x, x)
        y = np.where(flip, s - 1 - y, y)
        swap = ry == 0
        x, y = np.where(swap, y, x), np.where(swap, x, y)
        x += s * rx
        y += s * ry
        t //= 4
        s *= 2
    return np.column_stack([x, y])


def adaptive_hilbert(level_req: FloatArray, order: int) -> tuple[FloatArray, IntArray]:
    """Leaves of a quadtree in Hilbert order, each refined to its required level.

    Parameters
    ----------
    level_req : (4**order,) int — the level a leaf covering each finest cell (in Hilbert
        order) must reach at least (0 = the whole square, ``order`` = the finest cells).
    order : the finest level.

    Returns
    -------
    centre : (k, 2) float — leaf centres in finest-cell units, in curve order.
    level : (k,) int — the level of each leaf.

    A block of level ``l`` is an aligned run of ``4**(order - l)`` finest cells of the Hilbert
    order (the curve fills one quadtree square before the next), so the quadtree is built on
    the 1D order with one reshape per level. Consecutive leaves share an edge.
    """
    cells = hilbert_curve(order)
    n = len(cells)
    req = np.asarray(level_req, np.int64).reshape(n)
    starts, levels = [], []
    open_ = np.ones(1, bool)                    # blocks of the previous level not yet leaves
    for lev in range(order + 1):
        size = 4 ** (order - lev)
        need = req.reshape(-1, size).max(axis=1)
        parent_open = np.repeat(open_, 4) if lev else open_
        leaf = parent_open & ((need <= lev) | (lev == order))
        starts.append(np.flatnonzero(leaf) * size)
        levels.append(np.full(int(leaf.sum()), lev))
        open_ = parent_open & ~leaf
    start = np.concatenate(starts)
    level = np.concatenate(levels)
    idx = np.argsort(start, kind="stable")
    start, level = start[idx], level[idx]
    side = 2.0 ** (order - level)
    # The first cell of a block is one of its corner cells; the block's origin is the lower
    # corner of the aligned square of that side containing it.
    origin = np.floor(cells[start] / side[:, None]) * side[:, None]
    return origin + 0.5 * side[:, None], level


def sfc_tracks(smap, width: WidthModel, *, chord_tol_mm: float = 0.005,
               max_step_mm: float | None = None, quantile: float = 1.0,
               max_order: int = 10) -> Toolpath:
    """An adaptive Hilbert curve in UV: quadtree cells whose 3D size is about the strip width.

    Per face the largest UV cell whose 3D size stays within the strip width is
    ``h = w_min / σ_max`` (the narrower strip width of the two UV axis directions over the
    largest stretch of the UV -> 3D map, mm per UV unit). The finest level is that of the
    ``quantile`` percentile of ``h``; every finest cell asks for the level of ``h`` at its
    centre (cells off the domain ask for nothing), the quadtree leaves are visited in Hilbert
    order (:func:`adaptive_hilbert`, after Anotaipaiboon & Makhanov's adaptive SFC), and the
    polyline through their centres is clipped to the domain and linked.
    """
    F = smap.F
    J = smap.jacobians_inv                                   # (m, 3, 2), mm per UV unit
    # Largest singular value of each 3x2 J: closed form from the 2x2 Gram matrix J^T J.
    ga = np.einsum("mk,mk->m", J[:, :, 0], J[:, :, 0])
    gb = np.einsum("mk,mk->m", J[:, :, 0], J[:, :, 1])
    gc = np.einsum("mk,mk->m", J[:, :, 1], J[:, :, 1])
    sv = np.sqrt(np.maximum(0.5 * (ga + gc) + np.hypot(0.5 * (ga - gc), gb), 0.0))
    fid, centre, nrm = smap.face_centres
    # The curve runs both ways: the narrower of the widths along the two UV axes.
    wmin = np.full(len(F), np.inf)
    for k in range(2):
        wk = track_widths(smap, width, fid, centre, nrm, unit(J[:, :, k]))
        wmin = np.fmin(wmin, wk)
    wmin = np.where(np.isfinite(wmin), wmin, width.flat)
    good = sv > 0
    hf = np.where(good, _SAFETY * wmin / np.where(good, sv, 1.0), np.inf)
    h = float(np.percentile(hf[good], quantile))
    lo = smap.UV.min(axis=0)
    span = float(np.max(smap.UV.max(axis=0) - lo))
    order = int(np.clip(np.ceil(np.log2(max(span / max(h, 1e-12), 1.0))), 1, max_order))
    n = 1 << order
    cells = hilbert_curve(order)
    _, cf, _, cin = smap.to_3d(lo + (cells + 0.5) * (span / n))
    need = np.zeros(len(cells), np.int64)
    hc = hf[cf[cin]]
    need[cin] = np.clip(np.ceil(np.log2(span / np.maximum(hc, 1e-12))), 0, order).astype(np.int64)
    c_cells, level = adaptive_hilbert(need, order)
    c = lo + c_cells * (span / n)
    max_step, dense, link_max = _defaults(width, max_step_mm)
    # Dense samples along the polyline through the leaf centres (about `dense` mm apart).
    seg_uv = np.linalg.norm(np.diff(c, axis=0), axis=1)
    smax = float(np.percentile(sv[good], 98))
    sub = np.clip(np.ceil(seg_uv * smax / dense), 1, 256).astype(np.int64)
    i = np.repeat(np.arange(len(c) - 1), sub)
    f = (np.arange(sub.sum()) - np.repeat(np.cumsum(sub) - sub, sub)) / np.repeat(sub, sub)
    uv = np.concatenate([c[i] + f[:, None] * (c[i + 1] - c[i]), c[-1:]])
    P, face, bary, inside = smap.to_3d(uv)
    nr = np.full_like(P, np.nan)
    if inside.any():
        nr[inside] = smap.normals_at(face[inside], bary[inside])
    fwd = np.concatenate([P[1:] - P[:-1], np.full((1, 3), np.nan)])
    bwd = np.concatenate([np.full((1, 3), np.nan), P[1:] - P[:-1]])
    tan = np.where(np.isfinite(fwd).all(1, keepdims=True), fwd, bwd)
    tan = unit(np.nan_to_num(tan))
    A = TrackSamples(s=np.array([0.0]), t=np.linspace(0, 1, len(uv)), uv=uv[None], P=P[None],
                     face=face[None], bary=bary[None], inside=inside[None], normal=nr[None],
                     tangent=tan[None], width=np.full((1, len(uv)), np.nan))
    per = cut_pieces(A, closed=False)
    return _finish(smap, per[0], width, strategy="sfc", chord_tol_mm=chord_tol_mm,
                   max_step_mm=max_step, link_max_mm=link_max, hilbert_order=order,
                   cell_uv=span / n, leaf_levels=np.bincount(level, minlength=order + 1))
