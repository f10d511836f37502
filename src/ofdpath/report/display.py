"""Meshes reduced for display: a figure of a few hundred thousand pixels cannot show a million
triangles, and drawing them costs seconds.

Display only: nothing here feeds a program, a plan, a check or a file other than a picture.
The plots (``plot_mesh``, ``plot_field.plot_strip_width``) and the 3D viewer of ``report.html``
(:func:`ofdpath.report.html.decimate_mesh`) draw a mesh with more faces than they can show
from :func:`cluster_mesh`'s reduction; smaller meshes are drawn as they are.
"""

from __future__ import annotations

import numpy as np

from ofdpath._types import FloatArray, IntArray

__all__ = ["cell_labels", "cluster_mesh", "reduce_mesh"]

#: Grid cells at most for the dense cluster numbering (a bincount); beyond, a sort.
_DENSE_CELLS = 64_000_000


def cell_labels(P: FloatArray, lo: FloatArray, h: float) -> IntArray:
    """Cluster of every point ``P (n, d)`` on a grid of cell ``h`` from ``lo``: the occupied
    cells numbered ``0, 1, ...`` in the order of their linear index (as ``np.unique``)."""
    key = np.floor((P - lo) / h).astype(np.int64)
    dims = key.max(axis=0) + 1
    flat = key[:, -1]
    for k in range(P.shape[1] - 2, -1, -1):
        flat = key[:, k] + dims[k] * flat
    ncell = int(np.prod(dims.astype(float)))
    if ncell <= _DENSE_CELLS:
        occupied = np.zeros(ncell, bool)
        occupied[flat] = True
        return (np.cumsum(occupied) - 1)[flat]
    return np.unique(flat, return_inverse=True)[1].ravel()


def cluster_mesh(P: FloatArray, F: IntArray, max_faces: int) -> tuple[IntArray, IntArray]:
    """Vertex clustering of a triangle mesh with vertex coordinates ``P (n, d)`` (``d`` = 3 for
    the surface, 2 for its UV layout).

    The points are snapped to a square grid whose cell is sized from the mesh area so that
    about ``max_faces`` triangles survive (the cell grows by 15 % until at most ``max_faces``
    do); triangles that collapse into fewer than three clusters, and repeats of a triangle, are
    dropped. The kept triangles keep their corner order (their winding).

    Parameters
    ----------
    P : (n, d) float, the vertex coordinates to cluster in.
    F : (m, 3) int64
    max_faces : int, triangles kept at most.

    Returns
    -------
    label : (n,) int64, the cluster of every vertex, ``0 .. label.max()``.
    Fc : (k, 3) int64, ``k <= max_faces``, the kept triangles over clusters, in face order.
    """
    P = np.asarray(P, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    A, B, C = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    if P.shape[1] == 3:
        area = 0.5 * np.linalg.norm(np.cross(B - A, C - A), axis=1).sum()
    else:
        e1, e2 = B - A, C - A
        area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    lo = P.min(axis=0)
    # An occupied cell holds ~one cluster vertex and a surface has ~2 faces per vertex.
    h = max(float(np.sqrt(area / (max_faces / 2.0))), 1e-9)
    for _ in range(30):
        label = cell_labels(P, lo, h)
        nc = int(label.max()) + 1
        Fc = label[F]
        good = (Fc[:, 0] != Fc[:, 1]) & (Fc[:, 1] != Fc[:, 2]) & (Fc[:, 0] != Fc[:, 2])
        Fc = Fc[good]
        s = np.sort(Fc, axis=1)
        if nc < 2_000_000:          # the sorted triple as one int64
            key = (s[:, 0] * nc + s[:, 1]) * nc + s[:, 2]
            _, first = np.unique(key, return_index=True)
        else:
            _, first = np.unique(s, axis=0, return_index=True)
        Fc = Fc[np.sort(first)]
        if len(Fc) <= max_faces:
            break
        h *= 1.15
    return label, Fc


def reduce_mesh(P: FloatArray, F: IntArray, max_faces: int, *values: FloatArray,
                pin: IntArray | None = None) -> tuple[FloatArray, IntArray, list[FloatArray]]:
    """``P, F`` reduced by :func:`cluster_mesh` to at most ``max_faces`` triangles (as they are
    when they have no more): every cluster becomes the mean of its vertices, and so do the
    per-vertex ``values`` (each ``(n,)`` or ``(n, k)``); clusters no kept triangle uses are
    dropped. ``pin`` (vertex indices, e.g. the boundary loops'): a cluster holding some of
    them is their mean instead, so that the outline stays on the mesh's outline.

    Returns
    -------
    Pr : (nr, d) float, Fr : (kr, 3) int64, the per-vertex ``values`` of ``Pr``.
    """
    P = np.asarray(P, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    if len(F) <= max_faces:
        return P, F, [np.asarray(v, dtype=float) for v in values]
    label, Fc = cluster_mesh(P, F, max_faces)
    nc = int(label.max()) + 1
    weight = np.ones(len(P))
    if pin is not None and len(pin):
        pinned = np.zeros(len(P), bool)
        pinned[np.asarray(pin, np.int64)] = True
        held = np.zeros(nc, bool)
        held[label[pinned]] = True
        weight = np.where(held[label] & ~pinned, 0.0, 1.0)
    count = np.bincount(label, weights=weight, minlength=nc)

    def mean(x: FloatArray) -> FloatArray:
        x = np.asarray(x, dtype=float)
        cols = x.reshape(len(x), -1)
        out = np.column_stack([np.bincount(label, weights=weight * cols[:, j], minlength=nc)
                               for j in range(cols.shape[1])]) / count[:, None]
        return out.reshape((nc,) + x.shape[1:])

    used = np.zeros(nc, bool)
    used[Fc.ravel()] = True
    remap = np.cumsum(used) - 1
    return mean(P)[used], remap[Fc].astype(np.int64), [mean(v)[used] for v in values]
