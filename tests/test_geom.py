"""The shared geometry helpers: normals, tangent frames, boundary edges and loops."""

from __future__ import annotations

import doctest

import numpy as np
import pytest

from ofdpath import geom
from ofdpath.errors import MeshError
from ofdpath.geom import (boundary_edges, boundary_loops, edge_loops, face_cross, tangent_frame,
                          vertex_normals)
from ofdpath.surface.builtin import plane, sphere_cap


def _plane_with_hole(n: int = 21, size: float = 20.0):
    V, F = plane(size, n)
    c = V[F].mean(axis=1)
    keep = ~((np.abs(c[:, 0]) < 0.25 * size) & (np.abs(c[:, 1]) < 0.25 * size))
    return V, F[keep]


@pytest.mark.parametrize("weighting", ["area", "max"])
def test_vertex_normals_of_a_sphere_cap_are_radial(weighting):
    V, F = sphere_cap(20.0, 40.0, 20)
    N = vertex_normals(V, F, weighting=weighting)
    assert N.shape == V.shape and N.flags.c_contiguous
    assert np.allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-12)
    radial = geom.unit(V)                                   # centred at the origin
    inner = np.ones(len(V), bool)
    inner[np.concatenate(boundary_loops(F, len(V)))] = False
    cos = np.einsum("ij,ij->i", N[inner], radial[inner])
    assert cos.min() > (1 - 1e-9 if weighting == "max" else 0.999)


def test_given_cross_products_give_the_same_normals_and_lonely_vertices_point_up():
    V, F = sphere_cap(20.0, 40.0, 8)
    V = np.vstack([V, [[99.0, 99.0, 99.0]]])          # a vertex in no face
    N = vertex_normals(V, F)
    assert np.array_equal(N, vertex_normals(V, F, cross=face_cross(V, F)))
    assert N[-1].tolist() == [0.0, 0.0, 1.0]
    with pytest.raises(MeshError, match="weighting"):
        vertex_normals(V, F, weighting="angle")


def test_face_cross_is_twice_the_area_along_the_normal():
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 3, 0]])
    assert face_cross(V, np.array([[0, 1, 2]])).tolist() == [[0.0, 0.0, 6.0]]


def test_tangent_frame_is_right_handed_and_orthonormal():
    rng = np.random.default_rng(0)
    N = geom.unit(rng.normal(size=(1000, 3))).T.copy()
    u, v = tangent_frame(N)
    for a, b in ((u, u), (v, v), (N, N)):
        assert np.allclose(geom.dot3(a, b), 1.0)
    for a, b in ((u, v), (u, N), (v, N)):
        assert np.allclose(geom.dot3(a, b), 0.0, atol=1e-12)
    assert np.allclose(geom.cross3(u, v), N)


def test_boundary_edges_follow_the_winding_of_their_face():
    V, F = _plane_with_hole()
    a, b, face = boundary_edges(F)
    tri = F[face]
    j = np.argmax(tri == a[:, None], axis=1)
    assert np.array_equal(tri[np.arange(len(a)), (j + 1) % 3], b)
    # every undirected edge but the boundary ones is used twice
    und = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, cnt = np.unique(und, axis=0, return_counts=True)
    assert len(a) == int((cnt == 1).sum())


def test_boundary_loops_start_at_their_smallest_vertex_and_follow_the_edges():
    V, F = _plane_with_hole()
    loops = boundary_loops(F, len(V))
    assert len(loops) == 2
    assert [int(lp.min()) for lp in loops] == sorted(int(lp.min()) for lp in loops)
    a, b, _ = boundary_edges(F)
    succ = dict(zip(a.tolist(), b.tolist()))
    for lp in loops:
        assert lp[0] == lp.min() and lp.dtype == np.int64
        assert all(succ[int(x)] == int(y) for x, y in zip(lp, np.roll(lp, -1)))


def test_edge_loops_of_no_edges_and_of_shuffled_edges():
    assert edge_loops(np.zeros(0, np.int64), np.zeros(0, np.int64)) == []
    a = np.array([5, 9, 7, 2, 3])
    b = np.array([9, 7, 5, 3, 2])
    loops = edge_loops(a, b)
    assert [lp.tolist() for lp in loops] == [[2, 3], [5, 9, 7]]
    perm = np.random.default_rng(1).permutation(5)
    assert [lp.tolist() for lp in edge_loops(a[perm], b[perm])] == [[2, 3], [5, 9, 7]]


def test_doctests():
    assert doctest.testmod(geom).failed == 0


def test_face_gradients_from_the_cached_operator_are_the_direct_ones():
    # The operator read from a SurfaceMap gives the same numbers, bit for bit, as the
    # operator computed on the spot; a linear scalar's gradient is the tangential part of its
    # direction, and a degenerate face's gradient is zero.
    from ofdpath.surface.locate import SurfaceMap

    V, F = sphere_cap(20.0, 40.0, 12)
    V = V + np.random.default_rng(3).normal(scale=0.05, size=V.shape)
    F = np.vstack([F, [[F[0, 0], F[0, 0], F[0, 1]]]])         # a degenerate face
    smap = SurfaceMap(V, F, V[:, :2])
    assert smap.gradient_operator is smap.gradient_operator   # computed once per map
    rng = np.random.default_rng(4)
    for phi in (rng.normal(size=len(V)), V @ np.array([0.6, 0.8, 0.0])):
        direct = geom.face_gradients(V, F, phi)
        cached = geom.face_gradients(V, F, phi, smap.gradient_operator)
        assert np.array_equal(direct, cached)
    # The formula of the einsum the plans were made with, term order included.
    P = V[F]
    E = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=2)
    G = np.einsum("mki,mkj->mij", E, E)
    Ginv = np.zeros_like(G)
    Ginv[:-1] = np.linalg.inv(G[:-1])
    df = np.stack([phi[F[:, 1]] - phi[F[:, 0]], phi[F[:, 2]] - phi[F[:, 0]]], axis=1)
    assert np.allclose(cached, np.einsum("mki,mij,mj->mk", E, Ginv, df), rtol=1e-9, atol=1e-12)
    n = geom.unit(face_cross(V, F[:-1]))
    d = np.array([0.6, 0.8, 0.0])
    tangential = d - (n @ d)[:, None] * n
    assert np.allclose(cached[:-1], tangential, atol=1e-9)
    assert np.array_equal(cached[-1], np.zeros(3))


def test_vertex_faces_lists_every_face_of_every_vertex():
    V, F = sphere_cap(20.0, 40.0, 8)
    V = np.vstack([V, [[99.0, 99.0, 99.0]]])          # a vertex in no face
    indptr, faces = geom.vertex_faces(F, len(V))
    assert indptr[-1] == 3 * len(F) and indptr[-1] == indptr[-2]
    for v in range(len(V)):
        around = faces[indptr[v]:indptr[v + 1]]
        assert around.tolist() == np.flatnonzero((F == v).any(axis=1)).tolist()
