"""Geometry helpers shared by every stage: unit vectors and per-face quantities.

One source for each fact: a stage that needs a unit vector or a face gradient imports it from
here rather than keeping its own copy.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ofdpath._types import FloatArray, IntArray

__all__ = ["unit", "face_gradients", "vertex_normals", "boundary_edges",
           "boundary_loops_from_faces"]


def unit(v: FloatArray, axis: int = -1) -> FloatArray:
    """``v`` scaled to unit length along ``axis``; zero vectors stay zero.

    Parameters
    ----------
    v : (..., 3) float
    axis : the axis holding the components.

    Examples
    --------
    >>> unit(np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])).tolist()
    [[0.6, 0.8, 0.0], [0.0, 0.0, 0.0]]
    """
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def face_gradients(V: FloatArray, F: IntArray, phi: FloatArray) -> FloatArray:
    """Surface gradient of the piecewise-linear ``phi (n,)`` on each face.

    Parameters
    ----------
    V : (n, 3) float, mm
    F : (m, 3) int
    phi : (n,) float, any unit

    Returns
    -------
    (m, 3) float, units of phi per mm (zero on degenerate faces).
    """
    P = V[F]
    E = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=2)          # (m, 3, 2)
    df = np.stack([phi[F[:, 1]] - phi[F[:, 0]], phi[F[:, 2]] - phi[F[:, 0]]], axis=1)
    G = np.einsum("mki,mkj->mij", E, E)
    det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] * G[:, 1, 0]
    det = np.where(np.abs(det) > 1e-300, det, np.inf)
    Ginv = np.stack([np.stack([G[:, 1, 1], -G[:, 0, 1]], -1),
                     np.stack([-G[:, 1, 0], G[:, 0, 0]], -1)], 1) / det[:, None, None]
    return np.einsum("mki,mij,mj->mk", E, Ginv, df)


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

