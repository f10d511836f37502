"""Geometry helpers shared by every stage: unit vectors, face and vertex normals, tangent
frames, boundary edges and loops, face gradients.

One source for each fact: a stage that needs one of these imports it from here rather than
keeping its own copy. Arrays are ``(n, 3)`` rows, except for ``dot3``, ``cross3``, ``unit3``,
``vertex_normals3`` and ``tangent_frame``: those take component-major ``(3, k)`` arrays, whose elementwise passes
are contiguous (several times faster at a million vertices).
"""

from __future__ import annotations

import numpy as np

from ofdpath._types import FloatArray, IntArray
from ofdpath.errors import MeshError
from ofdpath.surface.graph import components

__all__ = ["unit", "dot3", "cross3", "unit3", "tangent_frame", "face_cross", "vertex_normals",
           "vertex_normals3", "vertex_faces", "gradient_operator", "face_gradients", "sharp_corners", "boundary_edges", "edge_loops", "boundary_loops"]

#: Below this a length (or a squared length) counts as zero.
TINY = 1e-300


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


def gradient_operator(V: FloatArray, F: IntArray) -> FloatArray:
    """The part of :func:`face_gradients` that depends only on the mesh, ``(2, 2, 3, m)``
    float: ``[i, j]`` is every face's edge vector ``E_i`` (corner 0 to corner ``i + 1``) times
    entry ``(i, j)`` of the inverse of the edges' Gram matrix ``E^T E`` (zero on degenerate
    faces), component-major. Computed once per mesh
    (:attr:`ofdpath.surface.locate.SurfaceMap.gradient_operator`) and read by every scalar's
    gradient."""
    V = np.asarray(V, dtype=float)
    c0 = V[F[:, 0]].T
    e = (V[F[:, 1]].T - c0, V[F[:, 2]].T - c0)                          # 2 x (3, m)

    def gram(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    g00, g01, g10, g11 = gram(e[0], e[0]), gram(e[0], e[1]), gram(e[1], e[0]), gram(e[1], e[1])
    det = g00 * g11 - g01 * g10
    det = np.where(np.abs(det) > 1e-300, det, np.inf)
    inv = ((g11 / det, -g01 / det), (-g10 / det, g00 / det))
    A = np.empty((2, 2, 3, len(F)))
    for i in range(2):
        for j in range(2):
            np.multiply(e[i], inv[i][j], out=A[i, j])
    return A


def face_gradients(V: FloatArray, F: IntArray, phi: FloatArray,
                   operator: FloatArray | None = None) -> FloatArray:
    """Surface gradient of the piecewise-linear ``phi (n,)`` on each face:
    ``E (E^T E)^-1 (phi_1 - phi_0, phi_2 - phi_0)`` with ``E`` the face's two edge vectors.

    Parameters
    ----------
    V : (n, 3) float, mm
    F : (m, 3) int
    phi : (n,) float, any unit
    operator : :func:`gradient_operator` of ``(V, F)``, optional (computed here when omitted;
        the same numbers either way).

    Returns
    -------
    (m, 3) float, units of phi per mm (zero on degenerate faces).
    """
    A = gradient_operator(V, F) if operator is None else operator
    d0 = phi[F[:, 1]] - phi[F[:, 0]]
    d1 = phi[F[:, 2]] - phi[F[:, 0]]
    # The four terms summed in this order (the order of the einsum this replaced, whose
    # numbers the plans keep).
    g = A[0, 0] * d0
    g += A[0, 1] * d1
    g += A[1, 0] * d0
    g += A[1, 1] * d1
    return np.ascontiguousarray(g.T)


# ----------------------------------------------------------------------------- component-major


def dot3(a: FloatArray, b: FloatArray) -> FloatArray:
    """Dot products of component-major vectors ``a, b (3, k)``: (k,)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross products of component-major vectors ``a, b (3, k)``: (3, k)."""
    return np.stack((a[1] * b[2] - a[2] * b[1],
                     a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]))


def unit3(a: FloatArray) -> FloatArray:
    """Component-major vectors ``a (3, k)`` scaled to unit length (zero vectors stay zero)."""
    return a / np.maximum(np.sqrt(dot3(a, a)), TINY)


def tangent_frame(N: FloatArray) -> tuple[FloatArray, FloatArray]:
    """An orthonormal tangent basis ``(u, v)``, each (3, k), with u x v = N, for unit N (3, k)."""
    # Cross with the coordinate axis least aligned with N.
    ax = np.argmin(np.abs(N), axis=0)
    e = np.zeros_like(N)
    e[ax, np.arange(N.shape[1])] = 1.0
    u = unit3(cross3(e, N))
    return u, cross3(N, u)


# ----------------------------------------------------------------------------- normals


def face_cross(V: FloatArray, F: IntArray) -> FloatArray:
    """Right-hand cross product of each face's edges, twice its area times its unit normal.

    Parameters
    ----------
    V : (n, 3) float, mm
    F : (m, 3) int

    Returns
    -------
    (m, 3) float, mm²: ``(V[F1] - V[F0]) x (V[F2] - V[F0])``.
    """
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def vertex_normals(V: FloatArray, F: IntArray, *, weighting: str = "area",
                   cross: FloatArray | None = None) -> FloatArray:
    """Unit vertex normals from the face winding (right-hand rule).

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    weighting : {"area", "max"}, keyword-only
        ``"area"`` (default): face-area weights. ``"max"``: Max's (1999) weights, the face
        normal over the product of the two corner edges' squared lengths; exact at vertices
        whose 1-ring lies on a sphere.
    cross : (m, 3) float64, optional, keyword-only
        :func:`face_cross` of the mesh when the caller already has it (area weighting).

    Returns
    -------
    N : (n, 3) float64, unit (vertices in no face, or whose faces cancel, get (0, 0, 1)).

    Examples
    --------
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]])
    >>> vertex_normals(V, np.array([[0, 1, 2]])).tolist()
    [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]
    """
    if weighting not in ("max", "area"):
        raise MeshError(f"weighting: expected 'max' or 'area', got {weighting!r}")
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    cols = (np.ascontiguousarray(F[:, 0]), np.ascontiguousarray(F[:, 1]),
            np.ascontiguousarray(F[:, 2]))
    l2 = None
    if cross is None or weighting == "max":
        Vt = np.ascontiguousarray(V.T)
        p0, p1, p2 = (Vt[:, c] for c in cols)
        e = (p2 - p1, p0 - p2, p1 - p0)          # e_i is the edge opposite corner i
        fn = cross3(e[2], -e[1])                 # |fn| = 2 * area
        if weighting == "max":
            l2 = tuple(dot3(x, x) for x in e)
    else:
        fn = np.ascontiguousarray(np.asarray(cross, dtype=np.float64).T)
    return np.ascontiguousarray(vertex_normals3(cols, fn, len(V), l2=l2).T)


def vertex_normals3(cols: tuple[IntArray, IntArray, IntArray], fn: FloatArray, n: int, *,
                    l2: tuple[FloatArray, FloatArray, FloatArray] | None = None) -> FloatArray:
    """The component-major core of :func:`vertex_normals`, for callers that hold the faces so.

    Parameters
    ----------
    cols : three (m,) int64, the vertex at corner 0, 1 and 2 of each face (``F[:, j]``)
    fn : (3, m) float64, the face cross products (:func:`face_cross`, transposed)
    n : number of vertices
    l2 : three (m,) float64, optional, keyword-only
        Squared length of the edge opposite corner 0, 1 and 2: Max's weights. None: area
        weights.

    Returns
    -------
    (3, n) float64 unit normals (vertices in no face, or whose faces cancel, get (0, 0, 1)).
    """
    N = np.zeros((3, n))
    if l2 is not None:
        l0, l1, l2_ = l2
        # The two edges at corner j: squared lengths (l1, l2), (l2, l0), (l0, l1).
        pairs = ((l1, l2_), (l2_, l0), (l0, l1))
    for j in range(3):  # three corners, three coordinates: nine bincounts, no per-face loop
        w = None if l2 is None else 1.0 / np.maximum(pairs[j][0] * pairs[j][1], TINY)
        for k in range(3):
            wk = fn[k] if w is None else fn[k] * w
            N[k] += np.bincount(cols[j], weights=wk, minlength=n)
    lonely = dot3(N, N) <= TINY
    N[:, lonely] = np.array([[0.0], [0.0], [1.0]])
    return unit3(N)


# ----------------------------------------------------------------------------- boundary


def boundary_edges(F: IntArray, n: int | None = None) -> tuple[IntArray, IntArray, IntArray]:
    """Directed boundary edges (used by exactly one face) as the faces wind them.

    Parameters
    ----------
    F : (m, 3) int64
    n : number of vertices (default ``F.max() + 1``)

    Returns
    -------
    a, b : (k,) int64, each edge runs ``a -> b`` along its face's winding
    face : (k,) int64, the face of each edge

    The edges come in the order of their undirected key ``min * n + max``.
    """
    F = np.asarray(F, dtype=np.int64)
    if n is None:
        n = int(F.max()) + 1 if F.size else 0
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


def edge_loops(a: IntArray, b: IntArray) -> list[IntArray]:
    """Split the successor map ``a -> b`` (closed cycles) into ordered loops.

    Parameters
    ----------
    a, b : (k,) int64, edge ``a[i] -> b[i]``; every vertex has one outgoing edge

    Returns
    -------
    list of int64 vertex arrays, each starting at its smallest vertex and following the edges;
    the loops in the order of their smallest vertex.
    """
    if len(a) == 0:
        return []
    verts, inv = np.unique(np.concatenate([a, b]), return_inverse=True)
    k = len(verts)
    ia, ib = inv[: len(a)], inv[len(a):]
    succ = np.arange(k)
    succ[ia] = ib
    ncomp, lab = components(ia, ib, k)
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
    return [verts[order[bounds[c]:bounds[c + 1]]].astype(np.int64) for c in range(ncomp)]


def boundary_loops(F: IntArray, n: int | None = None) -> list[IntArray]:
    """Boundary loops of a consistently wound manifold mesh, each ordered as the faces wind it.

    Parameters
    ----------
    F : (m, 3) int64
    n : number of vertices (default ``F.max() + 1``)

    Returns
    -------
    list of (k,) int64 vertex-index arrays in the order of :func:`edge_loops` (callers sort
    them: ``Mesh`` by length, ``SurfaceMap`` by UV area).
    """
    a, b, _ = boundary_edges(F, n)
    return edge_loops(a, b)


def vertex_faces(F: IntArray, n: int) -> tuple[IntArray, IntArray]:
    """CSR of the faces around each of ``n`` vertices: ``(indptr (n+1,), faces (3m,))`` int64,
    the faces of vertex ``v`` being ``faces[indptr[v]:indptr[v + 1]]`` in increasing order.

    Examples
    --------
    >>> indptr, faces = vertex_faces(np.array([[0, 1, 2], [2, 1, 3]]), 4)
    >>> indptr.tolist(), faces.tolist()
    ([0, 1, 3, 5, 6], [0, 0, 1, 0, 1, 1])
    """
    flat = np.asarray(F).reshape(-1)
    order = np.argsort(flat, kind="stable")
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(flat, minlength=n), out=indptr[1:])
    return indptr, (order // 3).astype(np.int64)


def sharp_corners(P: np.ndarray, *, min_turn_deg: float = 50.0, scale: float = 0.02) -> np.ndarray:
    """Indices of the sharp corners of a closed polyline ``P (k, 3)``.

    The turning angle at each vertex is measured between the chords to the points one
    ``scale`` of the perimeter before and after it, so that mesh noise does not count; each
    run of vertices above ``min_turn_deg`` is one corner (its sharpest vertex).
    """
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    L = s[-1]
    if L <= 0 or len(P) < 8:
        return np.zeros(0, np.int64)
    d = scale * L
    k = len(P)
    si = s[:-1]

    def at(q):
        q = np.mod(q, L)
        j = np.clip(np.searchsorted(s, q, side="right") - 1, 0, k - 1)
        f = ((q - s[j]) / np.maximum(seg[j], 1e-300))[:, None]
        return P[j] * (1 - f) + P[(j + 1) % k] * f

    a = P - at(si - d)
    b = at(si + d) - P
    cosang = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
    turn = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    hot = turn > min_turn_deg
    if hot.all() or not hot.any():
        return np.zeros(0, np.int64)
    # Runs of hot vertices on the closed loop, starting after a cold one.
    start = int(np.flatnonzero(~hot)[0])
    order = (np.arange(k) + start) % k
    h = hot[order]
    run_id = np.cumsum(np.diff(np.concatenate([[0], h.astype(int)])) == 1)
    out = []
    for r in np.unique(run_id[h]):
        idx = order[h & (run_id == r)]
        out.append(idx[np.argmax(turn[idx])])
    return np.asarray(out, np.int64)


def barycentric(P: FloatArray, tri: FloatArray) -> FloatArray:
    """Barycentric coordinates (k, 3) of points ``P (k, 3)`` in triangles ``tri (k, 3, 3)``
    (of their projection on the triangle's plane), clipped into the triangle."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, P - a
    d00 = np.sum(v0 * v0, axis=1)
    d01 = np.sum(v0 * v1, axis=1)
    d11 = np.sum(v1 * v1, axis=1)
    d20 = np.sum(v2 * v0, axis=1)
    d21 = np.sum(v2 * v1, axis=1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-300)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.clip(np.column_stack([1.0 - v - w, v, w]), 0.0, 1.0)
    return bary / bary.sum(axis=1, keepdims=True)
