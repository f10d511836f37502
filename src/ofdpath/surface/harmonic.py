"""Harmonic flattening of a disk-like mesh into the parameter plane (the flattening stage).

``harmonic`` maps every vertex into the parameter plane (UV): the outer boundary loop is fixed
by arc length onto the unit circle or the unit square, hole loops stay free (natural
boundary), and the interior solves the cotangent Laplace equation
(:mod:`ofdpath.surface.laplacian`, solved by :mod:`ofdpath.surface.solve`). If the cotangent
map flips a triangle (cotangent weights can be negative on obtuse meshes), the mean-value
weights, which are always positive, are used instead and the fallback is recorded. The
result, a :class:`Flattening`, carries the flip count and the angle distortion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ofdpath import _jit
from ofdpath._types import FloatArray, IntArray
from ofdpath.errors import ConfigError, MeshError
from ofdpath.surface.graph import components
from ofdpath.surface.laplacian import (corner_angles, cotan_system, dirichlet_system,
                                       meanvalue_laplacian)
from ofdpath.surface.solve import SOLVERS, solve_dirichlet

BOUNDARIES = ("circle", "square")


@dataclass(frozen=True)
class Flattening:
    """Result of :func:`harmonic`.

    Attributes
    ----------
    uv : (n, 2) float64
        Parameter-plane position of every vertex.
    method : str
        ``"harmonic-cotan"``, or ``"harmonic-meanvalue"`` after the fallback.
    boundary : str
        ``"circle"`` or ``"square"``.
    flipped : int
        Triangles whose UV area is negative in the final map.
    fallback : bool
        True when the cotangent map flipped triangles and mean-value weights were used.
    angle_distortion_p95 : float
        95th percentile over all triangle corners of |3D angle - UV angle|, degrees.
    solver : str
        Linear solver that produced ``uv``: ``"multifrontal"``, ``"libigl"``, ``"cholespy"``,
        ``"scipy-superlu"``
        (cotangent weights) or ``"scipy-splu"`` (mean-value weights, not symmetric).
    """

    uv: FloatArray
    method: str
    boundary: str
    flipped: int
    fallback: bool
    angle_distortion_p95: float
    solver: str


def signed_areas_2d(UV: FloatArray, F: IntArray) -> FloatArray:
    """Signed UV area of each triangle, (m,) float64 (positive = counter-clockwise)."""
    q = UV[F]
    d1 = q[:, 1] - q[:, 0]
    d2 = q[:, 2] - q[:, 0]
    return 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def angle_distortion_p95(V: FloatArray, F: IntArray, UV: FloatArray) -> float:
    """95th percentile of |3D angle - UV angle| over all triangle corners, degrees."""
    if len(F) == 0:
        return 0.0
    kern = _kernels() if len(F) >= _jit.NUMBA_MIN else None
    if kern is not None:
        d = np.empty((len(F), 3))
        kern[0](np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F),
                np.ascontiguousarray(UV, dtype=np.float64), d)
    else:
        d = np.abs(corner_angles(V, F) - corner_angles(UV, F))
    return float(np.degrees(np.percentile(d, 95)))


# ----------------------------------------------------------------------------- boundary


def _loop_follows_winding(F: IntArray, loop: IntArray, n: int) -> bool:
    """True when most loop edges (loop[k] -> loop[k+1]) are directed edges of the faces."""
    directed = np.sort((F * n + np.roll(F, -1, axis=1)).ravel())
    e = loop * n + np.roll(loop, -1)
    pos = np.searchsorted(directed, e)
    hit = directed[np.minimum(pos, len(directed) - 1)] == e
    return bool(hit.sum() * 2 >= len(loop))


def _arc_params(P: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cumulative arc length at each loop vertex (starting at 0) and the edge lengths."""
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    return s, seg


def square_corners(P: FloatArray) -> IntArray:
    """Indices into the loop of the 4 square corners, increasing.

    The 4 sharpest turns when they stand out clearly (each >= 30 deg and the 5th sharpest at most
    half the 4th), else the loop points nearest to the quarter arc lengths.
    """
    k = len(P)
    e_in = P - np.roll(P, 1, axis=0)
    e_out = np.roll(P, -1, axis=0) - P
    cosang = np.einsum("kd,kd->k", e_in, e_out) / np.maximum(
        np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1), 1e-300)
    turn = np.arccos(np.clip(cosang, -1.0, 1.0))
    order = np.argsort(-turn)
    if k >= 5:
        t4, t5 = turn[order[3]], turn[order[4]]
        if t4 >= np.radians(30.0) and t5 <= 0.5 * t4:
            return np.sort(order[:4])
    s, seg = _arc_params(P)
    total = seg.sum()
    targets = total * np.arange(4) / 4.0
    idx = np.searchsorted(s, targets)
    idx = np.clip(idx, 1, k - 1)
    nearer = np.abs(s[idx - 1] - targets) <= np.abs(s[idx] - targets)
    idx = np.where(nearer, idx - 1, idx)
    idx[0] = 0
    for c in range(1, 4):  # 4 corners: keep them distinct and increasing on coarse loops
        idx[c] = min(max(idx[c], idx[c - 1] + 1), k - 4 + c)
    return idx.astype(np.int64)


def boundary_positions(V: FloatArray, loop: IntArray, *, boundary: str = "circle",
                       ccw: bool = True) -> FloatArray:
    """UV positions of the outer loop's vertices, by arc length.

    Parameters
    ----------
    V : (n, 3) float64
    loop : (k,) int64, vertex indices ordered along the loop.
    boundary : ``"circle"`` (unit circle, loop[0] at angle 0) or ``"square"`` ([0, 1]^2).
    ccw : traverse the image counter-clockwise.

    Returns
    -------
    (k, 2) float64
    """
    P = V[loop]
    if boundary == "circle":
        s, seg = _arc_params(P)
        th = 2.0 * np.pi * s / seg.sum()
        uv = np.column_stack([np.cos(th), np.sin(th)])
        if not ccw:
            uv[:, 1] *= -1.0
        return uv
    corners = square_corners(P)
    shift = corners[0]
    P = np.roll(P, -shift, axis=0)
    corners = corners - shift
    s, seg = _arc_params(P)
    k = len(P)
    side = np.searchsorted(corners, np.arange(k), side="right") - 1      # 0..3
    start = corners[side]
    end_s = np.where(side < 3, s[corners[np.minimum(side + 1, 3)]], seg.sum())
    t = (s - s[start]) / np.maximum(end_s - s[start], 1e-300)
    a = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    b = np.roll(a, -1, axis=0)
    uv = a[side] + t[:, None] * (b[side] - a[side])
    if not ccw:
        uv = uv[:, ::-1].copy()   # mirror in the diagonal: same square, other orientation
    return np.roll(uv, shift, axis=0)



def _check_reaches_loop(F: IntArray, n: int, loop: IntArray) -> None:
    """Raise MeshError when a connected part of the mesh does not touch the outer loop."""
    ncomp, lab = components(F.ravel(), np.roll(F, -1, axis=1).ravel(), n)
    if ncomp == 1:
        return
    used = np.zeros(ncomp, dtype=bool)
    used[lab[F.ravel()]] = True
    touched = np.zeros(ncomp, dtype=bool)
    touched[lab[loop]] = True
    bad = int(np.count_nonzero(used & ~touched))
    if bad:
        raise MeshError(f"mesh: {bad} connected part(s) of the surface are not connected to the "
                        "outer boundary loop (the harmonic map is undefined there)")


# ----------------------------------------------------------------------------- harmonic


def harmonic(V: FloatArray, F: IntArray, outer_loop: IntArray, *, boundary: str = "circle",
             solver: str = "auto") -> Flattening:
    """Harmonic map of a disk-like mesh (with optional holes) into the plane.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions, mm.
    F : (m, 3) int64
        Triangles; the UV image of a face keeps its winding (counter-clockwise when not flipped).
    outer_loop : (k,) int64
        Vertex indices of the outer boundary, ordered along the loop (either direction). Its
        vertices are fixed by arc length onto the unit circle (``loop[0]`` at angle 0) or the unit
        square [0, 1]^2. Other boundary loops (holes) stay free (natural boundary).
    boundary : ``"circle"`` or ``"square"``
    solver : ``"auto"`` (the multifrontal Cholesky of :mod:`ofdpath.surface.cholesky` from
        MULTIFRONTAL_MIN free vertices, else libigl; then cholespy, then SuperLU),
        ``"multifrontal"``, ``"libigl"``, ``"cholespy"`` or ``"scipy"``; a named solver that
        fails falls back to the next in that order.

    Returns
    -------
    Flattening

    Notes
    -----
    The cotangent matrix is the P1 stiffness matrix, so its interior block is symmetric positive
    definite even where obtuse triangles make some edge weights negative; negative weights are
    kept (clamping them would break linear precision) and any fold they cause is caught by the
    flip count, which triggers the mean-value fallback.

    Raises
    ------
    ConfigError
        ``boundary`` or ``solver`` not recognised.
    MeshError
        Bad arrays or loop, or a part of the mesh not connected to the outer loop.

    Examples
    --------
    >>> from ofdpath.surface.builtin import plane
    >>> V, F = plane(10.0, 5)
    >>> loop = np.array([0, 1, 2, 3, 4, 9, 14, 19, 24, 23, 22, 21, 20, 15, 10, 5])
    >>> fl = harmonic(V, F, loop)
    >>> fl.method, fl.flipped, bool(np.allclose(np.hypot(*fl.uv[loop].T), 1.0))
    ('harmonic-cotan', 0, True)
    """
    if boundary not in BOUNDARIES:
        raise ConfigError(f"--flatten: boundary must be one of {', '.join(BOUNDARIES)}, "
                          f"got {boundary!r}")
    if solver not in SOLVERS:
        raise ConfigError(f"flatten solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    loop = np.asarray(outer_loop, dtype=np.int64).ravel()
    n = len(V)
    if V.ndim != 2 or V.shape[1] != 3 or not np.all(np.isfinite(V)):
        raise MeshError("mesh: vertices must be a finite (n, 3) array")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or F.min() < 0 or F.max() >= n:
        raise MeshError("mesh: faces must be a non-empty (m, 3) array of vertex indices")
    if len(loop) < 3 or loop.min() < 0 or loop.max() >= n or len(np.unique(loop)) != len(loop):
        raise MeshError("mesh: the outer boundary loop needs at least 3 distinct vertex indices")
    if boundary == "square" and len(loop) < 4:
        raise MeshError("mesh: a square boundary needs an outer loop of at least 4 vertices")

    ccw = _loop_follows_winding(F, loop, n)
    fixed_uv = boundary_positions(V, loop, boundary=boundary, ccw=ccw)
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    is_fixed = np.zeros(n, dtype=bool)
    is_fixed[loop] = True
    free = np.flatnonzero(used & ~is_fixed)
    _check_reaches_loop(F, n, loop)
    uv = np.zeros((n, 2))
    uv[loop] = fixed_uv

    def solve(system, symmetric):
        if len(free) == 0:
            return uv.copy(), "none"
        X, name = solve_dirichlet(*system(), symmetric=symmetric, solver=solver, P=V[free])
        out = uv.copy()
        out[free] = X
        return out, name

    uv_c, name = solve(lambda: cotan_system(V, F, loop, fixed_uv, free), True)
    flipped = int(np.count_nonzero(signed_areas_2d(uv_c, F) < 0))
    method, fallback, final = "harmonic-cotan", False, uv_c
    if flipped:
        uv_m, name = solve(lambda: dirichlet_system(meanvalue_laplacian(V, F), loop, fixed_uv,
                                                     free), False)
        flipped = int(np.count_nonzero(signed_areas_2d(uv_m, F) < 0))
        method, fallback, final = "harmonic-meanvalue", True, uv_m
    return Flattening(uv=final, method=method, boundary=boundary, flipped=flipped,
                      fallback=fallback, angle_distortion_p95=angle_distortion_p95(V, F, final),
                      solver=name)


# ----------------------------------------------------------------------------- compiled
# The corner-angle distortion in one pass over the faces (numba, cached on disk); used from
# _jit.NUMBA_MIN faces. Same arithmetic as corner_angles.


def _angle(ax, ay, az, bx, by, bz):  # pragma: no cover - compiled by numba
    cx = ay * bz - az * by
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz)


def _angle_diff_py(V, F, UV, out):  # pragma: no cover - compiled by numba
    for f in range(F.shape[0]):
        for c in range(3):
            i, j, k = F[f, c], F[f, (c + 1) % 3], F[f, (c + 2) % 3]
            a3 = _angle_jit(V[j, 0] - V[i, 0], V[j, 1] - V[i, 1], V[j, 2] - V[i, 2],
                            V[k, 0] - V[i, 0], V[k, 1] - V[i, 1], V[k, 2] - V[i, 2])
            a2 = _angle_jit(UV[j, 0] - UV[i, 0], UV[j, 1] - UV[i, 1], 0.0,
                            UV[k, 0] - UV[i, 0], UV[k, 1] - UV[i, 1], 0.0)
            out[f, c] = abs(a3 - a2)


_angle_jit = _angle


def _kernels():
    """(angle_diff,) compiled with numba, or None when numba is not importable."""
    return _jit.compiled(globals(), ("_angle_diff_py",), helpers={"_angle_jit": "_angle"})
