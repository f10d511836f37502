"""Discrete Laplacians of a triangle mesh and the Dirichlet system of the flattening stage.

The cotangent Laplacian (the P1 stiffness matrix, symmetric) and the mean-value Laplacian
(positive weights, not symmetric) of :func:`ofdpath.surface.harmonic.harmonic`; the corner
angles they are built from; and :func:`cotan_system`, the interior block of the cotangent
Laplacian and its boundary terms, assembled directly (compiled) on large meshes.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ofdpath import _jit
from ofdpath._types import FloatArray, IntArray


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



def dirichlet_system(L: sp.csr_matrix, fixed: IntArray, fixed_uv: FloatArray,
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
    From ``_jit.NUMBA_MIN`` faces they are assembled directly, face by face (compiled), without the
    full matrix or the sparse slicing, which took most of the flattening time apart from the
    solve at a million faces.
    """
    kern = _kernels() if len(F) >= _jit.NUMBA_MIN else None
    if kern is None:
        return dirichlet_system(cotan_laplacian(V, F), fixed, fixed_uv, free)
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


# ----------------------------------------------------------------------------- compiled
# Assembly of the cotangent Dirichlet system in one pass over the faces (numba, cached on
# disk); used from _jit.NUMBA_MIN faces. Same arithmetic as cotan_laplacian / dirichlet_system.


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


def _kernels():
    """(cotan_system,) compiled with numba, or None when numba is not importable."""
    return _jit.compiled(globals(), ("_cotan_system_py",))
