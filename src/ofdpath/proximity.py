"""Exact closest-point distances to a triangle mesh (libigl's AABB tree), shared by the
cutter-location and verification stages."""

from __future__ import annotations

import numpy as np

from ofdpath._types import FloatArray, IntArray


class MeshDistance:
    """Closest-point queries against ``V (n, 3), F (m, 3)``.

    >>> from ofdpath.surfaces import plane
    >>> V, F = plane(10.0, 5)
    >>> float(MeshDistance(V, F).distance(np.array([[0.0, 0.0, 2.0]]))[0])
    2.0
    """

    def __init__(self, V: FloatArray, F: IntArray) -> None:
        import igl

        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.tree = igl.AABB()
        # libigl's AABB must be built on 3-D vertices (2-D input aborts the process).
        self.tree.init(self.V, self.F)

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
