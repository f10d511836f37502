"""Harmonic flattening and the UV <-> surface point maps."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from ofdpath import _jit
from ofdpath.errors import ConfigError, MeshError
from ofdpath.geom import boundary_loops
from ofdpath.surface.builtin import grid_faces, plane, sphere_cap
from ofdpath.surface.harmonic import (angle_distortion_p95, boundary_positions, harmonic,
                                      signed_areas_2d, square_corners)
from ofdpath.surface.intake import load_mesh
from ofdpath.surface.laplacian import (corner_angles, cotan_laplacian, cotan_system,
                                       dirichlet_system, meanvalue_laplacian)
from ofdpath.surface.locate import SurfaceMap, polygon_area
from ofdpath.surface.solve import solve_spd

from helpers import shared_mesh

DISKS = ["nefertiti.off", "camelhead.off", "inspired_mesh.obj", "19.stl"]


# ----------------------------------------------------------------------------- helpers


def loops_by_walking(F: np.ndarray) -> list[np.ndarray]:
    """Boundary loops by walking successor edges one at a time (independent of geom.py)."""
    edges = {}
    for tri in F.tolist():
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            edges[(a, b)] = True
    succ = {a: b for (a, b) in edges if (b, a) not in edges}
    loops, seen = [], set()
    for start in sorted(succ):
        if start in seen:
            continue
        lp, v = [], start
        while v not in seen:
            seen.add(v)
            lp.append(v)
            v = succ[v]
        loops.append(np.array(lp, dtype=np.int64))
    return loops


def _loop_length(V, lp):
    return np.linalg.norm(V[np.roll(lp, -1)] - V[lp], axis=1).sum()


@lru_cache(maxsize=None)
def load_disk(name: str):
    """(V, F, outer loop) of a data mesh: trimesh with an exact weld, loop found by walking."""
    tm = trimesh.load(shared_mesh(name), process=False, force="mesh")
    tm.merge_vertices(merge_tex=True, merge_norm=True)
    V = np.asarray(tm.vertices, dtype=np.float64)
    F = np.asarray(tm.faces, dtype=np.int64)
    loops = loops_by_walking(F)
    outer = max(loops, key=lambda lp: _loop_length(V, lp))
    return V, F, outer


@lru_cache(maxsize=None)
def load_intake(name: str):
    """(V, F, outer loop) as the pipeline sees them: through ``intake.load_mesh``."""
    m = load_mesh(shared_mesh(name))
    return m.V, m.F, m.boundary_loops[0]


def grid_loop(nx: int, ny: int) -> np.ndarray:
    """Counter-clockwise outer loop of a row-major nx x ny vertex grid, from vertex 0."""
    i, j = np.arange(nx), np.arange(ny)
    return np.concatenate([i[:-1], (nx - 1) + nx * j[:-1], nx * ny - 1 - i[:-1],
                           nx * (ny - 1 - j[:-1])]).astype(np.int64)


def grid_with_hole(n: int = 21, size: float = 20.0):
    """Flat square grid with a square hole in the middle; (V, F, outer loop, hole box)."""
    V, F = plane(size, n)
    c = V[F].mean(axis=1)
    hole = 0.25 * size
    keep = ~((np.abs(c[:, 0]) < hole) & (np.abs(c[:, 1]) < hole))
    return V, F[keep], grid_loop(n, n), hole


def arc_fraction(V, lp):
    seg = np.linalg.norm(V[np.roll(lp, -1)] - V[lp], axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()


def relative_residual(V, F, uv, fixed):
    """max over free vertices of |(L u)_i| / (sum_j |L_ij| * max |u|)."""
    L = cotan_laplacian(V, F)
    free = np.setdiff1d(np.unique(F), fixed)
    r = np.abs(L @ uv)[free].max(axis=1)
    scale = np.asarray(abs(L).sum(axis=1)).ravel()[free] * np.abs(uv).max()
    return float((r / scale).max())


@lru_cache(maxsize=None)
def cap_map():
    V, F = sphere_cap(30.0, 50.0, 30)
    loop = loops_by_walking(F)[0]
    res = harmonic(V, F, loop)
    return V, F, loop, res, SurfaceMap(V, F, res.uv)


# ----------------------------------------------------------------------------- harmonic


@pytest.mark.parametrize("loader", ["trimesh", "intake"])
@pytest.mark.parametrize("name", DISKS)
@pytest.mark.parametrize("boundary", ["circle", "square"])
def test_data_meshes_flatten_without_flips(name, boundary, loader):
    V, F, loop = (load_disk if loader == "trimesh" else load_intake)(name)
    res = harmonic(V, F, loop, boundary=boundary)
    assert res.flipped == 0
    assert np.all(signed_areas_2d(res.uv, F) > 0)
    assert res.boundary == boundary
    assert res.method in ("harmonic-cotan", "harmonic-meanvalue")
    assert res.fallback == (res.method == "harmonic-meanvalue")
    if not res.fallback:
        assert relative_residual(V, F, res.uv, loop) < 1e-9
    assert 0.0 <= res.angle_distortion_p95 < 90.0


@pytest.mark.parametrize("name", DISKS)
def test_circle_boundary_is_arc_length(name):
    V, F, loop = load_disk(name)
    res = harmonic(V, F, loop)
    uv = res.uv[loop]
    assert np.allclose(np.hypot(uv[:, 0], uv[:, 1]), 1.0, atol=1e-12)
    ang = np.unwrap(np.arctan2(uv[:, 1], uv[:, 0]))
    ang = np.abs(ang - ang[0])                     # direction follows the winding
    assert np.allclose(ang / (2 * np.pi), arc_fraction(V, loop), atol=1e-12)
    # Every vertex inside the closed unit disk, interior ones strictly.
    inner = np.setdiff1d(np.arange(len(V)), loop)
    assert np.all(np.hypot(*res.uv[inner].T) < 1.0)


def test_square_boundary_on_sides_by_arc_length():
    V, F, loop = load_disk("19.stl")
    res = harmonic(V, F, loop, boundary="square")
    uv = res.uv[loop]
    on_side = np.minimum.reduce([np.abs(uv[:, 0]), np.abs(uv[:, 0] - 1), np.abs(uv[:, 1]),
                                 np.abs(uv[:, 1] - 1)])
    assert np.all(on_side < 1e-12)
    assert np.all((uv >= -1e-12) & (uv <= 1 + 1e-12))
    # The 4 corners are boundary vertices; along each side UV spacing follows 3D arc length.
    corners = np.flatnonzero(np.all(np.isclose(uv, np.round(uv), atol=1e-12), axis=1))
    assert len(corners) == 4
    seg3 = np.linalg.norm(V[np.roll(loop, -1)] - V[loop], axis=1)
    seg2 = np.linalg.norm(np.roll(uv, -1, axis=0) - uv, axis=1)
    side = np.searchsorted(corners, np.arange(len(loop)), side="right") % 4
    for s in range(4):  # 4 sides
        m = side == s
        ratio = seg2[m] / seg3[m]
        assert np.allclose(ratio, ratio[0], rtol=1e-9)


def test_planar_square_maps_affinely():
    """Cotangent weights reproduce linear functions: a flat square grid maps exactly."""
    n, size = 17, 40.0
    V, F = plane(size, n)
    loop = grid_loop(n, n)
    res = harmonic(V, F, loop, boundary="square")
    expect = (V[:, :2] + size / 2) / size
    assert np.abs(res.uv - expect).max() < 1e-12
    assert res.angle_distortion_p95 < 1e-8
    assert res.method == "harmonic-cotan" and res.flipped == 0


def test_planar_disk_is_nearly_conformal():
    V, F = sphere_cap(30.0, 50.0, 30)
    V = V.copy()
    V[:, 2] = 0.0                                   # a flat disk, irregular triangles
    loop = loops_by_walking(F)[0]
    res = harmonic(V, F, loop)
    assert res.angle_distortion_p95 < 1.0
    scale = np.hypot(*V[loop, :2].T).mean()
    rot = np.arctan2(V[loop[0], 1], V[loop[0], 0])
    c, s = np.cos(rot), np.sin(rot)
    expect = V[:, :2] @ np.array([[c, -s], [s, c]]) / scale
    assert np.abs(res.uv - expect).max() < 0.02


def test_square_corners_at_sharp_turns():
    """A rectangle whose loop does not start at a corner still puts corners on its corners."""
    nx, ny = 13, 5
    x, y = np.meshgrid(np.linspace(0, 60, nx), np.linspace(0, 10, ny))
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(nx * ny)])
    F = grid_faces(nx, ny)
    loop = np.roll(grid_loop(nx, ny), -5)
    res = harmonic(V, F, loop, boundary="square")
    corner_ids = [0, nx - 1, nx * ny - 1, nx * (ny - 1)]
    assert np.allclose(np.sort(res.uv[corner_ids], axis=0),
                       np.sort(np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]]), axis=0))
    assert res.flipped == 0


def test_square_corners_at_quarter_arcs_without_sharp_turns():
    th = 2 * np.pi * np.arange(40) / 40
    P = np.column_stack([np.cos(th), np.sin(th), np.zeros(40)])
    assert np.array_equal(square_corners(P), [0, 10, 20, 30])
    # A clear corner set wins over the arc-length rule.
    sq = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2], [2, 2], [1, 2], [0, 2],
                   [0, 1.0]])
    P = np.column_stack([np.roll(sq, -1, axis=0), np.zeros(10)])
    assert np.array_equal(square_corners(P), [2, 4, 7, 9])


def test_hole_stays_free():
    V, F, loop, _ = grid_with_hole()
    res = harmonic(V, F, loop)
    assert res.flipped == 0 and res.method == "harmonic-cotan"
    # Hole vertices are unknowns too: their rows satisfy the Laplace equation.
    assert relative_residual(V, F, res.uv, loop) < 1e-9


def fan_that_flips():
    """A fan with very obtuse triangles: the cotangent map folds its centre vertex."""
    ang = np.array([0.97, 1.0, 3.59, 4.24, 5.98])
    r = np.array([0.53, 0.19, 0.73, 0.31, 0.18])
    ring = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
    V = np.column_stack([np.vstack([[0.0, 0.0], ring]), np.zeros(6)])
    F = np.array([[0, 1 + i, 1 + (i + 1) % 5] for i in range(5)], dtype=np.int64)
    return V, F, np.arange(1, 6, dtype=np.int64)


def test_meanvalue_fallback_removes_flips():
    V, F, loop = fan_that_flips()
    assert np.degrees(corner_angles(V, F)).max() > 170
    # The premise: the cotangent solution flips a triangle.
    L = cotan_laplacian(V, F).toarray()
    ub = boundary_positions(V, loop)
    u0 = np.linalg.solve(L[:1, :1], -L[:1, 1:] @ ub)
    uv = np.vstack([u0, ub])
    assert np.count_nonzero(signed_areas_2d(uv, F) < 0) > 0
    res = harmonic(V, F, loop)
    assert res.fallback and res.method == "harmonic-meanvalue"
    assert res.flipped == 0
    assert np.all(signed_areas_2d(res.uv, F) > 0)


def test_meanvalue_reproduces_planar_vertices():
    """Mean-value weights have linear precision on planar meshes (Floater)."""
    V, F = sphere_cap(30.0, 50.0, 12)
    V = V.copy()
    V[:, 2] = 0.0
    Lm = meanvalue_laplacian(V, F)
    inner = np.setdiff1d(np.arange(len(V)), loops_by_walking(F)[0])
    r = (Lm @ V[:, :2])[inner]
    assert np.abs(r).max() < 1e-9 * np.abs(Lm).max() * np.abs(V).max()


def test_reversed_loop_keeps_orientation():
    V, F, loop = load_disk("nefertiti.off")
    a = harmonic(V, F, loop)
    b = harmonic(V, F, loop[::-1].copy())
    assert a.flipped == b.flipped == 0


def test_bad_arguments_raise():
    V, F, loop = fan_that_flips()
    with pytest.raises(ConfigError, match="boundary"):
        harmonic(V, F, loop, boundary="hexagon")
    with pytest.raises(MeshError, match="loop"):
        harmonic(V, F, np.array([1, 2]))
    with pytest.raises(MeshError, match="loop"):
        harmonic(V, F, np.array([1, 2, 2, 3]))


def test_disconnected_part_raises():
    V, F, loop = fan_that_flips()
    V2 = np.vstack([V, V + [5.0, 0, 0]])
    F2 = np.vstack([F, F + len(V)])
    with pytest.raises(MeshError, match="not connected"):
        harmonic(V2, F2, loop, solver="scipy")


def test_solvers_agree():
    V, F, loop = load_disk("camelhead.off")
    runs = {s: harmonic(V, F, loop, solver=s) for s in ("libigl", "cholespy", "scipy")}
    assert [r.solver for r in runs.values()] == ["libigl", "cholespy", "scipy-superlu"]
    assert harmonic(V, F, loop).solver == "libigl"
    for r in runs.values():
        assert np.abs(r.uv - runs["scipy"].uv).max() < 1e-10


# ----------------------------------------------------------------------------- surface map


@pytest.mark.parametrize("name", ["19.stl", "camelhead.off"])
def test_vertex_uv_maps_back_to_vertex(name):
    V, F, loop = load_disk(name)
    res = harmonic(V, F, loop)
    sm = SurfaceMap(V, F, res.uv, loops=[loop])
    P, face, bary, inside = sm.to_3d(res.uv)
    assert inside.all()
    assert np.abs(P - V).max() < 1e-9 * np.abs(V).max()


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 0.999), st.floats(0.0, 2 * np.pi))
def test_round_trip_uv_bary_uv(r, th):
    *_, sm = cap_map()
    uv = np.array([[r * np.cos(th), r * np.sin(th)]])
    face, bary = sm.locate(uv)
    assert face[0] >= 0
    assert np.all(bary >= -1e-9) and abs(bary.sum() - 1) < 1e-12
    assert np.abs(sm.to_uv(face, bary) - uv).max() < 1e-9


def test_round_trip_many_points_both_engines():
    *_, sm = cap_map()
    rng = np.random.default_rng(3)
    uv = rng.uniform(-1.05, 1.05, (20000, 2))
    f1, b1 = sm.locate(uv)
    sm2 = SurfaceMap(sm.V, sm.F, sm.UV, engine="numpy")
    f2, b2 = sm2.locate(uv)
    ins = f1 >= 0
    assert np.array_equal(ins, f2 >= 0)
    assert np.abs(sm.to_uv(f1[ins], b1[ins]) - uv[ins]).max() < 1e-9
    assert np.abs(sm.to_uv(f2[ins], b2[ins]) - uv[ins]).max() < 1e-9
    # Inside the polygon of the boundary vertices means inside the domain.
    r = np.hypot(uv[:, 0], uv[:, 1])
    k = len(sm.boundary_uv[0])
    assert np.all(ins[r < np.cos(np.pi / k) - 1e-9])
    assert not np.any(ins[r > 1.0 + 1e-9])


def test_outside_and_hole_points_are_outside():
    V, F, loop, hole = grid_with_hole()
    sm = SurfaceMap(V, F, V[:, :2])
    pts = np.array([[0.0, 0.0], [0.5 * hole, -0.3 * hole], [10.5, 0.0], [0.0, -10.0001],
                    [np.nan, 0.0], [1e9, 1e9]])
    face, bary = sm.locate(pts)
    assert np.all(face == -1) and np.all(np.isnan(bary))
    P, face, bary, inside = sm.to_3d(pts)
    assert not inside.any() and np.all(np.isnan(P))
    assert len(sm.boundary_uv) == 2
    outer, inner = sm.boundary_uv
    assert polygon_area(outer) > 0 > polygon_area(inner)   # domain on the left


def test_points_on_edges_and_vertices_are_found():
    V, F, loop, _ = grid_with_hole()
    sm = SurfaceMap(V, F, V[:, :2])
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    mids = 0.5 * (V[e[:, 0], :2] + V[e[:, 1], :2])
    pts = np.vstack([mids, V[np.unique(F), :2]])
    face, bary = sm.locate(pts)
    assert np.all(face >= 0)
    assert np.abs(sm.to_uv(face, bary) - pts).max() < 1e-12


def test_points_beyond_boundary_edges_are_outside():
    *_, sm = cap_map()
    B = sm.boundary_uv[0]                          # counter-clockwise: outside is to the right
    A, C = B, np.roll(B, -1, axis=0)
    mid = 0.5 * (A + C)
    d = C - A
    out_n = np.column_stack([d[:, 1], -d[:, 0]]) / np.linalg.norm(d, axis=1, keepdims=True)
    face, _ = sm.locate(mid + 1e-6 * out_n)
    assert np.all(face == -1)
    face, _ = sm.locate(mid)
    assert np.all(face >= 0)
    face, _ = sm.locate(mid - 1e-6 * out_n)
    assert np.all(face >= 0)


def test_boundary_loops_match_walk():
    V, F, loop = load_disk("nefertiti.off")
    res = harmonic(V, F, loop)
    sm = SurfaceMap(V, F, res.uv)
    mine = sm.boundary_loops[0]
    walked = loops_by_walking(F)[0]
    k = int(np.flatnonzero(mine == walked[0])[0])
    assert np.array_equal(np.roll(mine, -k), walked)
    assert np.allclose(sm.boundary_uv[0], res.uv[mine])
    given_ = SurfaceMap(V, F, res.uv, loops=[loop])
    assert np.array_equal(given_.boundary_loops[0], loop)


def test_push_then_pull_returns_tangent():
    V, F, loop, res, sm = cap_map()
    rng = np.random.default_rng(5)
    face = rng.integers(0, len(F), 5000)
    n = np.cross(V[F[face, 1]] - V[F[face, 0]], V[F[face, 2]] - V[F[face, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = rng.normal(size=(5000, 3))
    t = v - np.einsum("md,md->m", v, n)[:, None] * n
    uv = sm.push_to_uv(face, t)
    assert np.abs(sm.pull_to_3d(face, uv) - t).max() < 1e-9 * np.abs(t).max()
    # The normal part is dropped by the push-forward.
    assert np.abs(sm.push_to_uv(face, v) - uv).max() < 1e-9
    w = rng.normal(size=(5000, 2))
    assert np.abs(sm.push_to_uv(face, sm.pull_to_3d(face, w)) - w).max() < 1e-9


def test_push_forward_on_affine_plane():
    """A tilted plane mapped by UV = M (x, y) + c: every Jacobian is M [e1 e2]^T."""
    rng = np.random.default_rng(7)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    e1, e2 = Q[:, 0], Q[:, 1]
    x, y = np.meshgrid(np.linspace(0, 10, 9), np.linspace(0, 7, 8))
    xy = np.column_stack([x.ravel(), y.ravel()])
    V = np.array([3.0, -1.0, 2.0]) + xy[:, :1] * e1 + xy[:, 1:] * e2
    F = grid_faces(9, 8)
    M = np.array([[0.7, 0.2], [-0.1, 0.4]])
    UV = xy @ M.T + [0.3, 0.5]
    sm = SurfaceMap(V, F, UV)
    J = M @ np.vstack([e1, e2])
    assert np.abs(sm.jacobians - J).max() < 1e-12
    assert np.abs(sm.jacobians_inv - np.column_stack([e1, e2]) @ np.linalg.inv(M)).max() < 1e-12
    face = np.arange(len(F))
    t = np.outer(np.ones(len(F)), 2 * e1 - 3 * e2)
    assert np.allclose(sm.push_to_uv(face, t), M @ [2.0, -3.0], atol=1e-12)


def test_normals_on_sphere_cap():
    V, F, loop, res, sm = cap_map()
    rng = np.random.default_rng(2)
    th = rng.uniform(0, 2 * np.pi, 3000)
    r = np.sqrt(rng.uniform(0, 0.95, 3000))
    P, face, bary, inside = sm.to_3d(np.column_stack([r * np.cos(th), r * np.sin(th)]))
    assert inside.all()
    n = sm.normals_at(face, bary)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    radial = P / np.linalg.norm(P, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(np.einsum("md,md->m", n, radial), -1, 1))).max() < 1.0
    # Points stay on the sphere up to the chord error of the mesh.
    assert np.abs(np.linalg.norm(P, axis=1) - 30.0).max() < 0.05


def test_nearest_inside_projects_onto_boundary():
    V, F, loop, res, sm = cap_map()
    rng = np.random.default_rng(4)
    th = rng.uniform(0, 2 * np.pi, 500)
    out = 1.02 * np.column_stack([np.cos(th), np.sin(th)])
    uv_in, face, bary = sm.nearest_inside(out)
    assert np.all(face >= 0)
    assert np.abs(sm.to_uv(face, bary) - uv_in).max() < 1e-12
    assert np.all(np.hypot(*uv_in.T) <= 1.0 + 1e-12)
    assert np.all(np.linalg.norm(uv_in - out, axis=1) < 0.021 + 1e-3)
    inside_pt = np.array([[0.1, 0.2]])
    same, f, _ = sm.nearest_inside(inside_pt)
    assert np.array_equal(same, inside_pt) and f[0] >= 0


def test_surface_map_rejects_bad_uv():
    V, F, loop = fan_that_flips()
    with pytest.raises(MeshError, match="UV"):
        SurfaceMap(V, F, np.zeros((3, 2)))


def _jittered_disk(n: int = 40, seed: int = 5):
    """A wavy grid with jittered vertices in shuffled order: obtuse corners, negative
    cotangent weights and rows in no particular order."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 30.0, n)
    X, Y = np.meshgrid(x, x)
    Z = 2.0 * np.sin(X / 7.0) * np.cos(Y / 5.0)
    V = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    V[:, :2] += rng.uniform(-0.3, 0.3, (len(V), 2)) * (x[1] - x[0])
    F = grid_faces(n, n).astype(np.int64)
    perm = rng.permutation(len(V))
    inv = np.argsort(perm)
    return V[perm], inv[F]


def test_compiled_cotan_system_equals_sliced_laplacian(monkeypatch):
    """The directly assembled Dirichlet system is the one sliced out of cotan_laplacian, and
    exactly symmetric (its CSR arrays serve as CSC)."""
    V, F = _jittered_disk()
    loop = max(boundary_loops(F, len(V)), key=len)
    fixed_uv = boundary_positions(V, loop)
    free = np.setdiff1d(np.arange(len(V)), loop)
    A0, r0 = dirichlet_system(cotan_laplacian(V, F), loop, fixed_uv, free)
    assert (cotan_laplacian(V, F).data > 0).sum() > len(V)   # some negative weights
    monkeypatch.setattr(_jit, "NUMBA_MIN", 1)
    A, r = cotan_system(V, F, loop, fixed_uv, free)
    assert A.shape == A0.shape and A.nnz == A0.nnz
    assert abs(A - A0).max() <= 1e-12 * abs(A0).max()
    assert np.abs(r - r0).max() <= 1e-12 * np.abs(r0).max()
    assert abs(A - A.T).max() == 0.0
    X, _ = solve_spd(A, r, "auto")
    X0, _ = solve_spd(A0, r0, "scipy")
    assert np.abs(X - X0).max() < 1e-9


def test_compiled_angle_distortion_equals_numpy(monkeypatch):
    V, F = _jittered_disk()
    loop = max(boundary_loops(F, len(V)), key=len)
    uv = harmonic(V, F, loop).uv
    a = angle_distortion_p95(V, F, uv)
    monkeypatch.setattr(_jit, "NUMBA_MIN", 1)
    b = angle_distortion_p95(V, F, uv)
    assert a > 0.5 and abs(a - b) < 1e-9
