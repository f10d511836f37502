"""Residual heights under a swept cutter of any shape (ball, bull-nose, flat).

The cutter's motion is sampled at positions at most ``step_mm`` apart along the program (tip
and axis interpolated linearly in joint space, :func:`ofdpath.check.verify.subdivide_moves`).
Each surface sample's normal line ``p + t n`` is intersected with every nearby static cutter:
the cutter is convex, so along the line its signed distance (:func:`ofdpath.machine.shape.sdf`)
is convex in ``t`` and sphere tracing from the bottom of the window finds the first entry;
the smallest entry over the positions is the sample's residual height (negative: a gouge).

Between two positions the true sweep lies below the sampled one: the residual is over-stated
(never under-stated) by at most ``step² / (8 rc)`` where the corner cuts and ``step sin λ / 2``
where a flat bottom inclined by ``λ`` cuts, 0.0013 and 0.0013 mm at the default 0.1 mm step
(rc 1 mm, λ 3°); gouges are under-stated by as much.
"""

from __future__ import annotations

import math

import numpy as np

from ofdpath import _jit
from ofdpath._grid import cell_run, hash_grid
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


def _sweep_py(P, Nn, T, U, M, order, ukeys, starts, origin, cs, reach, a, rc, top, rb, R,
              tlo, tmax, eps, out):
    m = P.shape[0]
    for i in prange(m):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        nx, ny, nz = Nn[i, 0], Nn[i, 1], Nn[i, 2]
        t0 = tlo[i]
        # Window midpoint: candidate positions have their bounding-sphere centre within reach.
        tm = 0.5 * (t0 + tmax)
        cx, cy, cz = px + tm * nx, py + tm * ny, pz + tm * nz
        best = np.inf
        i0 = int(math.floor((cx - reach - origin[0]) / cs))
        i1 = int(math.floor((cx + reach - origin[0]) / cs))
        j0 = int(math.floor((cy - reach - origin[1]) / cs))
        j1 = int(math.floor((cy + reach - origin[1]) / cs))
        k0 = int(math.floor((cz - reach - origin[2]) / cs))
        k1 = int(math.floor((cz + reach - origin[2]) / cs))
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
                        # tip: skip it when the window's segment passes farther away.
                        if _seg_dist_jit(px + t * nx, py + t * ny, pz + t * nz,
                                         px + t_end * nx, py + t_end * ny, pz + t_end * nz,
                                         tx + rc * ux, ty + rc * uy, tz + rc * uz,
                                         tx + top * ux, ty + top * uy, tz + top * uz) > R:
                            continue
                        for _ in range(200):
                            g = _sdf_jit(px + t * nx, py + t * ny, pz + t * nz,
                                         tx, ty, tz, ux, uy, uz, a, rc, top)
                            if g <= eps:
                                if t < best:
                                    best = t
                                break
                            t += g
                            if t > t_end:
                                break
        out[i] = best


_sdf_jit = sdf_point
_seg_dist_jit = _seg_dist_py
_cell_run_jit = cell_run


def _kernel():
    return _jit.compiled(globals(), ("_sweep_py",), parallel=("_sweep_py",),
                         helpers={"_sdf_jit": "sdf_point", "_seg_dist_jit": "_seg_dist_py",
                                  "_cell_run_jit": "cell_run"})[0]


def sweep_residuals(P: FloatArray, normals: FloatArray, tips: FloatArray, axes: FloatArray, *,
                    radius_mm: float, corner_mm: float, t_min_mm: float | FloatArray,
                    t_max_mm: float, top_mm: float | None = None,
                    eps_mm: float = 1e-4) -> FloatArray:
    """Signed height (mm) where each sample's normal line first enters one of the cutters at
    ``tips``/``axes`` (k, 3), within ``[t_min, t_max]``; ``+inf`` where none is met; an
    entry below ``t_min`` counts as ``t_min``.

    radius_mm, corner_mm : the cutter's R and rc; top_mm : height of its cutting part above
    the tip (default rc + R: the window sees the bottom, the flank's gouges are the
    drop-cutter's).
    """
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
    reach = rb + 0.5 * (float(t_max_mm) - float(t_lo.min())) + 1e-9
    cs = reach
    origin = np.minimum(M.min(axis=0), P.min(axis=0)) - 2 * cs - abs(float(t_lo.min())) \
        - abs(float(t_max_mm))
    span = float((np.maximum(M.max(axis=0), P.max(axis=0)) - origin).max()) + 2 * reach
    g = hash_grid(M, cs, origin, span)
    _kernel()(P, Nn, T, U, M, g.order, g.ukeys, g.starts, g.origin, g.cs, float(reach), float(a), float(rc), float(top), float(rb), R, t_lo,
              float(t_max_mm), float(eps_mm), out)
    return out
