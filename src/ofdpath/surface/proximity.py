"""Exact closest-point distances to a triangle mesh, shared by the cutter-location and
verification stages: libigl's AABB tree on small meshes, a compiled bounding-volume hierarchy
of the faces (:func:`face_bvh`, queried on every core numba may use) from
:data:`BVH_MIN_FACES` faces on.

Acceleration structures of a mesh (the AABB tree here, the ray intersector of the collision
check in :mod:`ofdpath.machine.axis`) take about a second each to build at a million triangles and
every candidate strategy of ``auto`` asks for them again; :func:`mesh_cached` keeps the last
few per mesh (the same ``V`` and ``F`` array objects, unchanged), so they are built once per
plan. The verification's samples and the offset baseline's distance to the boundary, which
depend on the mesh only and are asked for by every program of a plan, are kept the same way.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable

import igl
import numpy as np

from ofdpath import _jit
from ofdpath._types import FloatArray, IntArray

#: From this many faces the queries run on the compiled hierarchy of :func:`face_bvh` (on
#: every core numba may use: libigl's tree holds the GIL and one core, and at a million
#: triangles cutter location and verification ask it for millions of points); below it
#: libigl's AABB tree answers and no numba start-up is paid.
BVH_MIN_FACES = _jit.NUMBA_MIN
#: Faces per leaf of the hierarchy.
BVH_LEAF = 4

_CACHE: "OrderedDict[tuple, tuple]" = OrderedDict()
# The AABB tree (or face hierarchy), the Embree scene, the verification samples, the edge
# distance to the boundary (offset tracks), the vertex graph of the iso-scallop's local
# factors, the drop-cutter's face hierarchy and triangle spheres of the last two meshes.
_CACHE_SIZE = 16


def _fingerprint(A: np.ndarray) -> tuple:
    """Cheap content check of an array (shape, dtype and a strided sample of its bytes)."""
    flat = A.reshape(-1)
    step = max(1, len(flat) // 4096)
    return (A.shape, A.dtype.str, hash(np.ascontiguousarray(flat[::step]).tobytes()),
            hash(np.ascontiguousarray(flat[-8:]).tobytes()))


def mesh_cached(kind: str, V: np.ndarray, F: np.ndarray, build: Callable[[], Any]) -> Any:
    """The object ``build()`` made for this mesh before (same array objects, same content), or
    a new one, kept for later calls.

    Parameters
    ----------
    kind : str, what is cached (one entry per kind and mesh).
    V, F : the mesh arrays; identity and a content fingerprint decide a hit.
    build : callable without arguments that builds the object.
    """
    key = (kind, id(V), id(F))
    fp = (_fingerprint(V), _fingerprint(F))
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is V and hit[1] is F and hit[2] == fp:
        _CACHE.move_to_end(key)
        return hit[3]
    obj = build()
    _CACHE[key] = (V, F, fp, obj)
    _CACHE.move_to_end(key)
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return obj


def support_points(V: FloatArray, F: IntArray) -> FloatArray:
    """The vertices of ``V`` that may be the farthest in some direction: those of its convex
    hull (SciPy's Qhull), or all of them where the hull is degenerate (a flat part). The
    highest point of the part in any pose (a retract's height) is among them: 10 041 of the
    500 000 vertices of the 1M-face bench field. Once per mesh (:func:`mesh_cached`)."""
    V = np.asarray(V, float)

    def build():
        from scipy.spatial import ConvexHull, QhullError

        if len(V) < 5:
            return V
        try:
            return np.ascontiguousarray(V[np.sort(ConvexHull(V).vertices)])
        except (QhullError, ValueError):
            return V

    return mesh_cached("support", V, F, build)


def ray_mesh(V: FloatArray, F: IntArray):
    """The mesh as a ``trimesh.Trimesh`` with its Embree ray scene built, once per mesh
    (:func:`mesh_cached`): the shank clearance and the wall thickness of the verification cast
    their rays against the same scene."""
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)

    def build():
        # trimesh costs 2.1 s of import (python -X importtime, after numpy and scipy) and only
        # the ray casts of the verification need it.
        import trimesh

        mesh = trimesh.Trimesh(V, F, process=False)
        mesh.ray._scene  # build the Embree scene now
        return mesh

    return mesh_cached("embree", V, F, build)


#: Levels of the hierarchy, from the leaves up, whose nodes also carry an oriented box
#: (:func:`face_bvh`); above them a node spans several millimetres of a typical part and its
#: axis-aligned box is nearly as tight.
OBB_LEVELS = 8


@dataclass(frozen=True)
class FaceBVH:
    """A complete binary tree over the faces in Morton order of their box centres, stored as a
    heap: node ``k``'s children are ``2k + 1`` and ``2k + 2``, the leaves start at node
    ``first_leaf`` and leaf ``j`` holds the faces ``order[j * leaf:(j + 1) * leaf]``. ``lo``,
    ``hi`` (nodes, 3) are the nodes' boxes (empty leaves: ``+inf`` / ``-inf``).

    ``tri`` (m, 9): the faces' corners in leaf order (``tri[j]`` is face ``order[j]``), read
    contiguously by the queries. The nodes from ``frame_from`` on (the lowest
    :data:`OBB_LEVELS` levels) also have an oriented box, ``frame[k - frame_from]`` = the rows
    of a rotation (9) whose last row is the node's mean face normal, then the box's low (3)
    and high (3) corners in that frame: on a sloping or curved surface the axis-aligned box of
    a patch is as thick as the patch is wide, the oriented one only as its sag.
    """

    order: IntArray
    lo: FloatArray
    hi: FloatArray
    first_leaf: int
    leaf: int
    tri: FloatArray
    frame: FloatArray
    frame_from: int


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """The 21 low bits of ``x`` (uint64) moved to every third bit (a Morton code's axis)."""
    x = x & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        x = (x | (x << np.uint64(shift))) & np.uint64(mask)
    return x


def face_bvh(V: FloatArray, F: IntArray, leaf: int = BVH_LEAF) -> FaceBVH:
    """The :class:`FaceBVH` of the mesh ``V (n, 3), F (m, 3)``, m >= 1 (vectorised: a sort
    of the Morton codes and one reduction per tree level)."""
    m = len(F)
    tmin = np.minimum(np.minimum(V[F[:, 0]], V[F[:, 1]]), V[F[:, 2]])
    tmax = np.maximum(np.maximum(V[F[:, 0]], V[F[:, 1]]), V[F[:, 2]])
    cen = 0.5 * (tmin + tmax)
    c0 = cen.min(axis=0)
    span = max(float((cen.max(axis=0) - c0).max()), 1e-300)
    q = np.clip((cen - c0) * ((1 << 21) - 1) / span, 0, (1 << 21) - 1).astype(np.uint64)
    code = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << np.uint64(1)) | \
        (_spread_bits(q[:, 2]) << np.uint64(2))
    order = np.argsort(code, kind="stable").astype(np.int64)
    n_leaf = -(-m // leaf)
    width = 1 << max(0, (n_leaf - 1).bit_length())      # leaves, padded to a power of two
    first = width - 1
    lo = np.full((2 * width - 1, 3), np.inf)
    hi = np.full((2 * width - 1, 3), -np.inf)
    starts = np.arange(0, m, leaf)
    lo[first:first + n_leaf] = np.minimum.reduceat(tmin[order], starts, axis=0)
    hi[first:first + n_leaf] = np.maximum.reduceat(tmax[order], starts, axis=0)
    level = width
    while level > 1:
        k0 = level // 2 - 1                                  # first node of the parents' level
        kids = np.arange(2 * k0 + 1, 2 * k0 + 1 + level)
        lo[k0:k0 + level // 2] = np.minimum(lo[kids[0::2]], lo[kids[1::2]])
        hi[k0:k0 + level // 2] = np.maximum(hi[kids[0::2]], hi[kids[1::2]])
        level //= 2
    tri = np.ascontiguousarray(V[F[order]].reshape(m, 9), dtype=np.float64)
    frame, frame_from = _oriented_boxes(tri, first, leaf)
    return FaceBVH(order=order, lo=lo, hi=hi, first_leaf=first, leaf=leaf, tri=tri,
                   frame=frame, frame_from=frame_from)


def _oriented_boxes(tri: FloatArray, first: int, leaf: int, *,
                    compiled: bool = True) -> tuple[FloatArray, int]:
    """``(frame, frame_from)`` of :class:`FaceBVH`: the oriented boxes of the lowest
    :data:`OBB_LEVELS` levels. Nodes of no face (past the last) keep an unbounded box: they
    are never entered (their axis-aligned box is empty)."""
    width = first + 1
    levels = min(OBB_LEVELS, width.bit_length())
    frame_from = width // (1 << (levels - 1)) - 1 if levels else first + width
    frame = np.zeros((first + width - frame_from, 15))
    frame[:, 0] = frame[:, 4] = frame[:, 8] = 1.0
    frame[:, 9:12], frame[:, 12:15] = -np.inf, np.inf
    margin = 1e-9 * max(1.0, float(np.abs(tri).max()))
    kern = _jit.compiled(globals(), ("_frames_py",), parallel=("_frames_py",)) if compiled else None
    (kern[0] if kern is not None else _frames_py)(tri, frame, frame_from, width, leaf, levels,
                                                  margin)
    return frame, frame_from


def _frames_py(tri, frame, frame_from, width, leaf, levels, margin):
    """Fill ``frame`` (see :class:`FaceBVH`) for the nodes of ``levels`` levels from the leaves:
    a level's node ``i`` holds the faces ``[i run, (i + 1) run)`` of leaf order, ``run = leaf
    2**level``; its rotation's last row is the sum of its faces' (area-weighted) normals made
    unit, the first two a tangent pair from it; its box the corners' extent in that frame,
    widened by ``margin`` (rounding: the box bounds the points the triangle test computes)."""
    m = tri.shape[0]
    for level in range(levels):
        run = leaf << level
        first_node = (width >> level) - 1
        used = (m + run - 1) // run
        for i in prange(used):
            j0, j1 = i * run, min(m, (i + 1) * run)
            nx, ny, nz = 0.0, 0.0, 0.0
            for j in range(j0, j1):
                ux, uy, uz = tri[j, 3] - tri[j, 0], tri[j, 4] - tri[j, 1], tri[j, 5] - tri[j, 2]
                vx, vy, vz = tri[j, 6] - tri[j, 0], tri[j, 7] - tri[j, 1], tri[j, 8] - tri[j, 2]
                nx += uy * vz - uz * vy
                ny += uz * vx - ux * vz
                nz += ux * vy - uy * vx
            ln = np.sqrt(nx * nx + ny * ny + nz * nz)
            if ln <= 0.0:
                continue        # no normal (zero-area faces): the axis-aligned box only
            nx, ny, nz = nx / ln, ny / ln, nz / ln
            # A tangent pair: (x or y) x n, made unit, then n x that.
            if abs(nx) < 0.9:
                ax, ay, az = 0.0, nz, -ny
            else:
                ax, ay, az = -nz, 0.0, nx
            la = np.sqrt(ax * ax + ay * ay + az * az)
            ax, ay, az = ax / la, ay / la, az / la
            bx, by, bz = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax
            row = first_node + i - frame_from
            frame[row, 0], frame[row, 1], frame[row, 2] = ax, ay, az
            frame[row, 3], frame[row, 4], frame[row, 5] = bx, by, bz
            frame[row, 6], frame[row, 7], frame[row, 8] = nx, ny, nz
            lo0, lo1, lo2 = np.inf, np.inf, np.inf
            hi0, hi1, hi2 = -np.inf, -np.inf, -np.inf
            for j in range(j0, j1):
                for c in range(3):
                    px, py, pz = tri[j, 3 * c], tri[j, 3 * c + 1], tri[j, 3 * c + 2]
                    u = ax * px + ay * py + az * pz
                    v = bx * px + by * py + bz * pz
                    w = nx * px + ny * py + nz * pz
                    lo0, hi0 = min(lo0, u), max(hi0, u)
                    lo1, hi1 = min(lo1, v), max(hi1, v)
                    lo2, hi2 = min(lo2, w), max(hi2, w)
            frame[row, 9], frame[row, 10], frame[row, 11] = lo0 - margin, lo1 - margin, lo2 - margin
            frame[row, 12], frame[row, 13], frame[row, 14] = hi0 + margin, hi1 + margin, hi2 + margin


def _box_d2(lo, hi, k, px, py, pz):
    """Squared distance from ``(px, py, pz)`` to node ``k``'s box (inf for an empty one)."""
    dx = max(lo[k, 0] - px, 0.0, px - hi[k, 0])
    dy = max(lo[k, 1] - py, 0.0, py - hi[k, 1])
    dz = max(lo[k, 2] - pz, 0.0, pz - hi[k, 2])
    return dx * dx + dy * dy + dz * dz


def _frame_d2(frame, k, px, py, pz):
    """Squared distance from ``(px, py, pz)`` to the oriented box ``frame[k]``."""
    u = frame[k, 0] * px + frame[k, 1] * py + frame[k, 2] * pz
    v = frame[k, 3] * px + frame[k, 4] * py + frame[k, 5] * pz
    w = frame[k, 6] * px + frame[k, 7] * py + frame[k, 8] * pz
    du = max(frame[k, 9] - u, 0.0, u - frame[k, 12])
    dv = max(frame[k, 10] - v, 0.0, v - frame[k, 13])
    dw = max(frame[k, 11] - w, 0.0, w - frame[k, 14])
    return du * du + dv * dv + dw * dw


def _tri_closest(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point of triangle ``abc`` to ``p`` by its Voronoi regions (Ericson, Real-Time
    Collision Detection 5.1.5, the regions libigl tests in the same order): ``(x, y, z)``."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if (ax != bx or ay != by or az != bz) and vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz)
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


def _closest_py(Q, tri, order, lo, hi, frame, frame_from, first_leaf, leaf, d2_out, face_out,
                c_out):
    """For every query point the smallest squared distance, its face and closest point: a
    depth-first descent, nearer child first, that skips every box no nearer than the best
    face so far (a face replaces the best only when strictly nearer). A child whose
    axis-aligned box is near enough is also measured against its oriented box where it has
    one (the larger of two lower bounds is one): a ball centre above a slope is near the
    axis-aligned boxes of a wide patch round its contact but the oriented boxes of only a few.
    Pruning by a tighter bound skips only faces that could not replace the best, so the
    result is the one the axis-aligned boxes alone would give, to the bit. The points go in
    blocks of consecutive ones (one block per task), and each starts from the face the point
    before it found: along a track that is near, and most boxes are skipped at once."""
    m = tri.shape[0]
    n = Q.shape[0]
    block = 64
    for b in prange((n + block - 1) // block):
        stack = np.empty(256, np.int64)
        sd = np.empty(256)
        prev = -1
        for i in range(b * block, min(n, (b + 1) * block)):
            px, py, pz = Q[i, 0], Q[i, 1], Q[i, 2]
            best = np.inf
            bf = -1
            bx, by, bz = np.nan, np.nan, np.nan
            if prev >= 0:
                t = tri[prev]
                bx, by, bz = _tri_closest_jit(px, py, pz, t[0], t[1], t[2], t[3], t[4], t[5],
                                              t[6], t[7], t[8])
                best = (px - bx) ** 2 + (py - by) ** 2 + (pz - bz) ** 2
                bf = prev
            stack[0] = 0
            sd[0] = _box_d2_jit(lo, hi, 0, px, py, pz)
            sp = 1
            while sp > 0:
                sp -= 1
                if sd[sp] >= best:
                    continue
                k = stack[sp]
                if k >= first_leaf:
                    j0 = (k - first_leaf) * leaf
                    for j in range(j0, min(j0 + leaf, m)):
                        t = tri[j]
                        x, y, z = _tri_closest_jit(px, py, pz, t[0], t[1], t[2], t[3], t[4],
                                                   t[5], t[6], t[7], t[8])
                        d2 = (px - x) ** 2 + (py - y) ** 2 + (pz - z) ** 2
                        if d2 < best:
                            best, bf, bx, by, bz = d2, j, x, y, z
                else:
                    l, r = 2 * k + 1, 2 * k + 2
                    dl = _box_d2_jit(lo, hi, l, px, py, pz)
                    dr = _box_d2_jit(lo, hi, r, px, py, pz)
                    if dl > dr:
                        l, r, dl, dr = r, l, dr, dl
                    if dr < best and r >= frame_from:
                        dr = max(dr, _frame_d2_jit(frame, r - frame_from, px, py, pz))
                    if dr < best:
                        stack[sp] = r
                        sd[sp] = dr
                        sp += 1
                    if dl < best and l >= frame_from:
                        dl = max(dl, _frame_d2_jit(frame, l - frame_from, px, py, pz))
                    if dl < best:
                        stack[sp] = l
                        sd[sp] = dl
                        sp += 1
            d2_out[i] = best
            face_out[i] = order[bf] if bf >= 0 else -1
            c_out[i, 0], c_out[i, 1], c_out[i, 2] = bx, by, bz
            prev = bf


prange = range
_box_d2_jit = _box_d2
_frame_d2_jit = _frame_d2
_tri_closest_jit = _tri_closest


def _closest_kernel():
    k = _jit.compiled(globals(), ("_closest_py",), parallel=("_closest_py",),
                      helpers={"_box_d2_jit": "_box_d2", "_frame_d2_jit": "_frame_d2",
                               "_tri_closest_jit": "_tri_closest"})
    return k[0] if k is not None else None


def bvh_closest(bvh: FaceBVH, V: FloatArray, F: IntArray, Q: FloatArray, *,
                compiled: bool = True) -> tuple[FloatArray, IntArray, FloatArray]:
    """``(squared distance (k,), face (k,), closest point (k, 3))`` of the points ``Q (k, 3)``
    on the mesh whose hierarchy is ``bvh``; ``compiled=False`` runs the plain Python kernel."""
    n = len(Q)
    d2, face, C = np.empty(n), np.empty(n, np.int64), np.empty((n, 3))
    kern = _closest_kernel() if compiled else None
    (kern or _closest_py)(Q, bvh.tri, bvh.order, bvh.lo, bvh.hi, bvh.frame, bvh.frame_from,
                          bvh.first_leaf, bvh.leaf, d2, face, C)
    return d2, face, C


class MeshDistance:
    """Closest-point queries against ``V (n, 3), F (m, 3)``.

    The AABB tree (or from :data:`BVH_MIN_FACES` faces the :class:`FaceBVH`) is shared by
    every ``MeshDistance`` of the same (unchanged) arrays.

    >>> from ofdpath.surface.builtin import plane
    >>> V, F = plane(10.0, 5)
    >>> float(MeshDistance(V, F).distance(np.array([[0.0, 0.0, 2.0]]))[0])
    2.0
    """

    def __init__(self, V: FloatArray, F: IntArray) -> None:
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.bvh: FaceBVH | None = None
        self.tree = None
        if len(self.F) >= BVH_MIN_FACES and _closest_kernel() is not None:
            self.bvh = mesh_cached("bvh", self.V, self.F, lambda: face_bvh(self.V, self.F))
        else:
            self.tree = mesh_cached("aabb", self.V, self.F, self._build)

    def __reduce__(self):
        # libigl's AABB does not pickle: send the arrays and build the tree again on arrival
        # (a batch part planned on a cluster worker comes back to be written).
        return (MeshDistance, (self.V, self.F))

    def _build(self):
        tree = igl.AABB()
        # libigl's AABB must be built on 3-D vertices (2-D input aborts the process).
        tree.init(self.V, self.F)
        return tree

    def closest(self, Q: FloatArray) -> tuple[FloatArray, IntArray, FloatArray]:
        """``(distance (k,), face (k,), closest point (k, 3))`` for query points ``Q (k, 3)``."""
        Q = np.ascontiguousarray(Q, dtype=np.float64).reshape(-1, 3)
        if len(Q) == 0:
            return np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        if self.bvh is not None:
            d2, face, C = bvh_closest(self.bvh, self.V, self.F, Q)
        else:
            d2, face, C = self.tree.squared_distance(self.V, self.F, Q)
        return np.sqrt(np.maximum(d2, 0.0)), np.asarray(face, np.int64).ravel(), C

    def distance(self, Q: FloatArray) -> FloatArray:
        """Distance (mm) from each point of ``Q (k, 3)`` to the mesh."""
        return self.closest(Q)[0]
