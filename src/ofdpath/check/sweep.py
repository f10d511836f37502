"""Residual heights under a swept cutter of any shape (ball, bull-nose, flat).

The cutter's motion is sampled at positions at most ``step_mm`` apart along the program (tip
and axis interpolated linearly in joint space, :func:`ofdpath.check.verify.subdivide_moves`).
Each surface sample's normal line ``p + t n`` is intersected with every nearby static cutter:
the cutter is convex, so along the line its signed distance (:func:`ofdpath.machine.shape.sdf`)
is convex in ``t`` and sphere tracing from the bottom of the window finds the first entry;
the smallest entry over the positions is the sample's residual height (negative: a gouge).
The positions are searched in runs of consecutive ones (:func:`chunks`): a run whose bounding
sphere or lowest plane the line meets above the residual found so far is skipped whole, so a
sample tests the few cutters that pass over it rather than every one within reach.

Between two positions the true sweep lies below the sampled one: the residual is over-stated
(never under-stated) by at most ``step² / (8 rc)`` where the corner cuts and ``step sin λ / 2``
where a flat bottom inclined by ``λ`` cuts, 0.0013 and 0.0013 mm at the default 0.1 mm step
(rc 1 mm, λ 3°); gouges are under-stated by as much.
"""

from __future__ import annotations

import math

import numpy as np

from ofdpath import _jit
from ofdpath._grid import cell_box, cell_run, hash_grid
from ofdpath._types import FloatArray
from ofdpath.machine.shape import sdf_point

prange = range


def _seg_dist_py(p0x, p0y, p0z, p1x, p1y, p1z, q0x, q0y, q0z, q1x, q1y, q1z):
    """Distance between the segments p0-p1 and q0-q1 (clamped closest points)."""
    dx, dy, dz = p1x - p0x, p1y - p0y, p1z - p0z
    ex, ey, ez = q1x - q0x, q1y - q0y, q1z - q0z
    rx, ry, rz = p0x - q0x, p0y - q0y, p0z - q0z
    a = dx * dx + dy * dy + dz * dz
    e = ex * ex + ey * ey + ez * ez
    f = ex * rx + ey * ry + ez * rz
    if a <= 1e-24 and e <= 1e-24:
        return math.sqrt(rx * rx + ry * ry + rz * rz)
    if a <= 1e-24:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = dx * rx + dy * ry + dz * rz
        if e <= 1e-24:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = dx * ex + dy * ey + dz * ez
            den = a * e - b * b
            s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > 1e-24 else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    cx = p0x + s * dx - (q0x + t * ex)
    cy = p0y + s * dy - (q0y + t * ey)
    cz = p0z + s * dz - (q0z + t * ez)
    return math.sqrt(cx * cx + cy * cy + cz * cz)


def _trace_py(px, py, pz, nx, ny, nz, t, t_end, tx, ty, tz, ux, uy, uz, a, rc, top, eps, best):
    """Sphere tracing of the line ``p + t n`` from ``t`` into the cutter at tip ``t``, axis
    ``u``: the first ``t`` (at most ``t_end``) where the signed distance is at most ``eps``,
    if below ``best``; else ``best``. The steps never cross the cutter's surface (the signed
    distance is exact), so the result depends on the start and the cutter only."""
    for _ in range(200):
        g = _sdf_jit(px + t * nx, py + t * ny, pz + t * nz, tx, ty, tz, ux, uy, uz, a, rc, top)
        if g <= eps:
            if t < best:
                best = t
            break
        t += g
        if t > t_end:
            break
    return best


def _sweep_py(P, Nn, T, U, M, order, ukeys, starts, origin, cs, reach, a, rc, top, rb, R,
              tlo, tmax, eps, out):
    """The residual of every sample over the cutter positions of the hash grid's cells round
    its window (the plain search that :func:`_sweep_chunks_py` is tested equal to)."""
    m = P.shape[0]
    for i in prange(m):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        nx, ny, nz = Nn[i, 0], Nn[i, 1], Nn[i, 2]
        t0 = tlo[i]
        # Window midpoint: candidate positions have their bounding-sphere centre within reach.
        tm = 0.5 * (t0 + tmax)
        cx, cy, cz = px + tm * nx, py + tm * ny, pz + tm * nz
        best = np.inf
        i0, i1, j0, j1, k0, k1 = _cell_box_jit(cx, cy, cz, reach, origin, cs)
        for ci in range(i0, i1 + 1):
            for cj in range(j0, j1 + 1):
                for ck in range(k0, k1 + 1):
                    a0, a1 = _cell_run_jit(ukeys, starts, ci, cj, ck)
                    for s in range(a0, a1):
                        k = order[s]
                        # Ray vs the position's bounding sphere.
                        wx, wy, wz = px - M[k, 0], py - M[k, 1], pz - M[k, 2]
                        b = wx * nx + wy * ny + wz * nz
                        c = wx * wx + wy * wy + wz * wz - rb * rb
                        disc = b * b - c
                        if disc < 0:
                            continue
                        sq = math.sqrt(disc)
                        ta = -b - sq
                        tb = -b + sq
                        t_end = min(tmax, best)
                        if tb < t0 or ta > t_end:
                            continue
                        t = max(t0, ta)
                        tx, ty, tz = T[k, 0], T[k, 1], T[k, 2]
                        ux, uy, uz = U[k, 0], U[k, 1], U[k, 2]
                        # The cutter lies within R of its axis segment [rc, top] above the
                        # tip, a point the trace stops at within R + eps: skip the cutter
                        # when the window's segment passes farther away.
                        if _seg_dist_jit(px + t * nx, py + t * ny, pz + t * nz,
                                         px + t_end * nx, py + t_end * ny, pz + t_end * nz,
                                         tx + rc * ux, ty + rc * uy, tz + rc * uz,
                                         tx + top * ux, ty + top * uy, tz + top * uz) > R + eps:
                            continue
                        best = _trace_jit(px, py, pz, nx, ny, nz, t, t_end, tx, ty, tz,
                                          ux, uy, uz, a, rc, top, eps, best)
        out[i] = best


def _position_py(px, py, pz, nx, ny, nz, t0, tmax, T, U, M, k, rb, a, rc, top, R, eps, best):
    """The residual so far of a sample's line lowered by the cutter at position ``k``: skipped
    where the line meets its bounding sphere (centre ``M[k]``, radius ``rb``) outside the
    window or crosses the plane of its tip above the window's end (the cutter lies above
    it), or where the window's segment passes farther than ``R + eps`` from its axis
    segment; traced (:func:`_trace_py`) from the sphere's entry otherwise."""
    wx, wy, wz = px - M[k, 0], py - M[k, 1], pz - M[k, 2]
    b = wx * nx + wy * ny + wz * nz
    c = wx * wx + wy * wy + wz * wz - rb * rb
    disc = b * b - c
    if disc < 0:
        return best
    sq = math.sqrt(disc)
    ta = -b - sq
    tb = -b + sq
    t_end = min(tmax, best)
    if tb < t0 or ta > t_end:
        return best
    tx, ty, tz = T[k, 0], T[k, 1], T[k, 2]
    ux, uy, uz = U[k, 0], U[k, 1], U[k, 2]
    nk = nx * ux + ny * uy + nz * uz
    if nk > 1e-3:
        if ((tx - px) * ux + (ty - py) * uy + (tz - pz) * uz - eps - 1e-9) / nk > t_end:
            return best
    t = max(t0, ta)
    if _seg_dist_jit(px + t * nx, py + t * ny, pz + t * nz,
                     px + t_end * nx, py + t_end * ny, pz + t_end * nz,
                     tx + rc * ux, ty + rc * uy, tz + rc * uz,
                     tx + top * ux, ty + top * uy, tz + top * uz) > R + eps:
        return best
    return _trace_jit(px, py, pz, nx, ny, nz, t, t_end, tx, ty, tz, ux, uy, uz, a, rc, top,
                      eps, best)


def _sweep_chunks_py(P, Nn, T, U, M, C, CR, CU, CD, first, order, ukeys, starts, origin, cs,
                     reach, a, rc, top, rb, R, tlo, tmax, eps, out):
    """:func:`_sweep_py` over runs of consecutive positions (:func:`chunks`): a run is skipped
    where the sample's line meets its bounding sphere (centre ``C``, radius ``CR``) outside
    the window, or enters the half-space ``x . CU >= CD`` that holds all its cutters above
    the window's end; the positions of the others are tested by :func:`_position_py`. Every
    cutter lies in those sets and a trace stops within ``eps`` of a cutter, so no skipped
    position could lower the residual. The samples go in blocks of consecutive ones (near
    each other on the surface), each starting with the position that gave the sample before
    it its residual. The residual is a minimum over positions whose traces do not depend on
    the order, so it is that of :func:`_sweep_py`."""
    m = P.shape[0]
    tol = eps + 1e-9
    block = 16
    for bi in prange((m + block - 1) // block):
        prev = -1
        for i in range(bi * block, min(m, (bi + 1) * block)):
            px, py, pz = P[i, 0], P[i, 1], P[i, 2]
            nx, ny, nz = Nn[i, 0], Nn[i, 1], Nn[i, 2]
            t0 = tlo[i]
            tm = 0.5 * (t0 + tmax)
            cx, cy, cz = px + tm * nx, py + tm * ny, pz + tm * nz
            best = np.inf
            bk = -1
            if prev >= 0:
                best = _position_jit(px, py, pz, nx, ny, nz, t0, tmax, T, U, M, prev, rb, a, rc,
                                     top, R, eps, best)
                if best < np.inf:
                    bk = prev
            i0, i1, j0, j1, k0, k1 = _cell_box_jit(cx, cy, cz, reach, origin, cs)
            for ci in range(i0, i1 + 1):
                dx = max(origin[0] + ci * cs - cx, 0.0, cx - origin[0] - (ci + 1) * cs)
                for cj in range(j0, j1 + 1):
                    dy = max(origin[1] + cj * cs - cy, 0.0, cy - origin[1] - (cj + 1) * cs)
                    for ck in range(k0, k1 + 1):
                        # Only the cells that come within reach of the window's midpoint.
                        dz = max(origin[2] + ck * cs - cz, 0.0, cz - origin[2] - (ck + 1) * cs)
                        if dx * dx + dy * dy + dz * dz > reach * reach:
                            continue
                        a0, a1 = _cell_run_jit(ukeys, starts, ci, cj, ck)
                        for s in range(a0, a1):
                            j = order[s]
                            # Ray vs the run's bounding sphere.
                            wx, wy, wz = px - C[j, 0], py - C[j, 1], pz - C[j, 2]
                            b = wx * nx + wy * ny + wz * nz
                            c = wx * wx + wy * wy + wz * wz - CR[j] * CR[j]
                            disc = b * b - c
                            if disc < 0:
                                continue
                            sq = math.sqrt(disc)
                            t_end = min(tmax, best)
                            if -b + sq < t0 or -b - sq > t_end:
                                continue
                            # Ray vs the half-space above which every cutter of the run lies.
                            nu = nx * CU[j, 0] + ny * CU[j, 1] + nz * CU[j, 2]
                            if nu > 1e-3:
                                pu = px * CU[j, 0] + py * CU[j, 1] + pz * CU[j, 2]
                                if (CD[j] - pu - tol) / nu > t_end:
                                    continue
                            for k in range(first[j], first[j + 1]):
                                b0 = best
                                best = _position_jit(px, py, pz, nx, ny, nz, t0, tmax, T, U, M,
                                                     k, rb, a, rc, top, R, eps, best)
                                if best < b0:
                                    bk = k
            out[i] = best
            prev = bk


#: Consecutive cutter positions per run of :func:`chunks`, and the step between two positions
#: (mm) from which a new run starts.
CHUNK = 16
CHUNK_JUMP_MM = 0.5
#: Cells of the runs' hash grid per reach of a window (the cells visited are those within
#: reach of the window's midpoint).
CHUNK_CELLS = 3


def chunks(T: FloatArray, U: FloatArray, M: FloatArray, *, rb: float, a: float, rc: float,
           size: int = CHUNK, jump_mm: float = CHUNK_JUMP_MM):
    """Runs of at most ``size`` consecutive positions (a new one also where a position is more
    than ``jump_mm`` from the one before): ``(C, CR, CU, CD, first)``, per run the centre and
    radius of a sphere holding the positions' bounding spheres (centres ``M``, radius ``rb``),
    the mean axis ``CU`` and ``CD``, the least of ``x . CU`` over its cutters (``-inf`` where
    an axis turns more than 60 degrees from the mean), and the first position of every run
    (one more entry, the number of positions). A cutter at tip ``t``, axis ``u`` at angle
    ``θ`` from ``CU`` reaches down to ``t . CU - a sin θ - rc (1 - cos θ)`` (its core's
    bottom disc grown by ``rc``)."""
    n = len(M)
    d = np.linalg.norm(np.diff(M, axis=0), axis=1)
    brk = np.concatenate([[True], d > jump_mm])
    idx = np.arange(n)
    seg_start = np.maximum.accumulate(np.where(brk, idx, 0))
    new = brk | ((idx - seg_start) % size == 0)
    first = np.flatnonzero(new)
    cid = np.cumsum(new) - 1
    nc = len(first)
    cnt = np.bincount(cid, minlength=nc)
    C = np.stack([np.bincount(cid, M[:, k], nc) / cnt for k in range(3)], axis=1)
    CR = np.zeros(nc)
    np.maximum.at(CR, cid, np.linalg.norm(M - C[cid], axis=1))
    CR = CR + rb + 1e-9
    CU = np.stack([np.bincount(cid, U[:, k], nc) for k in range(3)], axis=1)
    CU /= np.maximum(np.linalg.norm(CU, axis=1, keepdims=True), 1e-300)
    cos = np.sum(U * CU[cid], axis=1)
    sin = np.sqrt(np.maximum(0.0, 1.0 - cos * cos))
    low = np.sum(T * CU[cid], axis=1) - a * sin - rc * (1.0 - cos) - 1e-7
    CD = np.full(nc, np.inf)
    np.minimum.at(CD, cid, np.where(cos > 0.5, low, -np.inf))
    return (np.ascontiguousarray(C), CR, np.ascontiguousarray(CU), CD,
            np.append(first, n).astype(np.int64))


_sdf_jit = sdf_point
_seg_dist_jit = _seg_dist_py
_cell_run_jit = cell_run
_cell_box_jit = cell_box
_trace_jit = _trace_py
_position_jit = _position_py
_HELPERS = {"_sdf_jit": "sdf_point", "_seg_dist_jit": "_seg_dist_py", "_cell_run_jit": "cell_run",
            "_cell_box_jit": "cell_box",
            "_trace_jit": "_trace_py", "_position_jit": "_position_py"}


def _kernel():
    return _jit.compiled(globals(), ("_sweep_py",), parallel=("_sweep_py",), helpers=_HELPERS)[0]


def _chunks_kernel():
    return _jit.compiled(globals(), ("_sweep_chunks_py",), parallel=("_sweep_chunks_py",),
                         helpers=_HELPERS)[0]


def sweep_residuals(P: FloatArray, normals: FloatArray, tips: FloatArray, axes: FloatArray, *,
                    radius_mm: float, corner_mm: float, t_min_mm: float | FloatArray,
                    t_max_mm: float, top_mm: float | None = None,
                    eps_mm: float = 1e-4, search: str = "chunks",
                    compiled: bool = True) -> FloatArray:
    """Signed height (mm) where each sample's normal line first enters one of the cutters at
    ``tips``/``axes`` (k, 3), within ``[t_min, t_max]``; ``+inf`` where none is met; an
    entry below ``t_min`` counts as ``t_min``.

    radius_mm, corner_mm : the cutter's R and rc; top_mm : height of its cutting part above
    the tip (default rc + R: the window sees the bottom, the flank's gouges are the
    drop-cutter's). ``search``: ``"chunks"`` visits runs of consecutive positions and skips
    those that cannot lower a residual (:func:`_sweep_chunks_py`), ``"positions"`` visits
    every position round the window (:func:`_sweep_py`); the same residuals. ``compiled=False``
    runs the plain Python kernel.
    """
    if search not in ("chunks", "positions"):
        raise ValueError(f"sweep_residuals: search must be 'chunks' or 'positions', not {search!r}")
    P = np.ascontiguousarray(P, float)
    Nn = np.ascontiguousarray(normals, float)
    m = len(P)
    out = np.full(m, np.inf)
    T = np.ascontiguousarray(tips, float).reshape(-1, 3)
    U = np.asarray(axes, float).reshape(-1, 3)
    if m == 0 or len(T) == 0:
        return out
    U = np.ascontiguousarray(U / np.linalg.norm(U, axis=1, keepdims=True))
    R, rc = float(radius_mm), float(corner_mm)
    a = R - rc
    top = rc + R if top_mm is None else float(top_mm)
    # Bounding sphere of a cutter's cutting part: centre half-way up, radius to its rim.
    M = np.ascontiguousarray(T + 0.5 * top * U)
    rb = math.hypot(0.5 * top, R) + 1e-9
    t_lo = np.ascontiguousarray(np.broadcast_to(np.asarray(t_min_mm, float), (m,)))
    half = 0.5 * (float(t_max_mm) - float(t_lo.min()))
    tail = (float(a), float(rc), float(top), float(rb), R, t_lo, float(t_max_mm),
            float(eps_mm), out)
    if search == "chunks":
        C, CR, CU, CD, first = chunks(T, U, M, rb=rb, a=a, rc=rc)
        reach = float(CR.max()) + half + 1e-9
        g = _grid_of(C, P, reach, t_lo, t_max_mm, cs=reach / CHUNK_CELLS)
        kern = _chunks_kernel() if compiled else None
        (kern or _sweep_chunks_py)(P, Nn, T, U, M, C, CR, CU, CD, first, g.order, g.ukeys,
                                   g.starts, g.origin, g.cs, float(reach), *tail)
        return out
    reach = rb + half + 1e-9
    g = _grid_of(M, P, reach, t_lo, t_max_mm)
    kern = _kernel() if compiled else None
    (kern or _sweep_py)(P, Nn, T, U, M, g.order, g.ukeys, g.starts, g.origin, g.cs,
                        float(reach), *tail)
    return out


def _grid_of(X: FloatArray, P: FloatArray, reach: float, t_lo: FloatArray, t_max_mm: float,
             cs: float | None = None):
    """The hash grid of the points ``X`` in cells of side ``cs`` (default ``reach``), wide
    enough for every sample's window."""
    cs = reach if cs is None else float(cs)
    origin = np.minimum(X.min(axis=0), P.min(axis=0)) - 2 * cs - abs(float(t_lo.min())) \
        - abs(float(t_max_mm))
    span = float((np.maximum(X.max(axis=0), P.max(axis=0)) - origin).max()) + 2 * reach
    return hash_grid(X, cs, origin, span)
