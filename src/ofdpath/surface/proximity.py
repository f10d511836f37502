"""Exact closest-point distances to a triangle mesh (libigl's AABB tree), shared by the
cutter-location and verification stages.

Acceleration structures of a mesh (the AABB tree here, the ray intersector of the collision
check in :mod:`ofdpath.machine.axis`) take about a second each to build at a million triangles and
every candidate strategy of ``auto`` asks for them again; :func:`mesh_cached` keeps the last
few per mesh (the same ``V`` and ``F`` array objects, unchanged), so they are built once per
plan. The verification's samples and the offset baseline's distance to the boundary, which
depend on the mesh only and are asked for by every program of a plan, are kept the same way.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any, Callable

import igl
import numpy as np

from ofdpath._types import FloatArray, IntArray

_CACHE: "OrderedDict[tuple, tuple]" = OrderedDict()
# The AABB tree, the Embree scene, the verification samples and the edge distance to the
# boundary (offset tracks) of the last two meshes.
_CACHE_SIZE = 8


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


class MeshDistance:
    """Closest-point queries against ``V (n, 3), F (m, 3)``.

    The AABB tree is shared by every ``MeshDistance`` of the same (unchanged) arrays.

    >>> from ofdpath.surface.builtin import plane
    >>> V, F = plane(10.0, 5)
    >>> float(MeshDistance(V, F).distance(np.array([[0.0, 0.0, 2.0]]))[0])
    2.0
    """

    def __init__(self, V: FloatArray, F: IntArray) -> None:
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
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
        d2, face, C = self.tree.squared_distance(self.V, self.F, Q)
        return np.sqrt(np.maximum(d2, 0.0)), np.asarray(face, np.int64).ravel(), C

    def distance(self, Q: FloatArray) -> FloatArray:
        """Distance (mm) from each point of ``Q (k, 3)`` to the mesh."""
        return self.closest(Q)[0]
