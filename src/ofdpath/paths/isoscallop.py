"""Iso-scallop rings: tracks one local strip width apart everywhere, measured on the surface.

Contour-parallel rings spaced by the strip-width rule in the parameter plane (``contour``) or
at the narrowest strip of each band of the distance to the boundary (``offset``) overlap
wherever the strip is wider than at its narrowest. Here the rings are the level sets of the
*weighted* distance to the boundary, the solution of the eikonal equation on the mesh

    |∇_S φ| = w_ref / w(x),

with ``w(x)`` the strip width across the ring (eq 2.1, the normal curvature along ``∇_S φ``)
and ``w_ref`` the flat strip width, so that ``φ`` is in mm of flat strip: two neighbouring
level sets ``Δφ = w_ref`` apart are one local strip width apart at every point between them.
Levels are therefore equal steps of ``φ``; the overlap left is the solver's discretisation and
the rings' corners at the medial axis.

The direction across a ring is the gradient of ``φ`` itself, so the width is found in two
solves: the first with the narrowest width over all directions, the second with the width
across the first solution's gradient.

The eikonal equation is solved by the fast marching method on triangles (Kimmel & Sethian
1998): each face updates a vertex from its two others as a plane wave when the wave's
characteristic enters through the opposite edge, and along its two edges otherwise (an upper
bound, exact along an edge). It runs as one compiled kernel (``_jit``) with a binary heap.

Eq 2.1 is a model; the simulation measures. :func:`local_factors` turns a simulated program's
residual heights into a factor on the strip width face by face (``sqrt(h / e)`` where the
highest residual near a face is ``e``, the top of the range where the ball cannot reach the
surface at all), and the planner re-plans the rings with it
(:func:`ofdpath.plan.settle.settle_spacing`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ofdpath import _jit
from ofdpath._types import FloatArray, IntArray
from ofdpath.config import ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.field.ofd import flat_strip_width
from ofdpath.geom import face_gradients, tangent_frame, unit, vertex_faces
from ofdpath.paths.baselines import level_set_tracks
from ofdpath.paths.width import every, track_widths
from ofdpath.surface.curvature import interpolate
from ofdpath.surface.proximity import mesh_cached

__all__ = ["weighted_distance", "isoscallop_phi", "isoscallop_tracks", "local_factors",
           "narrowest_widths", "smallest_curvature", "face_widths", "SAFETY", "MIN_WIDTH_FACTOR",
           "ADAPT_RANGE"]

#: Share of the flat strip width between neighbouring levels of φ (rounding of the solver).
SAFETY = 0.95
#: Lowest strip width (times the flat one) the distance is weighted with: sharply convex faces
#: (a cusp, an edge of the scan) would crowd every ring that crosses them; the simulation and
#: the repairs handle what the cap leaves.
MIN_WIDTH_FACTOR = 0.4


# ----------------------------------------------------------------------------------------------
# Fast marching on a triangle mesh
# ----------------------------------------------------------------------------------------------

def _push(hk, hv, n, key, val):  # pragma: no cover - compiled by numba
    i = n
    hk[i] = key
    hv[i] = val
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= hk[i]:
            break
        hk[p], hk[i] = hk[i], hk[p]
        hv[p], hv[i] = hv[i], hv[p]
        i = p
    return n + 1


def _pop(hk, hv, n):  # pragma: no cover - compiled by numba
    n -= 1
    hk[0] = hk[n]
    hv[0] = hv[n]
    i = 0
    while True:
        a = 2 * i + 1
        if a >= n:
            break
        b = a + 1
        c = b if (b < n and hk[b] < hk[a]) else a
        if hk[i] <= hk[c]:
            break
        hk[c], hk[i] = hk[i], hk[c]
        hv[c], hv[i] = hv[i], hv[c]
        i = c
    return n


def _fmm_py(V, F, indptr, faces, cost, src, dist):  # pragma: no cover - compiled by numba
    """Fast marching from the vertices ``src`` (distance 0); ``dist`` is filled in place."""
    n = V.shape[0]
    known = np.zeros(n, np.bool_)
    cap = 6 * F.shape[0] + src.shape[0] + 1
    hk = np.empty(cap)
    hv = np.empty(cap, np.int64)
    size = 0
    for i in range(n):
        dist[i] = np.inf
    for s in src:
        if dist[s] > 0.0:
            dist[s] = 0.0
            size = _push_jit(hk, hv, size, 0.0, s)
    while size > 0:
        d = hk[0]
        v = hv[0]
        size = _pop_jit(hk, hv, size)
        if known[v] or d > dist[v]:
            continue
        known[v] = True
        for k in range(indptr[v], indptr[v + 1]):
            f = faces[k]
            fc = cost[f]
            for j in range(3):
                c = F[f, j]
                if known[c]:
                    continue
                o = F[f, 0] + F[f, 1] + F[f, 2] - v - c
                # Along the edge v-c (always an upper bound).
                ex = V[c, 0] - V[v, 0]
                ey = V[c, 1] - V[v, 1]
                ez = V[c, 2] - V[v, 2]
                cand = dist[v] + fc * np.sqrt(ex * ex + ey * ey + ez * ez)
                if known[o]:
                    # Along the edge o-c.
                    gx = V[c, 0] - V[o, 0]
                    gy = V[c, 1] - V[o, 1]
                    gz = V[c, 2] - V[o, 2]
                    lc = np.sqrt(gx * gx + gy * gy + gz * gz)
                    t = dist[o] + fc * lc
                    if t < cand:
                        cand = t
                    # Plane wave through A = v, B = o onto C = c.
                    bx = V[o, 0] - V[v, 0]
                    by = V[o, 1] - V[v, 1]
                    bz = V[o, 2] - V[v, 2]
                    lb = np.sqrt(bx * bx + by * by + bz * bz)
                    if lb > 0.0:
                        cx = (bx * ex + by * ey + bz * ez) / lb
                        cy2 = ex * ex + ey * ey + ez * ez - cx * cx
                        gxw = (dist[o] - dist[v]) / lb
                        gy2 = fc * fc - gxw * gxw
                        if cy2 > 0.0 and gy2 > 0.0:
                            cy = np.sqrt(cy2)
                            gyw = np.sqrt(gy2)
                            xhit = cx - gxw * cy / gyw
                            if 0.0 <= xhit <= lb:
                                t = dist[v] + gxw * cx + gyw * cy
                                if t < cand:
                                    cand = t
                if cand < d:
                    cand = d
                if cand < dist[c]:
                    dist[c] = cand
                    size = _push_jit(hk, hv, size, cand, c)


def weighted_distance(V: FloatArray, F: IntArray, sources: IntArray,
                      cost: FloatArray | None = None, *,
                      around: tuple[IntArray, IntArray] | None = None) -> FloatArray:
    """Distance along the surface from the vertices ``sources``, each face's length weighted by
    ``cost (m,)`` (1 = plain geodesic distance, mm). Vertices no path reaches get ``inf``.

    First-order accurate (fast marching on the triangles); on a plane it is exact for a straight
    source line, and within a few per cent of the Euclidean distance from a point source.
    ``around``: :func:`ofdpath.geom.vertex_faces` of ``F`` when the caller has it (computed
    here when omitted).
    """
    V = np.ascontiguousarray(V, np.float64)
    F = np.ascontiguousarray(F, np.int64)
    m = len(F)
    cost = np.ones(m) if cost is None else np.ascontiguousarray(cost, np.float64)
    if cost.shape != (m,) or not np.all(np.isfinite(cost)) or np.any(cost <= 0):
        raise ConfigError("weighted_distance: the face costs must be finite and positive")
    src = np.unique(np.asarray(sources, np.int64))
    if len(src) == 0:
        raise ConfigError("weighted_distance: no source vertex")
    indptr, faces = vertex_faces(F, len(V)) if around is None else around
    k = _jit.compiled(globals(), ("_fmm_py",), helpers={"_push_jit": "_push", "_pop_jit": "_pop"})
    if k is None:  # pragma: no cover - numba is a dependency
        raise ImportError("fast marching needs numba")
    dist = np.empty(len(V))
    k[0](V, F, indptr, faces, cost, src, dist)
    return dist


_push_jit = _push
_pop_jit = _pop


# ----------------------------------------------------------------------------------------------
# The rings
# ----------------------------------------------------------------------------------------------

def _floor(width, w: FloatArray) -> FloatArray:
    """Widths no narrower than MIN_WIDTH_FACTOR flat (NaN, a degenerate tangent: flat)."""
    return np.maximum(np.where(np.isfinite(w), w, width.flat), MIN_WIDTH_FACTOR * width.flat)


def face_widths(smap, width, fid, centre, nrm, tangent) -> FloatArray:
    """Strip width ``(k,)`` mm of faces ``fid`` at their centres for feeds along ``tangent
    (k, 3)``, no narrower than ``MIN_WIDTH_FACTOR`` flat widths."""
    return _floor(width, track_widths(smap, width, fid, centre, nrm, tangent))


def isoscallop_phi(smap, width, local_factor: FloatArray | None = None, *,
                   kappa_min: FloatArray | None = None) -> FloatArray:
    """φ (n,) at the vertices of ``smap``'s mesh, mm of flat strip from the boundary.

    ``local_factor (m,)`` scales the strip width of every face (the simulation's own measure
    of the spacing it allows there, :func:`local_factors`); default 1. ``kappa_min (m,)``:
    :func:`smallest_curvature` at the face centres when the caller has it (it depends only on
    the surface; :attr:`ofdpath.plan.products.Analysis.face_kappa_min`).
    """
    V, F = smap.V, smap.F
    loops = smap.boundary_loops
    if not loops:
        raise ConfigError("iso-scallop: the surface has no boundary to offset from")
    src = np.concatenate([np.asarray(lp, np.int64) for lp in loops])
    fid, centre, nrm = smap.face_centres
    # First solve: the narrowest strip over all directions (eq 2.1 at the larger normal
    # curvature, the sharper bend across any feed).
    lf = np.ones(len(F)) if local_factor is None else np.asarray(local_factor, float)
    wmin = narrowest_widths(smap, width, fid, centre, nrm, kappa_min=kappa_min)
    phi = weighted_distance(V, F, src, width.flat / (wmin * lf), around=smap.vertex_faces)
    # Second solve: the width across the rings of the first.
    g = face_gradients(V, F, phi, smap.gradient_operator)
    ok = np.linalg.norm(g, axis=1) > 1e-12
    w2 = wmin.copy()
    sel = every(ok)
    if ok.any():
        tan = unit(np.cross(nrm[sel], g[sel]))
        w2[sel] = face_widths(smap, width, fid[sel], centre[sel], nrm[sel], tan)
    return weighted_distance(V, F, src, width.flat / (w2 * lf), around=smap.vertex_faces)


def narrowest_widths(smap, width, fid, centre, nrm, *,
                     kappa_min: FloatArray | None = None) -> FloatArray:
    """Strip width of every face at its narrowest over all feed directions.

    The normal curvature at a point is a quadratic form of the direction in the tangent plane
    (also as :func:`ofdpath.surface.curvature.interpolate` blends the corner tensors), so three
    directions give it exactly; the strip width grows with the curvature across the feed
    (eq 2.1, concave > 0), so its narrowest is at the form's smaller eigenvalue
    (:func:`smallest_curvature`; ``kappa_min`` when the caller has it, for a ball or a cutter
    whose axis follows the surface).
    """
    if width.axis is not None:
        u, v = tangent_frame(nrm.T)
        t0, t1 = u.T, v.T
        # On a fixed axis the width also turns with the lean's azimuth: sample directions.
        ang = np.radians(np.arange(0.0, 180.0, 7.5))
        return _floor(width, np.min([width.across(fid, centre, nrm, np.cos(a) * t0 + np.sin(a) * t1)
                                     for a in ang], axis=0))
    if width.curv is None:
        return _floor(width, width.of_curvature(np.zeros(len(fid))))
    if kappa_min is None:
        kappa_min = smallest_curvature(width.curv, width.F, fid, centre, nrm)
    return _floor(width, width.of_curvature(kappa_min))


def smallest_curvature(curv, F: IntArray, fid: IntArray, centre: FloatArray,
                       nrm: FloatArray) -> FloatArray:
    """The smaller eigenvalue ``(k,)`` 1/mm of the normal curvature's quadratic form at points
    ``(fid, centre)`` with unit normals ``nrm (k, 3)``: the curvature across the narrowest
    strip (:func:`narrowest_widths`), from the form in three directions."""
    u, v = tangent_frame(nrm.T)
    t0, t1 = u.T, v.T
    k = [interpolate(curv, F, fid, centre, t) for t in (t0, t1, (t0 + t1) / np.sqrt(2.0))]
    mean, half = 0.5 * (k[0] + k[1]), 0.5 * (k[0] - k[1])
    off = k[2] - mean
    return mean - np.sqrt(half * half + off * off)


def isoscallop_tracks(smap, width, *, chord_tol_mm: float = 0.005,
                      max_step_mm: float | None = None, safety: float | None = None,
                      local_factor: FloatArray | None = None,
                      kappa_min: FloatArray | None = None):
    """Iso-scallop rings of ``smap``: level sets ``φ = (k + 1/2) · safety · w_ref``.

    ``meta["local_factor"]`` keeps ``local_factor`` (None: eq 2.1 everywhere); ``kappa_min``
    as :func:`isoscallop_phi`.
    """
    phi = isoscallop_phi(smap, width, local_factor, kappa_min=kappa_min)
    phi = np.where(np.isfinite(phi), phi, 0.0)
    step = (SAFETY if safety is None else safety) * width.flat
    top = float(phi.max())
    n = max(int(np.ceil(top / step - 0.5)), 1)
    levels = step * (0.5 + np.arange(n))
    levels = levels[levels < top]
    if len(levels) == 0:
        levels = np.array([0.5 * top])
    return level_set_tracks(smap, width, phi, strategy="iso-scallop", chord_tol_mm=chord_tol_mm,
                            max_step_mm=max_step_mm, levels=levels, local_factor=local_factor)


# ----------------------------------------------------------------------------------------------
# The spacing the simulation allows
# ----------------------------------------------------------------------------------------------

#: Bounds of the local factor on the strip width that :func:`local_factors` proposes.
ADAPT_RANGE = (0.7, 2.0)
#: Share of the spacing the residual allows that is used. The highest residual within a strip
#: is already a conservative measure of the crest, and on the crown 19.stl 0.95 made the rings
#: denser than eq 2.1's almost everywhere (49.7 s against 45.8 s at F0 10 mm/s).
ADAPT_MARGIN = 1.0
#: Reach of the highest residual in :func:`local_factors`, in flat strip widths sqrt(8 h r).
DILATE = 1.0


def _vertex_graph(V: FloatArray, F: IntArray) -> tuple[cKDTree, sp.csr_matrix, float]:
    """What :func:`local_factors` needs of the mesh alone, built once per mesh
    (``proximity.mesh_cached``; each adaptation round reads it): a KD-tree of the vertices,
    their adjacency (CSR, both directions) and the median edge length, mm."""
    n = len(V)
    half = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.vstack([half, half[:, ::-1]])
    A = sp.csr_matrix((np.ones(len(e), bool), (e[:, 0], e[:, 1])), shape=(n, n))
    A.sum_duplicates()
    # Every length twice over both directions: the median of one direction's is the same.
    edge = float(np.median(np.linalg.norm(V[half[:, 0]] - V[half[:, 1]], axis=1)))
    return cKDTree(V), A, edge


def local_factors(V: FloatArray, F: IntArray, verify, *, scallop_mm: float, radius_mm: float,
                  previous: FloatArray | None = None) -> FloatArray:
    """Per-face factor on the strip width from a simulated program's residual heights.

    Between two tracks a distance ``s`` apart the scallop grows as ``s²`` (``s² / 8 r`` on a
    plane, eq 2.1 on a curved surface), so where the highest residual near a point is ``e``
    the tracks there may be ``sqrt(h / e)`` times as far apart: wider where the model leaves
    the surface cut far below h, narrower where the simulation finds it above h. "Near" is
    within about one flat strip width (the crest between two rings lies half a strip from
    each): each vertex takes the highest residual of the samples nearest to it, spread over
    its neighbours as far as a strip. Faces whose vertices only have samples the ball cannot
    reach (SPEC §5: a fissure narrower than the ball) take the top of the range, faces without
    any sample keep their factor. The result is ``previous`` (default 1) times that, within
    :data:`ADAPT_RANGE`.
    """
    n, m = len(V), len(F)
    prev = np.ones(m) if previous is None else np.asarray(previous, float)
    use = verify.reachable & verify.counted
    if not use.any():
        return prev.copy()
    res = np.asarray(verify.residual, float)[use]
    # Uncut samples: no evidence of slack; treat as the lowest factor.
    res = np.where(np.isfinite(res), res, 4.0 * scallop_mm)
    tree, A, edge = mesh_cached("vertex-graph", V, F, lambda: _vertex_graph(V, F))
    _, near = tree.query(verify.points[use])
    top = np.full(n, -np.inf)
    np.maximum.at(top, near, res)
    # Spread the maximum over the vertex graph, about one flat strip width.
    w = flat_strip_width(ToolConfig(radius_mm=radius_mm, scallop_mm=scallop_mm))
    rounds = int(np.clip(np.ceil(DILATE * w / max(edge, 1e-9)), 1, 64))
    indptr, indices = A.indptr, A.indices
    has = np.diff(indptr) > 0
    for _ in range(rounds):
        nb = np.full(n, -np.inf)
        if has.any():
            nb[has] = np.maximum.reduceat(top[indices], indptr[:-1][has])
        top = np.maximum(top, nb)
    # Vertices whose samples the ball cannot reach at all need no stepover of their own: the
    # rings may cross them as far apart as the range allows.
    gone = np.zeros(n, bool)
    out_of_reach = verify.counted & ~verify.reachable
    if out_of_reach.any():
        _, near_u = tree.query(verify.points[out_of_reach])
        gone[near_u] = True
        gone[near] = False
        # A vertex no sample fell to follows its neighbours there.
        empty = np.ones(n, bool)
        empty[near] = empty[near_u] = False
        gone |= empty & (A @ gone.astype(np.int64) > 0)
    fv = np.ones(n)
    seen = np.isfinite(top)
    fv[seen] = ADAPT_MARGIN * np.sqrt(scallop_mm / np.maximum(top[seen], 1e-6 * scallop_mm))
    fv[gone] = np.inf
    f = np.clip(prev * fv[F].min(axis=1), *ADAPT_RANGE)
    return np.where(np.isfinite(fv[F]).any(axis=1) | gone[F].all(axis=1), f, prev)
