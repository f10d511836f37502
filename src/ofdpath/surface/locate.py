"""Point location on a flattened surface: the maps between the parameter plane and the mesh.

``SurfaceMap`` answers the questions every later stage asks: which triangle holds a UV point
(``locate``, a uniform bucket grid tested vectorised, or compiled on large meshes), where that
point is in 3D (``to_3d``), the surface normal there, and how tangent vectors move between 3D
and UV through each face's Jacobian.
"""

from __future__ import annotations

from functools import cached_property
from typing import Sequence

import numpy as np

from ofdpath import _jit
from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.errors import ConfigError, MeshError
from ofdpath.geom import boundary_loops, gradient_operator, vertex_faces, vertex_normals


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

    # -- per-face and per-edge tables ------------------------------------------------------

    @cached_property
    def edges(self) -> tuple[IntArray, IntArray]:
        """Unique edges ``(ne, 2)`` int64 of the mesh and the edge of every face side ``(m, 3)``
        (side j runs from corner j to corner j + 1); the level-set contouring walks them."""
        F = np.asarray(self.F, np.int64)
        n = len(self.V)
        a, b = F, np.roll(F, -1, axis=1)
        key = np.minimum(a, b) * n + np.maximum(a, b)
        uniq, inv = np.unique(key.ravel(), return_inverse=True)
        return np.column_stack([uniq // n, uniq % n]), inv.reshape(F.shape)

    @cached_property
    def gradient_operator(self) -> FloatArray:
        """:func:`ofdpath.geom.gradient_operator` of the mesh: what the surface gradient of
        every per-vertex scalar needs from the mesh (``face_gradients(V, F, phi,
        smap.gradient_operator)``; each level-set candidate and iso-scallop solve reads it)."""
        return gradient_operator(self.V, self.F)

    @cached_property
    def vertex_faces(self) -> tuple[IntArray, IntArray]:
        """:func:`ofdpath.geom.vertex_faces` of the mesh (the iso-scallop's fast marching
        walks it on every solve)."""
        return vertex_faces(self.F, len(self.V))

    @cached_property
    def face_centres(self) -> tuple[IntArray, FloatArray, FloatArray]:
        """Every face with its centroid's barycentrics and unit normal: ``(m,)`` int64,
        ``(m, 3)``, ``(m, 3)`` (each level-set candidate reads them)."""
        fid = np.arange(len(self.F))
        centre = np.full((len(self.F), 3), 1.0 / 3.0)
        return fid, centre, self.normals_at(fid, centre)

    # -- boundary ------------------------------------------------------------------------

    @cached_property
    def boundary_loops(self) -> list[IntArray]:
        """Vertex-index loops, outer first (given at construction, or computed from F).

        Computed loops follow the face winding and are sorted by enclosed UV area, largest first.
        """
        if self._loops_given is not None:
            return self._loops_given
        loops = boundary_loops(self.F, len(self.V))
        area = [abs(polygon_area(self.UV[lp])) for lp in loops]  # one entry per loop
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
        # scipy.spatial costs 1.1 s of import (python -X importtime, after numpy and
        # scipy.sparse) and only points outside the domain need it.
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


def polygon_area(P: FloatArray) -> float:
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))



# ----------------------------------------------------------------------------- numba kernels
# Plain Python here; compiled on first use by _numba_kernels (numba is imported lazily, by
# ofdpath._jit).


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
