"""Harmonic flattening of a disk-like mesh and the 2D <-> 3D point maps built on it.

``harmonic`` maps every vertex into the parameter plane (UV): the outer boundary loop is fixed
by arc length onto the unit circle or the unit square, hole loops stay free (natural
boundary), and the interior solves the cotangent Laplace equation. If the cotangent map flips
a triangle (cotangent weights can be negative on obtuse meshes), the mean-value weights, which
are always positive, are used instead and the fallback is recorded.

``SurfaceMap`` answers the questions every later stage asks: which triangle holds a UV point
(``locate``, a uniform bucket grid tested vectorised), where that point is in 3D (``to_3d``),
the surface normal there, and how tangent vectors move between 3D and UV through each face's
Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ofdpath import _jit
from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.errors import ConfigError, MeshError

BOUNDARIES = ("circle", "square")
SOLVERS = ("auto", "multifrontal", "libigl", "cholespy", "scipy")
# From this many unknowns "auto" starts with our multifrontal Cholesky (bench/bench_flatten.py:
# below it libigl is as fast and its factorisation has no numba start-up).
MULTIFRONTAL_MIN = 20000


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


# ----------------------------------------------------------------------------- operators


def _corner_vectors(V: FloatArray, F: IntArray) -> tuple[FloatArray, FloatArray]:
    """For each face corner i, the edge vectors to the next (a) and previous (b) corners.

    Returns ``a, b`` of shape (m, 3, d): corner i of face f has a = V[F[f, i+1]] - V[F[f, i]],
    b = V[F[f, i+2]] - V[F[f, i]].
    """
    P = V[F]                                     # (m, 3, d)
    a = np.roll(P, -1, axis=1) - P
    b = np.roll(P, -2, axis=1) - P
    return a, b


def _cross_norm(a: FloatArray, b: FloatArray) -> FloatArray:
    if a.shape[-1] == 2:
        return np.abs(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])
    return np.linalg.norm(np.cross(a, b), axis=-1)


def corner_angles(V: FloatArray, F: IntArray) -> FloatArray:
    """Interior angle at each triangle corner, radians.

    Parameters
    ----------
    V : (n, 2) or (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    (m, 3) float64, the angle at ``F[:, i]``.
    """
    P0, P1, P2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e0, e1, e2 = P2 - P1, P0 - P2, P1 - P0          # edge opposite each corner
    if V.shape[1] == 2:
        twice_area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    else:
        twice_area = np.linalg.norm(np.cross(e1, e2), axis=1)
    dots = -np.column_stack([np.einsum("md,md->m", e1, e2), np.einsum("md,md->m", e2, e0),
                             np.einsum("md,md->m", e0, e1)])
    return np.arctan2(twice_area[:, None], dots)


def cotan_laplacian(V: FloatArray, F: IntArray) -> sp.csr_matrix:
    """Cotangent Laplacian, positive semi-definite convention.

    ``L[i, j] = -(cot a_ij + cot b_ij) / 2`` for each edge, ``L[i, i] = -sum_j L[i, j]``, so
    ``x^T L x`` is the Dirichlet energy of the piecewise-linear function x (always >= 0, even
    where weights are negative). Cotangents of near-degenerate corners are bounded by 1e10.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix, symmetric.
    """
    n = len(V)
    P0, P1, P2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e0, e1, e2 = P2 - P1, P0 - P2, P1 - P0          # edge opposite each corner
    l0, l1, l2 = (np.einsum("md,md->m", e, e) for e in (e0, e1, e2))
    twice_area = np.linalg.norm(np.cross(e1, e2), axis=1)
    # cot of corner i = -(e_j . e_k) / (2 area); bound near-degenerate corners by 1e10.
    d0 = -np.einsum("md,md->m", e1, e2)
    d1 = -np.einsum("md,md->m", e2, e0)
    d2 = -np.einsum("md,md->m", e0, e1)
    floor = 1e-10 * np.sqrt(np.maximum.reduce([l0 * l1, l1 * l2, l2 * l0])) + 1e-300
    inv = 0.5 / np.maximum(twice_area, floor)
    w = np.concatenate([d0 * inv, d1 * inv, d2 * inv])   # weight of edges (1,2), (2,0), (0,1)
    j = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    k = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    diag = np.bincount(j, weights=w, minlength=n) + np.bincount(k, weights=w, minlength=n)
    rows = np.concatenate([j, k, np.arange(n)])
    cols = np.concatenate([k, j, np.arange(n)])
    data = np.concatenate([-w, -w, diag])
    return sp.csr_matrix((data, (rows, cols)), shape=(n, n))


def meanvalue_laplacian(V: FloatArray, F: IntArray) -> sp.csr_matrix:
    """Mean-value Laplacian (Floater 2003): positive weights, not symmetric.

    Row i holds ``-w_ij`` off the diagonal and ``sum_j w_ij`` on it, with
    ``w_ij = (tan(alpha/2) + tan(beta/2)) / |v_i - v_j|`` and alpha, beta the angles at v_i next
    to the edge ij.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    (n, n) scipy.sparse.csr_matrix.
    """
    n = len(V)
    a, b = _corner_vectors(V, F)
    la = np.linalg.norm(a, axis=-1)
    lb = np.linalg.norm(b, axis=-1)
    # tan(theta/2) = |a x b| / (|a||b| + a.b), stable for all angles in (0, pi).
    half = _cross_norm(a, b) / np.maximum(la * lb + np.einsum("mcd,mcd->mc", a, b), 1e-300)
    tiny = 1e-300
    wa = (half / np.maximum(la, tiny)).ravel()
    wb = (half / np.maximum(lb, tiny)).ravel()
    i = F.ravel()
    j = np.roll(F, -1, axis=1).ravel()
    k = np.roll(F, -2, axis=1).ravel()
    rows = np.concatenate([i, i, i, i])
    cols = np.concatenate([j, k, i, i])
    data = np.concatenate([-wa, -wb, wa, wb])
    return sp.coo_matrix((data, (rows, cols)), shape=(n, n)).tocsr()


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
    kern = _flat_kernels() if len(F) >= _NUMBA_MIN else None
    if kern is not None:
        d = np.empty((len(F), 3))
        kern[1](np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F),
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


def _square_corners(P: FloatArray) -> IntArray:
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
    corners = _square_corners(P)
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


# ----------------------------------------------------------------------------- solvers


def _solve_spd(A: sp.spmatrix, B: FloatArray, solver: str,
               P: FloatArray | None = None) -> tuple[FloatArray, str]:
    """Solve A X = B for a symmetric positive definite A.

    ``auto`` tries, in the order of bench/bench_flatten.py's figures: from MULTIFRONTAL_MIN
    unknowns with positions ``P``, our nested-dissection multifrontal Cholesky
    (:mod:`ofdpath.surface.cholesky`); then libigl (Eigen's simplicial Cholesky), cholespy (CHOLMOD)
    and SuperLU. A result that is not finite or leaves a large residual goes to the next
    solver.
    """
    B = np.ascontiguousarray(B, dtype=np.float64)
    if P is not None and (solver == "multifrontal" or
                          (solver == "auto" and A.shape[0] >= MULTIFRONTAL_MIN)):
        try:
            from ofdpath.surface import cholesky

            X = cholesky.factor(A, P).solve(B)
            if X.shape == B.shape and _good(A, X, B):
                return X, "multifrontal"
        except (ImportError, np.linalg.LinAlgError):
            pass
    if solver in ("auto", "libigl"):
        try:
            import igl

            X = np.asarray(igl.min_quad_with_fixed(
                A.tocsc(), -B, np.zeros(0, dtype=np.int64), np.zeros((0, B.shape[1])), pd=True))
            if X.shape == B.shape and _good(A, X, B):
                return X, "libigl"
        except (ImportError, ValueError, RuntimeError, TypeError):
            pass
    if solver in ("auto", "cholespy"):
        try:
            from cholespy import CholeskySolverD, MatrixType

            coo = A.tocoo()
            ch = CholeskySolverD(A.shape[0], coo.row.astype(np.int32), coo.col.astype(np.int32),
                                 coo.data.astype(np.float64), MatrixType.COO)
            X = np.zeros_like(B)
            ch.solve(B, X)
            if _good(A, X, B):
                return X, "cholespy"
        except (ImportError, ValueError, RuntimeError):
            pass
    X = spla.spsolve(A.tocsc(), B)
    return np.asarray(X).reshape(B.shape), "scipy-superlu"


def _good(A: sp.csr_matrix, X: FloatArray, B: FloatArray) -> bool:
    if not np.all(np.isfinite(X)):
        return False
    r = np.abs(A @ X - B).max()
    scale = abs(A).max() * max(np.abs(X).max(), 1e-300) + np.abs(B).max()
    return bool(r <= 1e-8 * scale)


def _dirichlet_system(L: sp.csr_matrix, fixed: IntArray, fixed_uv: FloatArray,
                      free: IntArray) -> tuple[sp.csr_matrix, FloatArray]:
    """``L[free, free]`` and ``-L[free, fixed] @ fixed_uv``."""
    Lc = L.tocsc()
    A = Lc[:, free].tocsr()[free]
    rhs = -(Lc[:, fixed].tocsr()[free] @ fixed_uv)
    return A, rhs


def cotan_system(V: FloatArray, F: IntArray, fixed: IntArray, fixed_uv: FloatArray,
                 free: IntArray) -> tuple[sp.csr_matrix, FloatArray]:
    """The Dirichlet problem of :func:`cotan_laplacian` on the ``free`` vertices.

    Returns ``A = L[free, free]`` (sparse, symmetric) and
    ``rhs = -L[free, fixed] @ fixed_uv``, the same as extracting them from the full matrix.
    From _NUMBA_MIN faces they are assembled directly, face by face (compiled), without the
    full matrix or the sparse slicing, which took most of the flattening time apart from the
    solve at a million faces.
    """
    kern = _flat_kernels() if len(F) >= _NUMBA_MIN else None
    if kern is None:
        return _dirichlet_system(cotan_laplacian(V, F), fixed, fixed_uv, free)
    n = len(V)
    slot = np.full(n, -1, dtype=np.int64)
    slot[free] = np.arange(len(free))
    vals = np.zeros((n, fixed_uv.shape[1]))
    vals[fixed] = fixed_uv
    indptr, indices, data, rhs = kern[0](np.ascontiguousarray(V, dtype=np.float64),
                                         np.ascontiguousarray(F, dtype=np.int64), slot,
                                         len(free), vals)
    # Every entry sums its faces in face order, so A is exactly symmetric: the CSR arrays are
    # also its CSC arrays (what the Cholesky solvers take), no conversion needed.
    A = sp.csc_matrix((data, indices, indptr), shape=(len(free), len(free)))
    A.has_sorted_indices = True
    return A, rhs


def _solve_dirichlet(A: sp.csr_matrix, rhs: FloatArray, *, symmetric: bool,
                     solver: str, P: FloatArray | None = None) -> tuple[FloatArray, str]:
    """Solve A X = rhs (the free block of a Laplacian and its boundary terms); ``P`` are the
    free vertices' positions (for the multifrontal solver's dissection)."""
    if symmetric:
        X, name = _solve_spd(A, rhs, solver, P)
    else:
        X = spla.splu(A.tocsc()).solve(rhs)
        name = "scipy-splu"
    if not np.all(np.isfinite(X)):
        raise MeshError("mesh: part of the surface is not connected to the outer boundary loop "
                        "(the harmonic map is undefined there)")
    return X, name


def _check_reaches_loop(F: IntArray, n: int, loop: IntArray) -> None:
    """Raise MeshError when a connected part of the mesh does not touch the outer loop."""
    from ofdpath.surface.graph import components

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
        X, name = _solve_dirichlet(*system(), symmetric=symmetric, solver=solver, P=V[free])
        out = uv.copy()
        out[free] = X
        return out, name

    uv_c, name = solve(lambda: cotan_system(V, F, loop, fixed_uv, free), True)
    flipped = int(np.count_nonzero(signed_areas_2d(uv_c, F) < 0))
    method, fallback, final = "harmonic-cotan", False, uv_c
    if flipped:
        uv_m, name = solve(lambda: _dirichlet_system(meanvalue_laplacian(V, F), loop, fixed_uv,
                                                     free), False)
        flipped = int(np.count_nonzero(signed_areas_2d(uv_m, F) < 0))
        method, fallback, final = "harmonic-meanvalue", True, uv_m
    return Flattening(uv=final, method=method, boundary=boundary, flipped=flipped,
                      fallback=fallback, angle_distortion_p95=angle_distortion_p95(V, F, final),
                      solver=name)


# ----------------------------------------------------------------------------- loops


def boundary_edges(F: IntArray, n: int) -> tuple[IntArray, IntArray, IntArray]:
    """Directed boundary edges (a -> b as the face winds them) and their faces."""
    a = F.ravel()
    b = np.roll(F, -1, axis=1).ravel()
    face = np.repeat(np.arange(len(F), dtype=np.int64), 3)
    key = np.minimum(a, b) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    first = np.r_[True, ks[1:] != ks[:-1]]
    last = np.r_[ks[1:] != ks[:-1], True]
    single = order[first & last]
    return a[single], b[single], face[single]


def _order_loops(a: IntArray, b: IntArray) -> list[IntArray]:
    """Split the successor map a -> b into ordered cycles (vectorised pointer jumping)."""
    if len(a) == 0:
        return []
    verts, inv = np.unique(np.concatenate([a, b]), return_inverse=True)
    k = len(verts)
    ia, ib = inv[: len(a)], inv[len(a):]
    succ = np.arange(k)
    succ[ia] = ib
    from scipy.sparse.csgraph import connected_components

    g = sp.coo_matrix((np.ones(len(a)), (ia, ib)), shape=(k, k))
    ncomp, lab = connected_components(g, directed=False)
    root = np.full(ncomp, k, dtype=np.int64)
    np.minimum.at(root, lab, np.arange(k))
    is_root = np.zeros(k, dtype=bool)
    is_root[root] = True
    # Distance (steps along succ) to the component's root, by pointer doubling.
    p = np.where(is_root, np.arange(k), succ)
    d = (~is_root).astype(np.int64)
    for _ in range(int(np.ceil(np.log2(max(k, 2)))) + 1):
        d = d + d[p]
        p = p[p]
    size = np.bincount(lab, minlength=ncomp)
    pos = (size[lab] - d) % size[lab]
    order = np.lexsort((pos, lab))
    bounds = np.concatenate([[0], np.cumsum(size)])
    return [verts[order[bounds[c]:bounds[c + 1]]] for c in range(ncomp)]


def boundary_loops_from_faces(F: IntArray, n: int | None = None) -> list[IntArray]:
    """Boundary loops of a consistently wound manifold mesh, each ordered as the faces wind it.

    Parameters
    ----------
    F : (m, 3) int64
    n : number of vertices (default ``F.max() + 1``)

    Returns
    -------
    list of (k,) int64 vertex-index arrays, unsorted (see ``SurfaceMap.boundary_uv``).
    """
    F = np.asarray(F, dtype=np.int64)
    n = int(F.max()) + 1 if n is None else n
    a, b, _ = boundary_edges(F, n)
    return _order_loops(a, b)


# ----------------------------------------------------------------------------- surface map


class SurfaceMap:
    """Point maps between the parameter plane (UV) and the surface.

    Parameters
    ----------
    V : (n, 3) float64
        Vertices, mm.
    F : (m, 3) int64
    UV : (n, 2) float64
        Parameter-plane position of each vertex (e.g. ``Flattening.uv`` or ``V[:, :2]``).
    N : (n, 3) float64, optional
        Unit vertex normals; area-weighted from the winding when omitted.
    loops : sequence of (k,) int64, optional
        Boundary loops (outer first), each ordered along the loop; computed from F if omitted.
    tol : float
        Barycentric tolerance of ``locate``: points within ``tol`` (relative to the triangle) of
        an edge count as inside.
    cells_per_face : float
        Density of the bucket grid used by ``locate``.
    engine : ``"auto"`` (numba from 20k triangles when importable, else numpy), ``"numba"`` or
        ``"numpy"``. Implementation of the bucket grid and of ``locate``; same answers.
    """

    def __init__(self, V: FloatArray, F: IntArray, UV: FloatArray, N: FloatArray | None = None,
                 *, loops: Sequence[IntArray] | None = None, tol: float = 1e-9,
                 cells_per_face: float = 1.0, engine: str = "auto") -> None:
        if engine not in ("auto", "numba", "numpy"):
            raise ConfigError(f"surface map: engine must be auto, numba or numpy, got {engine!r}")
        # numba pays ~0.5 s (import and cache load) once per process: worth it on big meshes.
        self.engine = engine if engine != "auto" else ("numba" if len(F) >= 20000 else "numpy")
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.UV = np.ascontiguousarray(UV, dtype=np.float64)
        if self.V.ndim != 2 or self.V.shape[1] != 3:
            raise MeshError("surface map: V must be (n, 3)")
        if self.UV.shape != (len(self.V), 2) or not np.all(np.isfinite(self.UV)):
            raise MeshError("surface map: UV must be a finite (n, 2) array, one row per vertex")
        if self.F.ndim != 2 or self.F.shape[1] != 3 or len(self.F) == 0:
            raise MeshError("surface map: F must be a non-empty (m, 3) array")
        self.tol = float(tol)
        self._N_given = None if N is None else np.ascontiguousarray(N, dtype=np.float64)
        self._loops_given = None if loops is None else [np.asarray(lp, dtype=np.int64)
                                                        for lp in loops]
        self._build_grid(cells_per_face)

    @cached_property
    def N(self) -> FloatArray:
        """(n, 3) float64 unit vertex normals (given, or area-weighted from the winding)."""
        if self._N_given is not None:
            return self._N_given
        return vertex_normals(self.V, self.F)

    # -- bucket grid ---------------------------------------------------------------------

    def _build_grid(self, cells_per_face: float) -> None:
        F, UV = self.F, self.UV
        q = UV[F]                                          # (m, 3, 2)
        d1 = q[:, 1] - q[:, 0]
        d2 = q[:, 2] - q[:, 0]
        det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        ok = np.abs(det) > 1e-300
        idet = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        # l1 = ( d2y rx - d2x ry)/det, l2 = (-d1y rx + d1x ry)/det with r = p - q0.
        coef = np.empty((len(F), 6))
        coef[:, 0] = q[:, 0, 0]
        coef[:, 1] = q[:, 0, 1]
        coef[:, 2] = d2[:, 1] * idet
        coef[:, 3] = -d2[:, 0] * idet
        coef[:, 4] = -d1[:, 1] * idet
        coef[:, 5] = d1[:, 0] * idet
        self._coef = coef
        self._degenerate = ~ok
        lo = q.min(axis=1)
        hi = q.max(axis=1)
        self._lo = lo.min(axis=0)
        span = np.maximum(hi.max(axis=0) - self._lo, 1e-12)
        ncell = max(1.0, cells_per_face * len(F))
        h = float(np.sqrt(span[0] * span[1] / ncell))
        nx = int(np.clip(np.ceil(span[0] / h), 1, 1 << 15))
        ny = int(np.clip(np.ceil(span[1] / h), 1, 1 << 15))
        self._h = np.array([span[0] / nx, span[1] / ny])
        self._n = (nx, ny)
        i0 = np.clip(((lo - self._lo) / self._h).astype(np.int64), 0, [nx - 1, ny - 1])
        i1 = np.clip(((hi - self._lo) / self._h).astype(np.int64), 0, [nx - 1, ny - 1])
        kern = _numba_kernels() if self.engine != "numpy" else None
        if kern is not None:
            self._cell_start, self._cell_faces = kern[0](i0, i1, self._degenerate, nx, ny)
            return
        wx = i1[:, 0] - i0[:, 0] + 1
        wy = i1[:, 1] - i0[:, 1] + 1
        cnt = wx * wy
        cnt[self._degenerate] = 0
        total = int(cnt.sum())
        face = np.repeat(np.arange(len(F), dtype=np.int64), cnt)
        off = np.repeat(np.cumsum(cnt) - cnt, cnt)
        loc = np.arange(total, dtype=np.int64) - off
        wxf = wx[face]
        cx = i0[face, 0] + loc % wxf
        cy = i0[face, 1] + loc // wxf
        cell = (cy * nx + cx).astype(np.int32 if nx * ny < 2**31 else np.int64)
        order = np.argsort(cell, kind="stable")
        self._cell_faces = face[order]
        counts = np.bincount(cell, minlength=nx * ny)
        self._cell_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    def locate(self, uv: FloatArray, *, chunk: int = 1 << 19) -> tuple[IntArray, FloatArray]:
        """Triangle and barycentric coordinates of UV points.

        Parameters
        ----------
        uv : (m, 2) float64

        Returns
        -------
        face : (m,) int64
            Containing triangle, -1 outside the domain (outside the outer loop or in a hole).
        bary : (m, 3) float64
            Barycentric coordinates in ``F[face]`` order (sum 1); NaN where ``face == -1``.
            Points on edges (within ``tol``) are inside; no point is moved.
        """
        uv = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 2))
        m = len(uv)
        face = np.full(m, -1, dtype=np.int64)
        bary = np.full((m, 3), np.nan)
        kern = _numba_kernels() if self.engine != "numpy" else None
        if kern is not None:
            kern[1](uv, self._lo, self._h, self._n[0], self._n[1], self._cell_start,
                    self._cell_faces, self._coef, self.tol, face, bary)
            return face, bary
        for s in range(0, m, chunk):  # bounds the memory of candidate pairs, not per point
            f, b = self._locate_chunk(uv[s:s + chunk])
            face[s:s + chunk] = f
            bary[s:s + chunk] = b
        return face, bary

    def _locate_chunk(self, p: FloatArray) -> tuple[IntArray, FloatArray]:
        m = len(p)
        nx, ny = self._n
        g = np.floor((p - self._lo) / self._h)
        # Points a hair beyond the grid's far edge belong to the last cell.
        eps = 1e-9
        g = np.where((g == [nx, ny]) & (p - self._lo <= self._h * ([nx, ny] + np.float64(eps))),
                     g - 1, g)
        g = np.where((g == -1) & (p - self._lo >= -self._h * eps), 0, g)
        valid = np.all(np.isfinite(g), axis=1) & (g[:, 0] >= 0) & (g[:, 0] < nx) & \
            (g[:, 1] >= 0) & (g[:, 1] < ny)
        cell = np.zeros(m, dtype=np.int64)
        gi = g[valid].astype(np.int64)
        cell[valid] = gi[:, 1] * nx + gi[:, 0]
        start = self._cell_start[cell]
        cnt = np.where(valid, self._cell_start[cell + 1] - start, 0)
        total = int(cnt.sum())
        face = np.full(m, -1, dtype=np.int64)
        bary = np.full((m, 3), np.nan)
        if total == 0:
            return face, bary
        pid = np.repeat(np.arange(m, dtype=np.int64), cnt)
        first = np.cumsum(cnt) - cnt
        idx = np.arange(total, dtype=np.int64) + np.repeat(start - first, cnt)
        cand = self._cell_faces[idx]
        c = self._coef[cand]
        pp = p[pid]
        rx = pp[:, 0] - c[:, 0]
        ry = pp[:, 1] - c[:, 1]
        l1 = c[:, 2] * rx + c[:, 3] * ry
        l2 = c[:, 4] * rx + c[:, 5] * ry
        l0 = 1.0 - l1 - l2
        score = np.minimum(np.minimum(l0, l1), l2)
        has = cnt > 0
        segmax = np.full(m, -np.inf)
        segmax[has] = np.maximum.reduceat(score, first[has])
        hit = np.flatnonzero(score == segmax[pid])
        hp = pid[hit]
        keep = np.r_[True, hp[1:] != hp[:-1]]
        hit = hit[keep]
        hp = hp[keep]
        inside = segmax[hp] >= -self.tol
        hit, hp = hit[inside], hp[inside]
        face[hp] = cand[hit]
        bary[hp, 0] = l0[hit]
        bary[hp, 1] = l1[hit]
        bary[hp, 2] = l2[hit]
        return face, bary

    # -- point maps ----------------------------------------------------------------------

    def to_3d(self, uv: FloatArray) -> tuple[FloatArray, IntArray, FloatArray, BoolArray]:
        """3D surface points of UV points.

        Returns
        -------
        P : (m, 3) float64, mm; NaN outside the domain.
        face : (m,) int64, -1 outside.
        bary : (m, 3) float64; NaN outside.
        inside : (m,) bool
        """
        face, bary = self.locate(uv)
        return self.point_at(face, bary), face, bary, face >= 0

    def point_at(self, face: IntArray, bary: FloatArray) -> FloatArray:
        """3D point of (face, bary), (m, 3) float64; NaN where ``face == -1``."""
        return self._interp(self.V, face, bary)

    def to_uv(self, face: IntArray, bary: FloatArray) -> FloatArray:
        """UV point of (face, bary), (m, 2) float64; NaN where ``face == -1``."""
        return self._interp(self.UV, face, bary)

    def normals_at(self, face: IntArray, bary: FloatArray) -> FloatArray:
        """Interpolated unit vertex normal at (face, bary), (m, 3); NaN where ``face == -1``."""
        n = self._interp(self.N, face, bary)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def _interp(self, X: FloatArray, face: IntArray, bary: FloatArray) -> FloatArray:
        face = np.asarray(face, dtype=np.int64)
        bary = np.asarray(bary, dtype=np.float64)
        inside = face >= 0
        tri = self.F[np.where(inside, face, 0)]
        out = np.einsum("mk,mkd->md", bary, X[tri])
        out[~inside] = np.nan
        return out

    # -- tangent vectors -----------------------------------------------------------------

    @cached_property
    def _jac(self) -> tuple[FloatArray, FloatArray]:
        P = self.V[self.F]
        Q = self.UV[self.F]
        E = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=2)     # (m, 3, 2)
        D = np.stack([Q[:, 1] - Q[:, 0], Q[:, 2] - Q[:, 0]], axis=2)     # (m, 2, 2)
        G = np.einsum("mki,mkj->mij", E, E)                               # E^T E
        Ginv = _inv2(G)
        Dinv = _inv2(D)
        J = np.einsum("mij,mjk,mlk->mil", D, Ginv, E)                     # D (E^T E)^-1 E^T
        Jinv = np.einsum("mij,mjk->mik", E, Dinv)                         # E D^-1
        return J, Jinv

    @property
    def jacobians(self) -> FloatArray:
        """(m, 2, 3) float64: per face, the differential of the map surface -> UV.

        Applied to a 3D vector it returns the UV image of the vector's projection into the
        face plane (the face normal maps to 0). Units: UV units per mm.
        """
        return self._jac[0]

    @property
    def jacobians_inv(self) -> FloatArray:
        """(m, 3, 2) float64: per face, the differential of UV -> surface (mm per UV unit).

        ``jacobians[f] @ jacobians_inv[f] = I_2``; the product the other way round is the
        projector onto the face plane. Zero for faces degenerate in UV.
        """
        return self._jac[1]

    def push_to_uv(self, face: IntArray, vec3: FloatArray) -> FloatArray:
        """UV image of 3D tangent vectors at points of the given faces.

        Parameters
        ----------
        face : (m,) int64, valid face indices.
        vec3 : (m, 3) float64; the part along the face normal is dropped first.

        Returns
        -------
        (m, 2) float64
        """
        face = np.asarray(face, dtype=np.int64)
        return np.einsum("mij,mj->mi", self.jacobians[face], np.asarray(vec3, dtype=np.float64))

    def pull_to_3d(self, face: IntArray, vec2: FloatArray) -> FloatArray:
        """3D tangent vectors (in each face plane) of UV vectors, (m, 3) float64."""
        face = np.asarray(face, dtype=np.int64)
        return np.einsum("mij,mj->mi", self.jacobians_inv[face],
                         np.asarray(vec2, dtype=np.float64))

    # -- boundary ------------------------------------------------------------------------

    @cached_property
    def boundary_loops(self) -> list[IntArray]:
        """Vertex-index loops, outer first (given at construction, or computed from F).

        Computed loops follow the face winding and are sorted by enclosed UV area, largest first.
        """
        if self._loops_given is not None:
            return self._loops_given
        loops = boundary_loops_from_faces(self.F, len(self.V))
        area = [abs(_polygon_area(self.UV[lp])) for lp in loops]  # one entry per loop
        return [loops[i] for i in np.argsort(area)[::-1]]

    @property
    def boundary_uv(self) -> list[FloatArray]:
        """UV polygons of the boundary loops, list of (k, 2) float64, outer loop first."""
        return [self.UV[lp] for lp in self.boundary_loops]

    @cached_property
    def _segments(self) -> tuple[FloatArray, FloatArray, IntArray, IntArray, IntArray]:
        """Boundary segments in UV: start, end, face, and the local corner indices of a, b."""
        n = len(self.V)
        a = np.concatenate(self.boundary_loops)
        b = np.concatenate([np.roll(lp, -1) for lp in self.boundary_loops])
        # Face of each segment: match the undirected edge against the faces' edges.
        fa = self.F.ravel()
        fb = np.roll(self.F, -1, axis=1).ravel()
        key = np.minimum(fa, fb) * n + np.maximum(fa, fb)
        order = np.argsort(key)
        ks = key[order]
        q = np.minimum(a, b) * n + np.maximum(a, b)
        pos = np.clip(np.searchsorted(ks, q), 0, len(ks) - 1)
        found = ks[pos] == q
        slot = order[pos]
        face = np.where(found, slot // 3, -1)
        tri = self.F[np.maximum(face, 0)]
        ia = np.argmax(tri == a[:, None], axis=1)
        ib = np.argmax(tri == b[:, None], axis=1)
        keep = found
        return (self.UV[a][keep], self.UV[b][keep], face[keep], ia[keep], ib[keep])

    def nearest_inside(self, uv: FloatArray, *, k: int = 16
                       ) -> tuple[FloatArray, IntArray, FloatArray]:
        """Nearest domain point of each UV point (the point itself when inside).

        Points outside are projected onto the nearest boundary segment (found among the ``k``
        segments with the nearest midpoints).

        Returns
        -------
        uv_in : (m, 2) float64
        face : (m,) int64, always valid.
        bary : (m, 3) float64
        """
        from scipy.spatial import cKDTree

        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        face, bary = self.locate(uv)
        out = uv.copy()
        miss = np.flatnonzero(face < 0)
        if len(miss) == 0:
            return out, face, bary
        A, B, sf, ia, ib = self._segments
        tree = cKDTree(0.5 * (A + B))
        kk = min(k, len(A))
        _, cand = tree.query(uv[miss], k=kk)
        cand = cand.reshape(len(miss), kk)
        p = uv[miss][:, None, :]
        ab = B[cand] - A[cand]
        t = np.einsum("mkd,mkd->mk", p - A[cand], ab) / np.maximum(
            np.einsum("mkd,mkd->mk", ab, ab), 1e-300)
        t = np.clip(t, 0.0, 1.0)
        proj = A[cand] + t[..., None] * ab
        d2 = np.einsum("mkd,mkd->mk", proj - p, proj - p)
        best = np.argmin(d2, axis=1)
        r = np.arange(len(miss))
        seg = cand[r, best]
        tb = t[r, best]
        out[miss] = proj[r, best]
        face[miss] = sf[seg]
        bb = np.zeros((len(miss), 3))
        bb[r, ia[seg]] = 1.0 - tb
        bb[r, ib[seg]] += tb
        bary[miss] = bb
        return out, face, bary


def _inv2(M: FloatArray) -> FloatArray:
    """Inverses of (m, 2, 2) matrices; zero where singular."""
    det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    ok = np.abs(det) > 1e-300
    idet = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    out = np.empty_like(M)
    out[:, 0, 0] = M[:, 1, 1] * idet
    out[:, 1, 1] = M[:, 0, 0] * idet
    out[:, 0, 1] = -M[:, 0, 1] * idet
    out[:, 1, 0] = -M[:, 1, 0] * idet
    return out


def _polygon_area(P: FloatArray) -> float:
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def vertex_normals(V: FloatArray, F: IntArray) -> FloatArray:
    """Area-weighted unit vertex normals from the winding, (n, 3) float64.

    Vertices without faces get (0, 0, 1).
    """
    P = V[F]
    fn = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])      # 2 * area * unit normal
    idx = F.ravel()
    N = np.column_stack([np.bincount(idx, weights=np.repeat(fn[:, d], 3), minlength=len(V))
                         for d in range(3)])
    ln = np.linalg.norm(N, axis=1)
    N[ln == 0] = (0.0, 0.0, 1.0)
    ln[ln == 0] = 1.0
    return N / ln[:, None]


# ----------------------------------------------------------------------------- numba kernels
# Plain Python here; compiled on first use by _numba_kernels (numba is imported lazily).


def _grid_fill_py(i0, i1, degenerate, nx, ny):  # pragma: no cover - compiled by numba
    m = i0.shape[0]
    counts = np.zeros(nx * ny + 1, dtype=np.int64)
    for f in range(m):
        if degenerate[f]:
            continue
        for cy in range(i0[f, 1], i1[f, 1] + 1):
            for cx in range(i0[f, 0], i1[f, 0] + 1):
                counts[cy * nx + cx + 1] += 1
    for c in range(nx * ny):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    faces = np.empty(counts[-1], dtype=np.int32)
    for f in range(m):
        if degenerate[f]:
            continue
        for cy in range(i0[f, 1], i1[f, 1] + 1):
            for cx in range(i0[f, 0], i1[f, 0] + 1):
                c = cy * nx + cx
                faces[fill[c]] = f
                fill[c] += 1
    return counts, faces


def _locate_py(p, lo, h, nx, ny, cell_start, cell_faces, coef, tol, face_out, bary_out):
    # pragma: no cover - compiled by numba
    for i in _prange(p.shape[0]):
        gx = np.floor((p[i, 0] - lo[0]) / h[0])
        gy = np.floor((p[i, 1] - lo[1]) / h[1])
        if not (np.isfinite(gx) and np.isfinite(gy)):
            continue
        # Points a hair beyond the grid's outer edges belong to the edge cells.
        if gx == nx and p[i, 0] - lo[0] <= h[0] * (nx + 1e-9):
            gx = nx - 1
        if gy == ny and p[i, 1] - lo[1] <= h[1] * (ny + 1e-9):
            gy = ny - 1
        if gx == -1 and p[i, 0] - lo[0] >= -h[0] * 1e-9:
            gx = 0
        if gy == -1 and p[i, 1] - lo[1] >= -h[1] * 1e-9:
            gy = 0
        if gx < 0 or gy < 0 or gx >= nx or gy >= ny:
            continue
        c = int(gy) * nx + int(gx)
        best = -np.inf
        bf = -1
        b0 = b1 = b2 = 0.0
        for t in range(cell_start[c], cell_start[c + 1]):
            f = cell_faces[t]
            rx = p[i, 0] - coef[f, 0]
            ry = p[i, 1] - coef[f, 1]
            l1 = coef[f, 2] * rx + coef[f, 3] * ry
            l2 = coef[f, 4] * rx + coef[f, 5] * ry
            l0 = 1.0 - l1 - l2
            sc = min(l0, l1, l2)
            if sc > best:
                best = sc
                bf = f
                b0, b1, b2 = l0, l1, l2
                if sc >= 0.0:
                    break
        if bf >= 0 and best >= -tol:
            face_out[i] = bf
            bary_out[i, 0] = b0
            bary_out[i, 1] = b1
            bary_out[i, 2] = b2


_prange = range


def _numba_kernels():
    """(grid_fill, locate) compiled with numba, or None when numba is not importable."""
    return _jit.compiled(globals(), ("_grid_fill_py", "_locate_py"), parallel=("_locate_py",),
                         prange="_prange")


# ----------------------------------------------------------------------------- compiled
# Assembly of the cotangent Dirichlet system and the corner-angle distortion in one pass over
# the faces each (numba, cached on disk); used from _NUMBA_MIN faces. Same arithmetic as
# cotan_laplacian / _dirichlet_system and corner_angles.

_NUMBA_MIN = _jit.NUMBA_MIN


def _cotan_system_py(V, F, slot, nfree, vals):  # pragma: no cover - compiled by numba
    m = F.shape[0]
    d = vals.shape[1]
    w = np.empty((m, 3))
    for f in range(m):
        i0, i1, i2 = F[f, 0], F[f, 1], F[f, 2]
        e0x, e0y, e0z = V[i2, 0] - V[i1, 0], V[i2, 1] - V[i1, 1], V[i2, 2] - V[i1, 2]
        e1x, e1y, e1z = V[i0, 0] - V[i2, 0], V[i0, 1] - V[i2, 1], V[i0, 2] - V[i2, 2]
        e2x, e2y, e2z = V[i1, 0] - V[i0, 0], V[i1, 1] - V[i0, 1], V[i1, 2] - V[i0, 2]
        l0 = e0x * e0x + e0y * e0y + e0z * e0z
        l1 = e1x * e1x + e1y * e1y + e1z * e1z
        l2 = e2x * e2x + e2y * e2y + e2z * e2z
        cx = e1y * e2z - e1z * e2y
        cy = e1z * e2x - e1x * e2z
        cz = e1x * e2y - e1y * e2x
        twice_area = np.sqrt(cx * cx + cy * cy + cz * cz)
        floor = 1e-10 * np.sqrt(max(max(l0 * l1, l1 * l2), l2 * l0)) + 1e-300
        inv = 0.5 / max(twice_area, floor)
        w[f, 0] = -(e1x * e2x + e1y * e2y + e1z * e2z) * inv
        w[f, 1] = -(e2x * e0x + e2y * e0y + e2z * e0z) * inv
        w[f, 2] = -(e0x * e1x + e0y * e1y + e0z * e1z) * inv
    # Entries per free row (duplicates included), the diagonal and the boundary terms.
    cnt = np.zeros(nfree, dtype=np.int64)
    diag = np.zeros(nfree)
    rhs = np.zeros((nfree, d))
    for f in range(m):
        for c in range(3):
            a, b = F[f, (c + 1) % 3], F[f, (c + 2) % 3]
            for t in range(2):
                r, q = (a, b) if t == 0 else (b, a)
                sr = slot[r]
                if sr < 0:
                    continue
                diag[sr] += w[f, c]
                if slot[q] >= 0:
                    cnt[sr] += 1
                else:
                    for k in range(d):
                        rhs[sr, k] += w[f, c] * vals[q, k]
    start = np.empty(nfree + 1, dtype=np.int64)
    start[0] = 0
    for r in range(nfree):
        start[r + 1] = start[r] + cnt[r] + 1
    cols = np.empty(start[nfree], dtype=np.int64)
    data = np.empty(start[nfree])
    fill = np.zeros(nfree, dtype=np.int64)
    for f in range(m):
        for c in range(3):
            a, b = F[f, (c + 1) % 3], F[f, (c + 2) % 3]
            for t in range(2):
                r, q = (a, b) if t == 0 else (b, a)
                sr, sq = slot[r], slot[q]
                if sr < 0 or sq < 0:
                    continue
                fill[sr] += 1
                pos = start[sr] + fill[sr]
                cols[pos] = sq
                data[pos] = -w[f, c]
    # Each row: the diagonal, then a stable insertion sort by column and the duplicates summed.
    out_cnt = np.zeros(nfree, dtype=np.int64)
    for r in range(nfree):
        lo, hi = start[r], start[r + 1]
        cols[lo] = r
        data[lo] = diag[r]
        for p in range(lo + 1, hi):
            cp, vp = cols[p], data[p]
            j = p - 1
            while j >= lo and cols[j] > cp:
                cols[j + 1] = cols[j]
                data[j + 1] = data[j]
                j -= 1
            cols[j + 1] = cp
            data[j + 1] = vp
        k = lo
        for p in range(lo + 1, hi):
            if cols[p] == cols[k]:
                data[k] += data[p]
            else:
                k += 1
                cols[k] = cols[p]
                data[k] = data[p]
        out_cnt[r] = k - lo + 1
    indptr = np.empty(nfree + 1, dtype=np.int32)
    indptr[0] = 0
    for r in range(nfree):
        indptr[r + 1] = indptr[r] + out_cnt[r]
    indices = np.empty(indptr[nfree], dtype=np.int32)
    values = np.empty(indptr[nfree])
    for r in range(nfree):
        for p in range(out_cnt[r]):
            indices[indptr[r] + p] = cols[start[r] + p]
            values[indptr[r] + p] = data[start[r] + p]
    return indptr, indices, values, rhs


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


def _flat_kernels():
    """(cotan_system, angle_diff) compiled with numba, or None when numba is not importable."""
    return _jit.compiled(globals(), ("_cotan_system_py", "_angle_diff_py"),
                         helpers={"_angle_jit": "_angle"})
