"""Curvature on analytic surfaces with known answers, identities and a rigid-motion property."""

from __future__ import annotations

import doctest

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial import Delaunay

from ofdpath import _jit
from ofdpath.errors import MeshError
from ofdpath.geom import vertex_normals
from ofdpath.surface import curvature
from ofdpath.surface.builtin import cylinder_patch, grid_faces, height_field, plane, sphere_cap
from ofdpath.surface.curvature import (Curvature, fitted_normals, interpolate, normal_curvature,
                                       principal_curvature, shape_tensor)

COS3 = np.cos(np.radians(3.0))


# ----------------------------------------------------------------------------- helpers

def interior(V, F, rings: int = 2):
    """Vertices at least ``rings`` edges away from the boundary."""
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    near = np.zeros(len(V), bool)
    near[u[c == 1].ravel()] = True
    for _ in range(rings):
        grow = near.copy()
        grow[u[near[u[:, 0]], 1]] = True
        grow[u[near[u[:, 1]], 0]] = True
        near = grow
    return ~near


def rel_err(k, exact):
    return np.abs(k / exact - 1.0)


def wind_up(V, F):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    F = F.copy()
    F[n[:, 2] < 0] = F[n[:, 2] < 0][:, ::-1]
    return F


def random_sphere_cap(radius=20.0, n_pts=3000, disk=10.0, seed=2):
    """Random points + Delaunay in a disk, lifted onto a sphere (outside, seen from +Z)."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(-1, 1, (2 * n_pts, 2))
    P = P[(P ** 2).sum(1) < 0.97][:n_pts]
    th = np.linspace(0, 2 * np.pi, 150, endpoint=False)
    P = np.vstack([P, np.column_stack([np.cos(th), np.sin(th)])]) * disk
    F = Delaunay(P).simplices.astype(np.int64)
    V = np.column_stack([P, np.sqrt(radius ** 2 - (P ** 2).sum(1))])
    return V, wind_up(V, F)


def rotation(q):
    q = np.asarray(q, float)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def check_frame(c: Curvature):
    """Invariants every result must satisfy."""
    assert np.all(c.k1 >= c.k2)
    for d in (c.d1, c.d2, c.normal):
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.allclose((c.d1 * c.d2).sum(1), 0.0, atol=1e-12)
    assert np.allclose((c.d1 * c.normal).sum(1), 0.0, atol=1e-12)
    assert np.allclose((c.d2 * c.normal).sum(1), 0.0, atol=1e-12)
    assert np.allclose(np.cross(c.normal, c.d1), c.d2, atol=1e-12)


# ----------------------------------------------------------------------------- analytic surfaces

def test_sphere_outside_is_convex_minus_one_over_r():
    V, F = sphere_cap(radius=20.0, half_angle_deg=40.0, n_rings=40)
    c = principal_curvature(V, F)
    check_frame(c)
    m = interior(V, F)
    assert rel_err(c.k1[m], -0.05).max() < 0.02
    assert rel_err(c.k2[m], -0.05).max() < 0.02
    assert np.all(c.normal[:, 2] > 0)  # the winding faces +Z
    assert np.all(np.isfinite(c.k1)) and np.all(np.isfinite(c.k2))  # boundary too


def test_bowl_inside_is_concave_positive():
    V, F = sphere_cap(radius=20.0, n_rings=30, concave=True)
    c = principal_curvature(V, F)
    m = interior(V, F)
    assert np.all(c.k2[m] > 0)
    assert rel_err(c.k1[m], 0.05).max() < 0.02
    assert rel_err(c.k2[m], 0.05).max() < 0.02


@pytest.mark.parametrize("axis", ["x", "y"])
def test_cylinder_values_and_directions(axis):
    V, F = cylinder_patch(radius=10.0, axis=axis)
    c = principal_curvature(V, F)
    check_frame(c)
    m = interior(V, F)
    ax = np.array([1.0, 0, 0]) if axis == "x" else np.array([0, 1.0, 0])
    assert np.abs(c.k1[m]).max() < 0.02 * 0.1
    assert rel_err(c.k2[m], -0.1).max() < 0.02
    # d1 along the axis, d2 along the circumference (perpendicular to the axis and normal).
    circ = np.cross(c.normal, ax)
    circ /= np.linalg.norm(circ, axis=1)[:, None]
    assert np.abs(c.d1[m] @ ax).min() > COS3
    assert np.abs((c.d2[m] * circ[m]).sum(1)).min() > COS3


def test_half_pipe_inside_is_concave_across():
    V, F = cylinder_patch(radius=10.0, concave=True)
    c = principal_curvature(V, F)
    m = interior(V, F)
    assert rel_err(c.k1[m], 0.1).max() < 0.02
    assert np.abs(c.k2[m]).max() < 0.002
    assert np.abs(c.d2[m, 0]).min() > COS3  # the straight direction is the minimum


def test_saddle_near_origin():
    R = 50.0
    V, F = height_field(lambda x, y: (x ** 2 - y ** 2) / (2 * R), (-10, 10), (-10, 10), 41, 41)
    c = principal_curvature(V, F)
    near = np.linalg.norm(V[:, :2], axis=1) < 2.0
    assert near.sum() >= 9
    assert rel_err(c.k1[near], 1 / R).max() < 0.02
    assert rel_err(c.k2[near], -1 / R).max() < 0.02
    # Concave along x (the parabola opens toward the tool), convex along y.
    assert np.abs(c.d1[near, 0]).min() > COS3
    assert np.abs(c.d2[near, 1]).min() > COS3


def test_plane_is_flat():
    V, F = plane(size=50.0, n=21)
    c = principal_curvature(V, F)
    check_frame(c)
    assert np.abs(c.k1).max() < 1e-12 and np.abs(c.k2).max() < 1e-12
    assert np.allclose(c.normal, [0, 0, 1], atol=1e-12)


def test_tilted_plane_with_jitter_is_flat():
    rng = np.random.default_rng(5)
    V, F = plane(size=20.0, n=21)
    V[:, :2] += rng.uniform(-0.2, 0.2, (len(V), 2))
    Rm = rotation([0.9, 0.3, -0.2, 0.1])
    c = principal_curvature(V @ Rm.T + [5.0, -3.0, 100.0], F)
    assert np.abs(c.k1).max() < 1e-9 and np.abs(c.k2).max() < 1e-9


# ----------------------------------------------------------------------------- irregular meshes

def test_jittered_sphere_within_five_percent():
    R = 20.0
    V, F = sphere_cap(radius=R, half_angle_deg=40.0, n_rings=30)
    rng = np.random.default_rng(0)
    m = interior(V, F, rings=1)
    spacing = R * np.radians(40.0) / 30
    n = V / R
    d = rng.uniform(-1, 1, V.shape)
    d -= (d * n).sum(1)[:, None] * n
    d *= 0.3 * spacing / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
    V = V + np.where(m[:, None], d, 0.0)
    V *= R / np.linalg.norm(V, axis=1)[:, None]  # back onto the sphere
    c = principal_curvature(V, F)
    mi = interior(V, F)
    assert rel_err(c.k1[mi], -1 / R).max() < 0.05
    assert rel_err(c.k2[mi], -1 / R).max() < 0.05


def test_jittered_cylinder_within_five_percent():
    rho = 10.0
    V, F = cylinder_patch(radius=rho, length=40.0, half_angle_deg=60.0, n_around=61, n_along=81)
    rng = np.random.default_rng(1)
    m = interior(V, F, rings=1)
    a, s = np.arctan2(V[:, 1], V[:, 2]), V[:, 0].copy()
    a[m] += rng.uniform(-0.3, 0.3, m.sum()) * np.radians(120.0) / 60
    s[m] += rng.uniform(-0.3, 0.3, m.sum()) * 40.0 / 80
    V = np.column_stack([s, rho * np.sin(a), rho * np.cos(a)])
    c = principal_curvature(V, F)
    mi = interior(V, F)
    assert np.abs(c.k1[mi]).max() < 0.05 / rho
    assert rel_err(c.k2[mi], -1 / rho).max() < 0.05
    assert np.abs(c.d1[mi, 0]).min() > COS3


def test_random_delaunay_sphere_cap():
    V, F = random_sphere_cap(radius=20.0)
    c = principal_curvature(V, F)
    check_frame(c)
    m = interior(V, F)
    assert rel_err(c.k1[m], -0.05).max() < 0.02
    assert rel_err(c.k2[m], -0.05).max() < 0.02


def test_fitted_normals_beat_area_weights_on_irregular_mesh():
    V, F = random_sphere_cap(radius=20.0, n_pts=1500)
    exact = V / 20.0
    m = interior(V, F)
    area = vertex_normals(V, F, weighting="area")
    fit = fitted_normals(V, F, vertex_normals(V, F, weighting="max"))
    err_area = np.degrees(np.arccos(np.clip((area * exact).sum(1), -1, 1)))[m]
    err_fit = np.degrees(np.arccos(np.clip((fit * exact).sum(1), -1, 1)))[m]
    assert err_fit.max() < 0.01
    assert err_fit.max() < err_area.max()


def test_smoothing_reduces_noise():
    R = 20.0
    V, F = sphere_cap(radius=R, n_rings=30)
    rng = np.random.default_rng(3)
    m = interior(V, F, rings=4)
    V = V * (1.0 + 1e-4 * rng.standard_normal(len(V)))[:, None]  # radial noise
    raw = principal_curvature(V, F)
    sm = principal_curvature(V, F, smooth=3)
    e_raw = np.median(np.abs(np.r_[raw.k1[m], raw.k2[m]] + 1 / R))
    e_sm = np.median(np.abs(np.r_[sm.k1[m], sm.k2[m]] + 1 / R))
    assert e_sm < 0.5 * e_raw
    check_frame(sm)


# ----------------------------------------------------------------------------- normals and sides

def test_given_normals_decide_the_side():
    V, F = cylinder_patch(radius=10.0)
    up = principal_curvature(V, F)
    flipped = principal_curvature(V, F, N=-vertex_normals(V, F, weighting="max"))
    assert np.allclose(flipped.normal, -up.normal)
    assert np.allclose(flipped.k1, -up.k2) and np.allclose(flipped.k2, -up.k1)
    # Reversing the winding without normals flips the side as well.
    rev = principal_curvature(V, F[:, ::-1])
    assert np.allclose(rev.k1, -up.k2) and np.allclose(rev.k2, -up.k1)


def test_trusted_exact_normals():
    V, F = random_sphere_cap(radius=20.0, n_pts=1000)
    c = principal_curvature(V, F, N=V / 20.0, trust_normals=True)
    assert np.allclose(c.normal, V / 20.0, atol=1e-12)
    assert np.allclose(c.k1, -0.05, rtol=1e-9) and np.allclose(c.k2, -0.05, rtol=1e-9)


# ----------------------------------------------------------------------------- normal curvature

def test_normal_curvature_euler_45_degrees_on_cylinder():
    V, F = cylinder_patch(radius=10.0)
    c = principal_curvature(V, F)
    m = interior(V, F)
    t45 = c.d1 + c.d2
    k45 = normal_curvature(c, t45)
    assert np.allclose(k45, 0.5 * (c.k1 + c.k2), atol=1e-15)
    assert rel_err(k45[m], -0.05).max() < 0.02
    # A fixed world direction at 45 deg to the axis, not unit and with a normal component.
    t = np.tile([1.0, 1.0, 0.0], (len(V), 1)) * 3.0 + 0.5 * c.normal
    tp = t - (t * c.normal).sum(1)[:, None] * c.normal
    tp /= np.linalg.norm(tp, axis=1)[:, None]
    cos2 = tp[:, 0] ** 2  # cos^2 of the angle to the axis within the tangent plane
    expected = -0.1 * (1 - cos2)
    assert np.allclose(normal_curvature(c, t)[m], expected[m], atol=0.002)
    # Along the principal directions it returns the principal curvatures.
    assert np.allclose(normal_curvature(c, -2.0 * c.d1), c.k1)
    assert np.allclose(normal_curvature(c, c.d2), c.k2)


def test_normal_curvature_of_normal_direction_is_nan():
    V, F = plane(size=10.0, n=5)
    c = principal_curvature(V, F)
    assert np.all(np.isnan(normal_curvature(c, c.normal)))
    with pytest.raises(MeshError, match="directions t"):
        normal_curvature(c, np.zeros((3, 3)))


def test_shape_tensor_identities():
    V, F = height_field(lambda x, y: 0.01 * x ** 2 - 0.03 * x * y + 0.002 * y ** 3,
                        (-10, 10), (-10, 10), 21, 21)
    c = principal_curvature(V, F)
    T = shape_tensor(c)
    assert T.shape == (len(V), 3, 3)
    assert np.allclose(T, np.transpose(T, (0, 2, 1)))
    assert np.allclose(np.einsum("nij,nj->ni", T, c.normal), 0.0, atol=1e-15)
    rng = np.random.default_rng(0)
    t = rng.standard_normal(V.shape)
    tp = t - (t * c.normal).sum(1)[:, None] * c.normal
    tp /= np.linalg.norm(tp, axis=1)[:, None]
    assert np.allclose(np.einsum("ni,nij,nj->n", tp, T, tp), normal_curvature(c, t))
    assert np.allclose(np.trace(T, axis1=1, axis2=2), c.k1 + c.k2)


# ----------------------------------------------------------------------------- inside faces

def test_interpolate_at_corners_matches_vertices():
    V, F = height_field(lambda x, y: 0.01 * x ** 2 - 0.02 * y ** 2 + 0.001 * x * y,
                        (-10, 10), (-10, 10), 15, 15)
    c = principal_curvature(V, F)
    rng = np.random.default_rng(1)
    face = rng.integers(0, len(F), 50)
    corner = rng.integers(0, 3, 50)
    bary = np.eye(3)[corner]
    t = rng.standard_normal((50, 3))
    v = F[face, corner]
    at_vertex = Curvature(c.k1[v], c.k2[v], c.d1[v], c.d2[v], c.normal[v])
    assert np.allclose(interpolate(c, F, face, bary, t), normal_curvature(at_vertex, t))


def test_interpolate_across_and_along_cylinder():
    V, F = cylinder_patch(radius=10.0)
    c = principal_curvature(V, F)
    mi = interior(V, F)
    good = np.flatnonzero(mi[F].all(axis=1))
    rng = np.random.default_rng(2)
    face = rng.choice(good, 200)
    b = rng.dirichlet([1, 1, 1], 200)
    P = np.einsum("kj,kjc->kc", b, V[F[face]])
    along = np.tile([1.0, 0.0, 0.0], (200, 1))
    across = np.column_stack([np.zeros(200), P[:, 2], -P[:, 1]])  # circumference at P
    assert np.abs(interpolate(c, F, face, b, along)).max() < 0.002
    assert rel_err(interpolate(c, F, face, b, across), -0.1).max() < 0.02
    out = interpolate(c, F, np.array([-1, face[0]]), b[:2], along[:2])
    assert np.isnan(out[0]) and np.isfinite(out[1])


def test_interpolate_on_sphere_any_direction():
    V, F = sphere_cap(radius=20.0, n_rings=20)
    c = principal_curvature(V, F)
    rng = np.random.default_rng(3)
    face = rng.integers(0, len(F), 300)
    b = rng.dirichlet([1, 1, 1], 300)
    k = interpolate(c, F, face, b, rng.standard_normal((300, 3)))
    inner = interior(V, F)[F[face]].all(axis=1)
    assert rel_err(k[inner], -0.05).max() < 0.02


# ----------------------------------------------------------------------------- rigid motion

_FREEFORM = height_field(lambda x, y: 3.0 * np.sin(x / 8.0) + 0.01 * y ** 2 + 0.005 * x * y,
                         (-15, 15), (-15, 15), 25, 25)
_REF = principal_curvature(*_FREEFORM)


@settings(max_examples=25, deadline=None)
@given(q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
           lambda q: np.linalg.norm(q) > 0.1),
       shift=st.lists(st.floats(-500, 500), min_size=3, max_size=3))
def test_rigid_motion_invariance(q, shift):
    V, F = _FREEFORM
    Rm = rotation(q)
    c = principal_curvature(V @ Rm.T + np.asarray(shift), F)
    scale = np.abs(_REF.k2).max()
    assert np.allclose(c.k1, _REF.k1, atol=1e-9 * scale)
    assert np.allclose(c.k2, _REF.k2, atol=1e-9 * scale)
    assert np.allclose(c.normal, _REF.normal @ Rm.T, atol=1e-9)
    distinct = (_REF.k1 - _REF.k2) > 1e-3 * scale
    for d, d_ref in ((c.d1, _REF.d1), (c.d2, _REF.d2)):
        dots = np.abs((d * (d_ref @ Rm.T)).sum(1))  # a direction's sign is arbitrary
        assert np.allclose(dots[distinct], 1.0, atol=1e-7)


# ----------------------------------------------------------------------------- cross-check, errors

def height_field_curvature(f, x, y, eps=1e-4):
    """Exact principal curvatures of z = f(x, y) seen from +Z (derivatives by central
    differences of the analytic function, error ~1e-7)."""
    fx = (f(x + eps, y) - f(x - eps, y)) / (2 * eps)
    fy = (f(x, y + eps) - f(x, y - eps)) / (2 * eps)
    fxx = (f(x + eps, y) - 2 * f(x, y) + f(x - eps, y)) / eps ** 2
    fyy = (f(x, y + eps) - 2 * f(x, y) + f(x, y - eps)) / eps ** 2
    fxy = (f(x + eps, y + eps) - f(x + eps, y - eps) - f(x - eps, y + eps)
           + f(x - eps, y - eps)) / (4 * eps ** 2)
    w = np.sqrt(1 + fx ** 2 + fy ** 2)
    first = np.stack([np.stack([1 + fx ** 2, fx * fy], -1),
                      np.stack([fx * fy, 1 + fy ** 2], -1)], -2)
    second = np.stack([np.stack([fxx, fxy], -1), np.stack([fxy, fyy], -1)], -2) / w[:, None, None]
    ev = np.linalg.eigvals(np.linalg.solve(first, second)).real
    return ev.max(axis=1), ev.min(axis=1)


def test_freeform_height_field_matches_analytic_and_converges():
    f = lambda x, y: 3.0 * np.sin(x / 8.0) + 0.01 * y ** 2 + 0.005 * x * y  # noqa: E731
    errs = []
    for nx in (25, 49):
        V, F = height_field(f, (-15, 15), (-15, 15), nx, nx)
        k1, k2 = height_field_curvature(f, V[:, 0], V[:, 1])
        c = principal_curvature(V, F)
        m = interior(V, F)
        scale = np.abs(np.r_[k1, k2]).max()
        errs.append(max(np.abs(c.k1 - k1)[m].max(), np.abs(c.k2 - k2)[m].max()) / scale)
    assert errs[0] < 0.02
    assert errs[1] < errs[0] / 3  # second order: halving the spacing quarters the error


def test_bad_input_names_the_array():
    V, F = plane(size=10.0, n=5)
    with pytest.raises(MeshError, match="vertices V"):
        principal_curvature(V[:, :2], F)
    bad = V.copy()
    bad[0, 0] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        principal_curvature(bad, F)
    with pytest.raises(MeshError, match="faces F"):
        principal_curvature(V, F + len(V))
    with pytest.raises(MeshError, match="faces F"):
        principal_curvature(V, F.astype(float))
    with pytest.raises(MeshError, match="normals N"):
        principal_curvature(V, F, N=np.ones((3, 3)))
    with pytest.raises(MeshError, match="smooth"):
        principal_curvature(V, F, smooth=-1)


def test_unused_vertex_and_degenerate_face():
    V, F = plane(size=10.0, n=5)
    V = np.vstack([V, [[100.0, 100.0, 100.0]]])
    F = np.vstack([F, [[0, 0, 1]], [[0, 1, 2]]])  # zero-area faces: collapsed, collinear
    c = principal_curvature(V * 1e6, F)
    assert np.all(np.isfinite(c.k1)) and np.all(np.isfinite(c.d1))
    assert c.k1[-1] == 0.0 and c.k2[-1] == 0.0
    assert np.abs(c.k1).max() < 1e-12


def test_docstring_examples():
    assert doctest.testmod(curvature).failed == 0


def test_compiled_fit_equals_numpy_fit(monkeypatch):
    """The compiled quadric fits (used from _jit.NUMBA_MIN vertices) give the numpy path's result:
    a jittered wavy grid, so both the fitted and the borrowed normals (valence-4 vertices)
    are exercised."""
    rng = np.random.default_rng(3)
    n = 90
    x = np.linspace(0, 60, n)
    X, Y = np.meshgrid(x, x)
    Z = 0.01 * (Y - 30) ** 2 + 2 * np.sin(X / 9) + 0.3 * np.sin(X * Y / 200)
    V = np.column_stack([X.ravel() + rng.normal(0, 0.25, X.size), Y.ravel(), Z.ravel()])
    F = grid_faces(n, n).astype(np.int64)
    # Zero-area faces (collapsed, collinear) weigh nothing in either path.
    V = np.vstack([V, [[70.0, 0.0, 0.0], [71.0, 0.0, 0.0], [72.0, 0.0, 0.0]]])
    F = np.vstack([F, [[0, 0, 1], [len(V) - 3, len(V) - 2, len(V) - 1]]])
    P = V[F]
    cosines = np.einsum("mij,mij->mi", np.roll(P, -1, 1) - P, np.roll(P, -2, 1) - P)
    assert (cosines < 0).any()   # obtuse corners: the Voronoi areas' other branch
    monkeypatch.setattr(_jit, "NUMBA_MIN", 10**12)
    a = curvature.principal_curvature(V, F)
    monkeypatch.setattr(_jit, "NUMBA_MIN", 1)
    b = curvature.principal_curvature(V, F)
    for k in ("k1", "k2", "normal", "d1", "d2"):
        da, db = getattr(a, k), getattr(b, k)
        if k in ("d1", "d2"):   # a direction's sign is arbitrary
            assert np.allclose(np.abs(np.sum(da * db, axis=-1)), 1.0, atol=1e-9)
        else:
            assert np.allclose(da, db, rtol=0, atol=1e-10), k
