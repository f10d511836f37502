"""Per-vertex principal curvatures and directions of a triangle mesh (paper §2.1, ref. [18]).

The method is tensor averaging in the manner of Rusinkiewicz (2004): on each face the
second fundamental form is fitted by least squares to the change of the vertex normals
along the three edges; each face tensor is then rotated into the tangent frame of each of its
corners and averaged there with mixed Voronoi area weights.

That fit differentiates the vertex normals, so it is only as good as they are: area-weighted
normals bias it by several percent on irregular meshes. The normals are therefore Max-weighted
and then refined by a least-squares quadric over each 1-ring (:func:`fitted_normals`), which
makes the result exact to rounding on spheres and cylinders and second-order accurate on
freeform surfaces, whatever the triangulation. An optional area-weighted 1-ring smoothing of
the tensors (``smooth=``) helps on noisy (scanned) meshes.

Everything is vectorised over faces, corners and half-edges (``np.bincount`` scatters, batched
5x5 solves); no Python loop per vertex or face.

Sign convention (the paper's): with the normal pointing toward the tool, a surface that is
concave seen from the tool (the inside of a bowl) has positive curvature, a convex one (the
outside of a sphere) negative. Formally kappa_n(t) = N . c''(s) along a unit-speed surface
curve with tangent t, i.e. the curvature tensor is minus the differential of the normal.

Curvatures are in 1/mm when ``V`` is in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ofdpath import _jit
from ofdpath._types import FloatArray, IntArray
from ofdpath.errors import MeshError
from ofdpath.geom import TINY, cross3, dot3, tangent_frame, unit, unit3, vertex_normals3

__all__ = [
    "Curvature",
    "fitted_normals",
    "principal_curvature",
    "normal_curvature",
    "shape_tensor",
    "interpolate",
]


@dataclass(frozen=True)
class Curvature:
    """Principal curvatures and directions per vertex.

    Attributes
    ----------
    k1, k2 : (n,) float64
        Principal curvatures in 1/mm, ``k1 >= k2``; positive = concave seen from the tool.
    d1, d2 : (n, 3) float64
        Unit principal directions of ``k1`` and ``k2`` in the tangent plane;
        ``d1 . d2 = 0``, both orthogonal to ``normal`` and ``d2 = normal x d1``.
    normal : (n, 3) float64
        Unit vertex normals (toward the tool) the curvatures were measured with.
    """

    k1: FloatArray
    k2: FloatArray
    d1: FloatArray
    d2: FloatArray
    normal: FloatArray


# Internally vectors are stored component-major, (3, k) (see ofdpath.geom): every operation
# below is then a contiguous elementwise pass, several times faster than (k, 3) rows at a
# million faces.


def _rotate3(x, a, b):
    """Apply to ``x`` the smallest rotation taking unit ``a`` onto unit ``b`` (Rodrigues).

    All (3, k); assumes a . b > -1 (normals on the same side).
    """
    k = cross3(a, b)
    c = dot3(a, b)
    s = dot3(k, x) / np.maximum(1.0 + c, 1e-12)
    return c * x + cross3(k, x) + s * k


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.einsum("ij,ij->i", a, b)


def _check_mesh(V, F) -> tuple[FloatArray, IntArray]:
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"vertices V: expected shape (n, 3), got {V.shape}")
    if not np.all(np.isfinite(V)):
        raise MeshError("vertices V: contain NaN or Inf coordinates")
    if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] == 0:
        raise MeshError(f"faces F: expected shape (m, 3) with m > 0, got {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        raise MeshError(f"faces F: expected integer indices, got dtype {F.dtype}")
    F = F.astype(np.int64, copy=False)
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(f"faces F: indices outside [0, {len(V) - 1}]")
    return V, F


class _Faces:
    """Per-face geometry shared by the steps (component-major)."""

    def __init__(self, Vt, F):
        self.F = F
        self.cols = (np.ascontiguousarray(F[:, 0]), np.ascontiguousarray(F[:, 1]),
                     np.ascontiguousarray(F[:, 2]))
        p0, p1, p2 = (Vt[:, c] for c in self.cols)
        # e_i is the edge opposite corner i.
        self.e = (p2 - p1, p0 - p2, p1 - p0)
        self.l2 = tuple(dot3(e, e) for e in self.e)
        fn = cross3(self.e[2], -self.e[1])  # |fn| = 2 * area, right-hand winding
        self.dbl_area = np.sqrt(dot3(fn, fn))
        self.fn_raw = fn
        # Zero-area faces (collapsed or collinear corners) get no weight anywhere.
        self.degenerate = self.dbl_area <= 1e-12 * (self.l2[0] + self.l2[1] + self.l2[2])


def _fitted_normals3(Vt, fc: _Faces, N0):
    """Refine unit normals N0 (3, n) by quadric fits; see :func:`fitted_normals`."""
    n = Vt.shape[1]
    F = fc.F
    u0, v0 = tangent_frame(N0)
    # Neighbour rows from the outgoing half-edges a -> b of every face: with a consistent
    # winding each interior neighbour appears exactly once (no edge table needed).
    # Half-edge 0 -> 1 is e2, 1 -> 2 is e0, 2 -> 0 is e1.
    c0, c1, c2 = fc.cols
    pairs = [(c0, c1), (c1, c2), (c2, c0)]
    local = [fc.e[2], fc.e[0], fc.e[1]]
    lens = [fc.l2[2], fc.l2[0], fc.l2[1]]
    cnt = np.bincount(F.ravel(), minlength=n)
    kern = _fit_kernel() if n >= _jit.NUMBA_MIN else None
    if kern is not None:
        sol = np.zeros((5, n))
        h = np.zeros(n)
        kern(np.ascontiguousarray(F), Vt, N0, u0, v0, cnt, h, sol)
        ok = cnt >= 5
    else:
        h, sol, ok = _fit_numpy(n, pairs, local, lens, cnt, u0, v0, N0)
    ok &= sol[0] ** 2 + sol[1] ** 2 < 0.25  # tilt < ~27 deg, else distrust the fit
    N = np.where(ok, unit3(N0 - sol[0] * u0 - sol[1] * v0), N0)
    few = ~ok & (cnt > 0)
    if few.any():
        N = _borrow_normals(Vt, F, N0, u0, v0, h, sol, ok, few, N)
    return N


def _fit_numpy(n, pairs, local, lens, cnt, u0, v0, N0):
    """Quadric fits of every 1-ring with numpy: ``(h, sol (5, n), ok)``."""
    h = np.zeros(n)
    for (i, _), l2 in zip(pairs, lens):  # three half-edges per face
        h += np.bincount(i, weights=np.sqrt(l2), minlength=n)
    # Scale by the mean neighbour distance so the normal equations are O(1) everywhere.
    h = np.where(cnt > 0, h / np.maximum(cnt, 1), 1.0)
    h = np.where(h > 0, h, 1.0)
    inv_h = 1.0 / h
    # Moments of z = g1 x + g2 y + a x^2 + b x y + c y^2: 12 monomials of (x, y) up to order
    # 4 and 5 right-hand sides, accumulated per vertex.
    mom = np.zeros((17, n))
    for (i, j), d in zip(pairs, local):
        s = inv_h[i]
        x = dot3(d, u0[:, i]) * s
        y = dot3(d, v0[:, i]) * s
        z = dot3(d, N0[:, i]) * s
        x2, xy, y2 = x * x, x * y, y * y
        x3, y3 = x2 * x, y2 * y
        terms = (x2, xy, y2, x3, x2 * y, x * y2, y3, x2 * x2, x3 * y, x2 * y2, x * y3,
                 y2 * y2, x * z, y * z, x2 * z, xy * z, y2 * z)
        for k, t in enumerate(terms):  # 17 sums, not a loop over elements
            mom[k] += np.bincount(i, weights=t, minlength=n)
    (sxx, sxy, syy, sx3, sx2y, sxy2, sy3, sx4, sx3y, sx2y2, sxy3, sy4,
     rx, ry, rx2, rxy, ry2) = mom
    M = np.empty((n, 5, 5))
    rows = ((sxx, sxy, sx3, sx2y, sxy2),
            (sxy, syy, sx2y, sxy2, sy3),
            (sx3, sx2y, sx4, sx3y, sx2y2),
            (sx2y, sxy2, sx3y, sx2y2, sxy3),
            (sxy2, sy3, sx2y2, sxy3, sy4))
    for p_, row in enumerate(rows):
        for q_, val in enumerate(row):
            M[:, p_, q_] = val
    r = np.stack([rx, ry, rx2, rxy, ry2], axis=1)
    ok = cnt >= 5
    sol = np.zeros((5, n))  # g1 g2 a b c per vertex
    # A tiny ridge keeps nearly collinear neighbourhoods solvable (M is O(1) by the scaling).
    sol[:, ok] = np.linalg.solve(M[ok] + 1e-9 * np.eye(5), r[ok, :, None])[:, :, 0].T
    return h, sol, ok


def _borrow_normals(Vt, F, N0, u0, v0, h, sol, ok, few, N):
    """Normals of vertices with too few neighbours (valence-4 vertices of grids, boundary
    corners) from the quadrics fitted at their well-fitted neighbours, averaged."""
    n = Vt.shape[1]
    kern = _borrow_kernel() if n >= _jit.NUMBA_MIN else None
    if kern is not None:
        acc = np.zeros((3, n))
        kern(np.ascontiguousarray(F), Vt, N0, u0, v0, h, np.ascontiguousarray(sol), ok, few, acc)
        got = few & (dot3(acc, acc) > 0)
        return np.where(got, unit3(acc), N)
    # Outgoing half-edges i -> j: each interior neighbour once.
    i = F.ravel()
    j = F[:, [1, 2, 0]].ravel()
    sel = few[i] & ok[j]
    i, j = i[sel], j[sel]
    uj, vj = u0[:, j], v0[:, j]
    d = (Vt[:, i] - Vt[:, j]) / h[j]
    x, y = dot3(d, uj), dot3(d, vj)
    g1, g2, qa, qb, qc = sol[:, j]
    gx = g1 + 2.0 * qa * x + qb * y
    gy = g2 + qb * x + 2.0 * qc * y
    nk = unit3(N0[:, j] - gx * uj - gy * vj)
    acc = np.stack([np.bincount(i, weights=nk[c], minlength=n) for c in range(3)])
    got = few & (dot3(acc, acc) > 0)
    return np.where(got, unit3(acc), N)


def fitted_normals(V: FloatArray, F: IntArray, N0: FloatArray) -> FloatArray:
    """Vertex normals refined by a least-squares quadric over each vertex's neighbourhood.

    In the frame of the initial normal ``N0`` the 1-ring is fitted with
    ``z = d x + e y + a x^2 + b x y + c y^2``; the tilt (d, e) corrects the normal. Vertices
    with fewer than five neighbours (valence-4 vertices of grids, boundary corners) take the
    mean of the normals that their well-fitted neighbours' quadrics give at their position;
    failing that they keep ``N0``. The curvature fit differentiates the normals, so this
    makes it nearly independent of the triangulation. The 1-ring is read from the outgoing
    half-edges, so the faces should be consistently wound.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    N0 : (n, 3) float64, unit initial normals (their side is kept).

    Returns
    -------
    N : (n, 3) float64, unit.
    """
    V, F = _check_mesh(V, F)
    N0 = np.asarray(N0, dtype=np.float64)
    if N0.shape != V.shape:
        raise MeshError(f"normals N0: expected shape {V.shape}, got {N0.shape}")
    Vt = np.ascontiguousarray(V.T)
    return _fitted_normals3(Vt, _Faces(Vt, F), unit3(np.ascontiguousarray(N0.T))).T.copy()


def _corner_areas(fc: _Faces):
    """Mixed Voronoi areas (Meyer et al.) of the three corners of each face, 3 x (m,)."""
    e0, e1, e2 = fc.e
    l0, l1, l2 = fc.l2
    den = np.where(fc.degenerate, 1.0, fc.dbl_area)
    # cot of the angle at corner i from the two edges leaving it.
    cot0 = -dot3(e1, e2) / den
    cot1 = -dot3(e2, e0) / den
    cot2 = -dot3(e0, e1) / den
    A = np.stack([(l1 * cot1 + l2 * cot2) / 8.0,
                  (l2 * cot2 + l0 * cot0) / 8.0,
                  (l0 * cot0 + l1 * cot1) / 8.0])
    obtuse = np.stack([cot0, cot1, cot2]) < 0.0
    any_obtuse = obtuse.any(axis=0)
    quarter = 0.125 * fc.dbl_area[any_obtuse]
    A[:, any_obtuse] = np.where(obtuse[:, any_obtuse], 2.0 * quarter, quarter)
    A[:, fc.degenerate] = 0.0
    return A


def principal_curvature(V: FloatArray, F: IntArray, N: FloatArray | None = None, *,
                        smooth: int = 0, trust_normals: bool = False) -> Curvature:
    """Principal curvatures and directions at every vertex.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions, mm.
    F : (m, 3) int64
        Triangles (indices into ``V``).
    N : (n, 3) float64, optional
        Vertex normals oriented toward the tool. By default they only decide the side: the
        fit uses its own normals (Max-weighted, refined by :func:`fitted_normals`), flipped
        per vertex to agree with ``N``, because the estimate is only as good as the normals
        (area-weighted normals cost several percent on irregular meshes). If None, the face
        winding decides the side.
    smooth : int, keyword-only
        Number of 1-ring averaging passes applied to the curvature tensors (area weighted),
        for noisy meshes. 0 (default) keeps the raw estimate.
    trust_normals : bool, keyword-only
        Use ``N`` itself (normalised) as the vertex normals, e.g. exact analytic normals.

    Returns
    -------
    Curvature
        ``k1 >= k2 (n,)`` in 1/mm, unit directions ``d1, d2 (n, 3)``, ``normal (n, 3)``.
        Boundary vertices get values from their incident faces only (less accurate).
        Vertices in no face get zero curvature.

    Raises
    ------
    MeshError
        If the arrays have the wrong shapes, non-finite values or out-of-range indices.

    Examples
    --------
    >>> from ofdpath.surface.builtin import sphere_cap
    >>> V, F = sphere_cap(radius=20.0)
    >>> c = principal_curvature(V, F)
    >>> bool(abs(c.k1[0] + 0.05) < 1e-4 and abs(c.k2[0] + 0.05) < 1e-4)
    True
    """
    V, F = _check_mesh(V, F)
    if not isinstance(smooth, (int, np.integer)) or smooth < 0:
        raise MeshError(f"smooth: expected a non-negative integer, got {smooth!r}")
    n = len(V)
    Vt = np.ascontiguousarray(V.T)
    fc = _Faces(Vt, F)
    if N is not None:
        N = np.asarray(N, dtype=np.float64)
        if N.shape != V.shape:
            raise MeshError(f"normals N: expected shape {V.shape}, got {N.shape}")
        if not np.all(np.isfinite(N)):
            raise MeshError("normals N: contain NaN or Inf")
        Ng = np.ascontiguousarray(N.T)
    if N is not None and trust_normals:
        Nt = unit3(Ng)
    else:
        Nt = _fitted_normals3(Vt, fc, vertex_normals3(fc.cols, fc.fn_raw, n, l2=fc.l2))
        if N is not None:
            Nt = np.where(dot3(Nt, Ng) < 0.0, -Nt, Nt)

    up, vp = tangent_frame(Nt)
    kern = _tensor_kernel() if n >= _jit.NUMBA_MIN else None
    if kern is not None:
        wsum, E, Fm, G = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        kern(np.ascontiguousarray(F), Vt, Nt, up, vp, wsum, E, Fm, G)
    else:
        wsum, E, Fm, G = _tensors_numpy(fc, Nt, up, vp, n)
    inv = 1.0 / np.maximum(wsum, TINY)
    E *= inv
    Fm *= inv
    G *= inv

    if smooth:
        E, Fm, G = _smooth_tensors(F, up, vp, wsum, E, Fm, G, smooth)

    return _eigen(E, Fm, G, up, vp, Nt)


def _tensors_numpy(fc: _Faces, Nt, up, vp, n):
    """Corner-area weighted sums of the face tensors in each vertex frame (up, vp):
    ``(wsum, E, F, G)``, each (n,)."""
    c0, c1, c2 = fc.cols
    n0, n1, n2 = Nt[:, c0], Nt[:, c1], Nt[:, c2]
    fn = fc.fn_raw / np.maximum(fc.dbl_area, TINY)
    # The face plane only serves as a frame: orient it with the vertex normals.
    fn = np.where(dot3(fn, n0 + n1 + n2) < 0.0, -fn, fn)

    # Face frame (fu, fv, fn) and the least-squares second fundamental form [[a, b], [b, c]]
    # from dN = M dp along the three edges; the curvature tensor is -M.
    e0, e1, e2 = fc.e
    fu = unit3(e0)
    fv = cross3(fn, fu)
    m00 = m01 = m11 = m12 = m22 = r0 = r1 = r2 = 0.0
    for e, dn in ((e0, n2 - n1), (e1, n0 - n2), (e2, n1 - n0)):  # three edges per face
        x, y = dot3(e, fu), dot3(e, fv)
        da, db = dot3(dn, fu), dot3(dn, fv)
        xx, xy, yy = x * x, x * y, y * y
        m00 = m00 + xx
        m01 = m01 + xy
        m11 = m11 + xx + yy
        m22 = m22 + yy
        r0 = r0 + x * da
        r1 = r1 + y * da + x * db
        r2 = r2 + y * db
    m12 = m01
    a, b, c = _solve_sym3(m00, m01, 0.0, m11, m12, m22, r0, r1, r2)
    a, b, c = (np.where(fc.degenerate, 0.0, -q) for q in (a, b, c))

    # Rotate each face frame into its corners' tangent planes and read the tensor in the
    # vertex frame (up, vp): with fu' the rotated fu, up = cos(phi) fu' - sin(phi) fv'.
    W = _corner_areas(fc)
    wsum = np.zeros(n)
    E = np.zeros(n)
    Fm = np.zeros(n)
    G = np.zeros(n)
    for j, cj in enumerate(fc.cols):  # three corners per face
        fur = _rotate3(fu, fn, Nt[:, cj])
        cs = dot3(up[:, cj], fur)
        sn = dot3(vp[:, cj], fur)
        # up = (cs, -sn), vp = (sn, cs) in the rotated face frame.
        te = cs * (a * cs - b * sn) - sn * (b * cs - c * sn)
        tf = sn * (a * cs - b * sn) + cs * (b * cs - c * sn)
        tg = sn * (a * sn + b * cs) + cs * (b * sn + c * cs)
        w = W[j]
        wsum += np.bincount(cj, weights=w, minlength=n)
        E += np.bincount(cj, weights=w * te, minlength=n)
        Fm += np.bincount(cj, weights=w * tf, minlength=n)
        G += np.bincount(cj, weights=w * tg, minlength=n)
    return wsum, E, Fm, G


def _cofactor_solve(m00, m01, m02, m11, m12, m22, r0, r1, r2):
    """``det * x`` and ``det`` of the symmetric 3x3 system M x = r, by cofactors.

    Plain arithmetic, so it serves arrays (numpy path) and scalars (the compiled kernel).
    """
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    return (c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2,
            c02 * r0 + c12 * r1 + c22 * r2, det)


def _solve_sym3(m00, m01, m02, m11, m12, m22, r0, r1, r2):
    """Solve symmetric 3x3 systems by cofactors, elementwise over arrays."""
    n0, n1, n2, det = _cofactor_solve(m00, m01, m02, m11, m12, m22, r0, r1, r2)
    # Degenerate (zero-area) faces get a zero tensor; their corner weight is zero anyway.
    scale = np.maximum(np.maximum(m00, m11), np.maximum(m22, TINY)) ** 3
    ok = np.abs(det) > 1e-14 * scale
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    return n0 * inv, n1 * inv, n2 * inv


def _smooth_tensors(F, up, vp, wsum, E, Fm, G, passes):
    """Area-weighted averaging of the tensors over each vertex and its 1-ring.

    The tensors are averaged as 3x3 matrices in space and projected back into each vertex's
    tangent plane: exact in the plane, second order in the normal turn per edge.
    """
    n = up.shape[1]
    rows = np.concatenate([F.ravel(), F[:, [1, 2, 0]].ravel(), np.arange(n)])
    cols = np.concatenate([F[:, [1, 2, 0]].ravel(), F.ravel(), np.arange(n)])
    A = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    A.data[:] = 1.0  # duplicates were summed: back to plain adjacency
    A = A @ sp.diags(wsum)
    A = sp.diags(1.0 / np.maximum(np.asarray(A.sum(axis=1)).ravel(), TINY)) @ A
    for _ in range(passes):  # a few passes, not a loop over elements
        T = (E * up[:, None] * up[None, :]
             + Fm * (up[:, None] * vp[None, :] + vp[:, None] * up[None, :])
             + G * vp[:, None] * vp[None, :]).reshape(9, n)
        T = np.asarray(A @ T.T).T.reshape(3, 3, n)
        Tu = np.einsum("ijn,jn->in", T, up)
        Tv = np.einsum("ijn,jn->in", T, vp)
        E, Fm, G = dot3(up, Tu), 0.5 * (dot3(up, Tv) + dot3(vp, Tu)), dot3(vp, Tv)
    return E, Fm, G


def _eigen(E, Fm, G, up, vp, Nt) -> Curvature:
    """Closed-form eigen-decomposition of the 2x2 tensors [[E, F], [F, G]] in (up, vp)."""
    h = 0.5 * (E + G)
    d = np.hypot(0.5 * (E - G), Fm)
    th = 0.5 * np.arctan2(2.0 * Fm, E - G)
    d1 = unit3(np.cos(th) * up + np.sin(th) * vp)
    d2 = unit3(cross3(Nt, d1))
    d1 = cross3(d2, Nt)  # exactly orthonormal to the normal
    return Curvature(k1=h + d, k2=h - d, d1=d1.T.copy(), d2=d2.T.copy(), normal=Nt.T.copy())


def shape_tensor(curv: Curvature) -> FloatArray:
    """The 3x3 curvature tensor per vertex, ``k1 d1 d1^T + k2 d2 d2^T``.

    Returns
    -------
    T : (n, 3, 3) float64, 1/mm; ``t^T T t`` is the normal curvature for a unit tangent t.
    """
    d1, d2 = curv.d1, curv.d2
    return (curv.k1[:, None, None] * d1[:, :, None] * d1[:, None, :]
            + curv.k2[:, None, None] * d2[:, :, None] * d2[:, None, :])


def normal_curvature(curv: Curvature, t: FloatArray) -> FloatArray:
    """Normal curvature at each vertex in tangent direction ``t`` (Euler's formula).

    Parameters
    ----------
    curv : Curvature
    t : (n, 3) float64
        Directions; projected onto each tangent plane and normalised first.

    Returns
    -------
    kappa : (n,) float64, 1/mm: ``k1 (t.d1)^2 + k2 (t.d2)^2``. NaN where ``t`` is (nearly)
        parallel to the normal.
    """
    t = np.asarray(t, dtype=np.float64)
    if t.shape != curv.d1.shape:
        raise MeshError(f"directions t: expected shape {curv.d1.shape}, got {t.shape}")
    return _euler(curv.k1, curv.k2, curv.d1, curv.d2, curv.normal, t)


def _euler(k1, k2, d1, d2, nrm, t):
    a, b = _dot(t, d1), _dot(t, d2)
    q = a * a + b * b
    tn = np.abs(_dot(t, nrm))
    bad = q <= 1e-24 * np.maximum(tn * tn, TINY)
    q = np.where(bad, 1.0, q)
    return np.where(bad, np.nan, (k1 * a * a + k2 * b * b) / q)


def interpolate(curv: Curvature, F: IntArray, face: IntArray, bary: FloatArray,
                t: FloatArray) -> FloatArray:
    """Normal curvature at points inside faces, in tangent directions ``t``.

    The three corner tensors are blended with the barycentric weights; to evaluate a corner
    tensor, ``t`` is rotated from the point's tangent plane (the blended normal) into that
    corner's tangent plane.

    Parameters
    ----------
    curv : Curvature
        Per-vertex curvature of the mesh with faces ``F``.
    F : (m, 3) int64
    face : (k,) int64
        Face of each point; negative = outside the mesh (gives NaN).
    bary : (k, 3) float64
        Barycentric coordinates of each point in its face.
    t : (k, 3) float64
        Directions (e.g. across a track); projected to the tangent plane and normalised.

    Returns
    -------
    kappa : (k,) float64, 1/mm, sign as :class:`Curvature`.
    """
    F = np.asarray(F, dtype=np.int64)
    face = np.asarray(face, dtype=np.int64).ravel()
    bary = np.asarray(bary, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    k = len(face)
    if bary.shape != (k, 3) or t.shape != (k, 3):
        raise MeshError(f"interpolate: bary and t must be ({k}, 3), "
                        f"got {bary.shape} and {t.shape}")
    if k and face.max() >= len(F):
        raise MeshError(f"interpolate: face index {face.max()} outside the {len(F)} faces")
    out = np.full(k, np.nan)
    ok = face >= 0
    if not ok.any():
        return out
    kern = _interp_kernel() if k >= _jit.NUMBA_MIN else None
    if kern is not None:
        kern(F, np.ascontiguousarray(face), np.ascontiguousarray(bary), np.ascontiguousarray(t),
             _c(curv.normal), _c(curv.k1), _c(curv.k2), _c(curv.d1), _c(curv.d2), out)
        return out
    fi = F[face[ok]]
    b = bary[ok]
    nrm = curv.normal
    n_pt = unit(np.einsum("kj,kjc->kc", b, nrm[fi]))
    tt = t[ok]
    tt = (tt - _dot(tt, n_pt)[:, None] * n_pt).T
    n_pt = n_pt.T
    acc = np.zeros(len(fi))
    for j in range(3):  # three corners
        vj = fi[:, j]
        nj = nrm[vj].T
        tj = _rotate3(tt, n_pt, nj).T
        kj = _euler(curv.k1[vj], curv.k2[vj], curv.d1[vj], curv.d2[vj], nj.T, tj)
        acc += b[:, j] * kj
    out[ok] = acc
    return out


# ----------------------------------------------------------------------------- compiled path
# The same arithmetic as the numpy path of :func:`interpolate`, one pass per point (numba,
# compiled on first use and cached on disk); used from _jit.NUMBA_MIN points, where the numpy
# temporaries dominate (the level-set baselines ask for every face of a 1M-triangle mesh).


def _c(a):
    return np.ascontiguousarray(a, dtype=np.float64)


def _interp_py(F, face, bary, t, nrm, k1, k2, d1, d2, out):  # pragma: no cover - numba
    for i in _prange(face.shape[0]):
        f = face[i]
        if f < 0:
            continue
        b0, b1, b2 = bary[i, 0], bary[i, 1], bary[i, 2]
        v0, v1, v2 = F[f, 0], F[f, 1], F[f, 2]
        nx = b0 * nrm[v0, 0] + b1 * nrm[v1, 0] + b2 * nrm[v2, 0]
        ny = b0 * nrm[v0, 1] + b1 * nrm[v1, 1] + b2 * nrm[v2, 1]
        nz = b0 * nrm[v0, 2] + b1 * nrm[v1, 2] + b2 * nrm[v2, 2]
        ln = max(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-300)
        nx, ny, nz = nx / ln, ny / ln, nz / ln
        tx, ty, tz = t[i, 0], t[i, 1], t[i, 2]
        tn = tx * nx + ty * ny + tz * nz
        tx, ty, tz = tx - tn * nx, ty - tn * ny, tz - tn * nz
        acc = 0.0
        for j in range(3):
            v = F[f, j]
            bj = bary[i, j]
            mx, my, mz = nrm[v, 0], nrm[v, 1], nrm[v, 2]
            # Rotate t from the point's tangent plane into the corner's (Rodrigues).
            ux, uy, uz = _rodrigues_jit(nx, ny, nz, mx, my, mz, tx, ty, tz)
            a = ux * d1[v, 0] + uy * d1[v, 1] + uz * d1[v, 2]
            b = ux * d2[v, 0] + uy * d2[v, 1] + uz * d2[v, 2]
            q = a * a + b * b
            un = abs(ux * mx + uy * my + uz * mz)
            if q <= 1e-24 * max(un * un, 1e-300):
                acc += bj * np.nan
            else:
                acc += bj * ((k1[v] * a * a + k2[v] * b * b) / q)
        out[i] = acc


_prange = range


def _rodrigues(ax, ay, az, bx, by, bz, x, y, z):  # pragma: no cover - compiled by numba
    """(x, y, z) under the smallest rotation taking unit a onto unit b (as :func:`_rotate3`)."""
    kx = ay * bz - az * by
    ky = az * bx - ax * bz
    kz = ax * by - ay * bx
    c = ax * bx + ay * by + az * bz
    s = (kx * x + ky * y + kz * z) / max(1.0 + c, 1e-12)
    return (c * x + (ky * z - kz * y) + s * kx,
            c * y + (kz * x - kx * z) + s * ky,
            c * z + (kx * y - ky * x) + s * kz)


_rodrigues_jit = _rodrigues
_cofactor_jit = _cofactor_solve
_HELPERS = {"_rodrigues_jit": "_rodrigues", "_cofactor_jit": "_cofactor_solve"}


def _compiled(fn, *, parallel: bool = False):
    """``fn`` compiled by numba (:func:`ofdpath._jit.compiled`), or None without numba.

    With ``parallel`` the loops written over ``_prange`` run on every core."""
    k = _jit.compiled(globals(), (fn.__name__,), helpers=_HELPERS,
                      parallel=(fn.__name__,) if parallel else (), prange="_prange")
    return None if k is None else k[0]


def _interp_kernel():
    """The compiled point kernel of :func:`interpolate`, or None without numba."""
    return _compiled(_interp_py, parallel=True)


# The quadric fits of :func:`_fitted_normals3` in one compiled pass (same arithmetic as
# :func:`_fit_numpy`): the 17 moment sums per vertex are scattered from the half-edges in one
# loop and each 5 x 5 system is solved in place by Gaussian elimination with partial pivoting
# (numpy's batched solve and 51 bincounts dominate the curvature stage at a million faces).

def _fit_py(F, Vt, N0, u0, v0, cnt, h, sol):  # pragma: no cover - compiled by numba
    n = Vt.shape[1]
    m = F.shape[0]
    for f in range(m):
        for k in range(3):
            i = F[f, k]
            j = F[f, (k + 1) % 3]
            dx = Vt[0, j] - Vt[0, i]
            dy = Vt[1, j] - Vt[1, i]
            dz = Vt[2, j] - Vt[2, i]
            h[i] += np.sqrt(dx * dx + dy * dy + dz * dz)
    for i in range(n):
        if cnt[i] > 0:
            h[i] = h[i] / cnt[i]
        else:
            h[i] = 1.0
        if not h[i] > 0.0:
            h[i] = 1.0
    mom = np.zeros((n, 17))
    for f in range(m):
        for k in range(3):
            i = F[f, k]
            j = F[f, (k + 1) % 3]
            s = 1.0 / h[i]
            dx = (Vt[0, j] - Vt[0, i]) * s
            dy = (Vt[1, j] - Vt[1, i]) * s
            dz = (Vt[2, j] - Vt[2, i]) * s
            x = dx * u0[0, i] + dy * u0[1, i] + dz * u0[2, i]
            y = dx * v0[0, i] + dy * v0[1, i] + dz * v0[2, i]
            z = dx * N0[0, i] + dy * N0[1, i] + dz * N0[2, i]
            x2 = x * x
            xy = x * y
            y2 = y * y
            x3 = x2 * x
            y3 = y2 * y
            mom[i, 0] += x2
            mom[i, 1] += xy
            mom[i, 2] += y2
            mom[i, 3] += x3
            mom[i, 4] += x2 * y
            mom[i, 5] += x * y2
            mom[i, 6] += y3
            mom[i, 7] += x2 * x2
            mom[i, 8] += x3 * y
            mom[i, 9] += x2 * y2
            mom[i, 10] += x * y3
            mom[i, 11] += y2 * y2
            mom[i, 12] += x * z
            mom[i, 13] += y * z
            mom[i, 14] += x2 * z
            mom[i, 15] += xy * z
            mom[i, 16] += y2 * z
    # Rows of the normal equations as indices into the moments (as _fit_numpy lays them out).
    idx = np.array([[0, 1, 3, 4, 5],
                    [1, 2, 4, 5, 6],
                    [3, 4, 7, 8, 9],
                    [4, 5, 8, 9, 10],
                    [5, 6, 9, 10, 11]])
    A = np.empty((5, 6))
    for i in range(n):
        if cnt[i] < 5:
            continue
        for p in range(5):
            for q in range(5):
                A[p, q] = mom[i, idx[p, q]]
            A[p, p] += 1e-9
            A[p, 5] = mom[i, 12 + p]
        singular = False
        for c in range(5):
            piv = c
            best = abs(A[c, c])
            for r in range(c + 1, 5):
                if abs(A[r, c]) > best:
                    best = abs(A[r, c])
                    piv = r
            if best == 0.0:
                singular = True
                break
            if piv != c:
                for q in range(c, 6):
                    t = A[c, q]
                    A[c, q] = A[piv, q]
                    A[piv, q] = t
            for r in range(c + 1, 5):
                fac = A[r, c] / A[c, c]
                for q in range(c, 6):
                    A[r, q] -= fac * A[c, q]
        if singular:
            continue
        for c in range(4, -1, -1):
            acc = A[c, 5]
            for q in range(c + 1, 5):
                acc -= A[c, q] * sol[q, i]
            sol[c, i] = acc / A[c, c]


def _fit_kernel():
    """The compiled :func:`_fit_py`, or None without numba."""
    return _compiled(_fit_py)


def _borrow_py(F, Vt, N0, u0, v0, h, sol, ok, few, acc):  # pragma: no cover - numba
    """The compiled loop of :func:`_borrow_normals` (same arithmetic as its numpy path)."""
    for f in range(F.shape[0]):
        for k in range(3):
            i = F[f, k]
            j = F[f, (k + 1) % 3]
            if not (few[i] and ok[j]):
                continue
            dx = (Vt[0, i] - Vt[0, j]) / h[j]
            dy = (Vt[1, i] - Vt[1, j]) / h[j]
            dz = (Vt[2, i] - Vt[2, j]) / h[j]
            x = dx * u0[0, j] + dy * u0[1, j] + dz * u0[2, j]
            y = dx * v0[0, j] + dy * v0[1, j] + dz * v0[2, j]
            gx = sol[0, j] + 2.0 * sol[2, j] * x + sol[3, j] * y
            gy = sol[1, j] + sol[3, j] * x + 2.0 * sol[4, j] * y
            nx = N0[0, j] - gx * u0[0, j] - gy * v0[0, j]
            ny = N0[1, j] - gx * u0[1, j] - gy * v0[1, j]
            nz = N0[2, j] - gx * u0[2, j] - gy * v0[2, j]
            ln = max(np.sqrt(nx * nx + ny * ny + nz * nz), TINY)
            acc[0, i] += nx / ln
            acc[1, i] += ny / ln
            acc[2, i] += nz / ln


def _borrow_kernel():
    """The compiled :func:`_borrow_py`, or None without numba."""
    return _compiled(_borrow_py)


# The face tensors of :func:`principal_curvature` in one compiled pass over the faces (same
# arithmetic as :func:`_tensors_numpy` and :func:`_corner_areas`): at a million faces the
# numpy version spends its time on some hundred (3, m) temporaries.

def _tensor_py(F, Vt, Nt, up, vp, wsum, E, Fm, G):  # pragma: no cover - compiled by numba
    p = np.empty((3, 3))
    e = np.empty((3, 3))
    nv = np.empty((3, 3))
    l2 = np.empty(3)
    cot = np.empty(3)
    W = np.empty(3)
    for f in range(F.shape[0]):
        for k in range(3):
            for d in range(3):
                p[k, d] = Vt[d, F[f, k]]
                nv[k, d] = Nt[d, F[f, k]]
        for d in range(3):  # e_i is the edge opposite corner i
            e[0, d] = p[2, d] - p[1, d]
            e[1, d] = p[0, d] - p[2, d]
            e[2, d] = p[1, d] - p[0, d]
        for k in range(3):
            l2[k] = e[k, 0] * e[k, 0] + e[k, 1] * e[k, 1] + e[k, 2] * e[k, 2]
        # fn_raw = e2 x (-e1)
        fx = -(e[2, 1] * e[1, 2] - e[2, 2] * e[1, 1])
        fy = -(e[2, 2] * e[1, 0] - e[2, 0] * e[1, 2])
        fz = -(e[2, 0] * e[1, 1] - e[2, 1] * e[1, 0])
        dbl = np.sqrt(fx * fx + fy * fy + fz * fz)
        degenerate = dbl <= 1e-12 * (l2[0] + l2[1] + l2[2])
        s = max(dbl, TINY)
        fx, fy, fz = fx / s, fy / s, fz / s
        sx = nv[0, 0] + nv[1, 0] + nv[2, 0]
        sy = nv[0, 1] + nv[1, 1] + nv[2, 1]
        sz = nv[0, 2] + nv[1, 2] + nv[2, 2]
        if fx * sx + fy * sy + fz * sz < 0.0:
            fx, fy, fz = -fx, -fy, -fz
        s = max(np.sqrt(l2[0]), TINY)
        ux, uy, uz = e[0, 0] / s, e[0, 1] / s, e[0, 2] / s
        vx = fy * uz - fz * uy
        vy = fz * ux - fx * uz
        vz = fx * uy - fy * ux
        m00 = 0.0
        m01 = 0.0
        m11 = 0.0
        m22 = 0.0
        r0 = 0.0
        r1 = 0.0
        r2 = 0.0
        for k in range(3):  # edge e_k and the normal change along it
            a_, b_ = (k + 1) % 3, (k + 2) % 3   # e0: n2 - n1, e1: n0 - n2, e2: n1 - n0
            dnx = nv[b_, 0] - nv[a_, 0]
            dny = nv[b_, 1] - nv[a_, 1]
            dnz = nv[b_, 2] - nv[a_, 2]
            x = e[k, 0] * ux + e[k, 1] * uy + e[k, 2] * uz
            y = e[k, 0] * vx + e[k, 1] * vy + e[k, 2] * vz
            da = dnx * ux + dny * uy + dnz * uz
            db = dnx * vx + dny * vy + dnz * vz
            xx, xy, yy = x * x, x * y, y * y
            m00 += xx
            m01 += xy
            m11 += xx + yy
            m22 += yy
            r0 += x * da
            r1 += y * da + x * db
            r2 += y * db
        n0, n1, n2, det = _cofactor_jit(m00, m01, 0.0, m11, m01, m22, r0, r1, r2)
        scale = max(max(m00, m11), max(m22, TINY)) ** 3
        if degenerate or not abs(det) > 1e-14 * scale:
            qa = 0.0
            qb = 0.0
            qc = 0.0
        else:
            inv = 1.0 / det
            qa = -(n0 * inv)
            qb = -(n1 * inv)
            qc = -(n2 * inv)
        # Mixed Voronoi areas of the corners (Meyer et al.).
        den = 1.0 if degenerate else dbl
        cot[0] = -(e[1, 0] * e[2, 0] + e[1, 1] * e[2, 1] + e[1, 2] * e[2, 2]) / den
        cot[1] = -(e[2, 0] * e[0, 0] + e[2, 1] * e[0, 1] + e[2, 2] * e[0, 2]) / den
        cot[2] = -(e[0, 0] * e[1, 0] + e[0, 1] * e[1, 1] + e[0, 2] * e[1, 2]) / den
        if degenerate:
            W[0] = 0.0
            W[1] = 0.0
            W[2] = 0.0
        elif cot[0] < 0.0 or cot[1] < 0.0 or cot[2] < 0.0:
            quarter = 0.125 * dbl
            for k in range(3):
                W[k] = 2.0 * quarter if cot[k] < 0.0 else quarter
        else:
            W[0] = (l2[1] * cot[1] + l2[2] * cot[2]) / 8.0
            W[1] = (l2[2] * cot[2] + l2[0] * cot[0]) / 8.0
            W[2] = (l2[0] * cot[0] + l2[1] * cot[1]) / 8.0
        for j in range(3):  # rotate fu into corner j's tangent plane, read the tensor there
            i = F[f, j]
            rx, ry, rz = _rodrigues_jit(fx, fy, fz, nv[j, 0], nv[j, 1], nv[j, 2], ux, uy, uz)
            cs = up[0, i] * rx + up[1, i] * ry + up[2, i] * rz
            sn = vp[0, i] * rx + vp[1, i] * ry + vp[2, i] * rz
            te = cs * (qa * cs - qb * sn) - sn * (qb * cs - qc * sn)
            tf = sn * (qa * cs - qb * sn) + cs * (qb * cs - qc * sn)
            tg = sn * (qa * sn + qb * cs) + cs * (qb * sn + qc * cs)
            w = W[j]
            wsum[i] += w
            E[i] += w * te
            Fm[i] += w * tf
            G[i] += w * tg


def _tensor_kernel():
    """The compiled :func:`_tensor_py`, or None without numba."""
    return _compiled(_tensor_py)
