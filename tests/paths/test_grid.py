"""TFI grids: eq 2.7 (the grid passes through its curves), no folded cells, H-grid coverage."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from shapely.geometry import LinearRing, Point
from matplotlib.path import Path

from ofdpath.paths import grid as G
from ofdpath.errors import ConfigError


def _smooth_map(xi, eta):
    xi, eta = np.broadcast_arrays(np.asarray(xi, float), np.asarray(eta, float))
    u = 3 * xi + 0.4 * np.sin(2 * eta) + 0.2 * xi * eta ** 2
    v = 2 * eta + 0.3 * np.cos(3 * xi) - 0.1 * xi ** 2
    return np.stack([u, v], -1)


@pytest.mark.parametrize("blending", ["linear", "lagrange"])
@pytest.mark.parametrize("nx,ne", [(2, 2), (3, 2), (4, 3)])
def test_tfi_reproduces_its_curves(blending, nx, ne):
    xn = np.sort(np.concatenate([[0, 1], np.linspace(0.2, 0.8, nx - 2)]))
    en = np.sort(np.concatenate([[0, 1], np.linspace(0.3, 0.7, ne - 2)]))
    T = [lambda e, x=x: _smooth_map(x, e) for x in xn]
    R = [lambda x, e=e: _smooth_map(x, e) for e in en]
    s = np.linspace(0, 1, 37)
    for p, x in enumerate(xn):      # F(ξ_p, η) = T_p(η)
        got = G.tfi(np.full_like(s, x), s, T, R, xi_nodes=xn, eta_nodes=en, blending=blending)
        assert np.allclose(got, T[p](s), atol=1e-12)
    for k, e in enumerate(en):      # F(ξ, η_k) = R_k(ξ)
        got = G.tfi(s, np.full_like(s, e), T, R, xi_nodes=xn, eta_nodes=en, blending=blending)
        assert np.allclose(got, R[k](s), atol=1e-12)


def test_lagrange_tfi_is_exact_for_polynomials_in_xi():
    # Degree-2 in ξ with three T curves: Lagrange blending reproduces the map everywhere.
    def f(xi, eta):
        xi, eta = np.broadcast_arrays(np.asarray(xi, float), np.asarray(eta, float))
        return np.stack([xi ** 2 + np.sin(eta), xi * np.cos(eta)], -1)
    xn = [0.0, 0.5, 1.0]
    T = [lambda e, x=x: f(x, e) for x in xn]
    R = [lambda x: f(x, 0.0), lambda x: f(x, 1.0)]
    xi, eta = np.meshgrid(np.linspace(0, 1, 11), np.linspace(0, 1, 13))
    assert np.allclose(G.tfi(xi, eta, T, R, xi_nodes=xn, blending="lagrange"), f(xi, eta),
                       atol=1e-12)


def _star(n=400, k=5, depth=0.35, r=10.0, c=(1.0, -2.0)):
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rr = r * (1 - depth * 0.5 * (1 + np.cos(k * phi)))
    return np.column_stack([c[0] + rr * np.cos(phi), c[1] + rr * np.sin(phi)])


def _ellipse(n=300, a=20.0, b=8.0):
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([a * np.cos(phi), b * np.sin(phi)])


@pytest.mark.parametrize("loop,centre", [(_ellipse(), (3.0, 1.0)), (_star(), (1.0, -2.0)),
                                         (_star()[::-1], (1.5, -1.0))])
def test_o_grid_boundary_and_no_fold(loop, centre):
    g = G.o_grid(centre, loop, 41, 361)
    assert np.allclose(g.uv[0], centre)                        # T_0 = O_R
    assert np.allclose(g.uv[:, 0], g.uv[:, -1])                # the cut: R_0 = R_1
    # T_1 is the boundary: every outer node lies on the loop polygon.
    ring = LinearRing(loop)
    assert max(ring.distance(Point(p)) for p in g.uv[-1]) < 1e-9
    assert np.all(G.jacobian(g) > 0)


def test_o_grid_arclength_parametrisation_follows_the_loop():
    loop = _star()
    g = G.o_grid((1.0, -2.0), loop, 5, 801, param="arclength")
    seg = np.linalg.norm(np.diff(g.uv[-1], axis=0), axis=1)
    assert seg.max() / seg.min() < 1.05                        # equal arc-length steps
    assert np.all(G.jacobian(g) > 0)


def test_angle_param_refuses_non_star_domain():
    # A C-shaped outline seen from a point in its mouth is not star-shaped.
    phi = np.linspace(0.3, 2 * np.pi - 0.3, 200)
    outer = np.column_stack([10 * np.cos(phi), 10 * np.sin(phi)])
    inner = np.column_stack([5 * np.cos(phi[::-1]), 5 * np.sin(phi[::-1])])
    loop = np.vstack([outer, inner])
    with pytest.raises(ConfigError, match="star-shaped"):
        G.o_grid((-7.5, 0.0), loop, 5, 5, param="angle")
    g = G.o_grid((-7.5, 0.0), loop, 5, 65)                     # auto falls back to arc length
    assert g.uv.shape == (5, 65, 2)


@settings(max_examples=25, deadline=None)
@given(alpha=st.floats(-180, 180), shape=st.sampled_from(["ellipse", "star"]))
def test_h_grid_covers_the_domain_without_fold(alpha, shape):
    loop = _ellipse() if shape == "ellipse" else _star()
    g = G.h_grid(loop, alpha, 17, 23)
    assert np.all(G.jacobian(g) > 0)
    # The lines η = const run along α.
    d = g.uv[-1, 5] - g.uv[0, 5]
    a = np.radians(alpha)
    assert abs(d[0] * np.sin(a) - d[1] * np.cos(a)) < 1e-9 * np.linalg.norm(d)
    assert d @ np.array([np.cos(a), np.sin(a)]) > 0
    # Every boundary point lies in the box (the grid covers the domain).
    box = Path(np.array([g.uv[0, 0], g.uv[-1, 0], g.uv[-1, -1], g.uv[0, -1]]))
    assert box.contains_points(loop, radius=1e-6).all() or \
        box.contains_points(loop, radius=-1e-6).all()


def test_c_grid_reproduces_the_sector():
    loop = _ellipse()
    g = G.c_grid((0.0, 0.0), loop, 9, 33, start_deg=30.0, end_deg=150.0)
    ang = np.degrees(np.arctan2(g.uv[-1, :, 1], g.uv[-1, :, 0]))
    assert np.isclose(ang[0], 30.0) and np.isclose(ang[-1], 150.0)
    assert np.all(G.jacobian(g) > 0)


def test_bad_inputs_name_the_option():
    with pytest.raises(ConfigError, match="boundary_uv"):
        G.o_grid((0, 0), np.zeros((2, 2)), 5, 5)
    with pytest.raises(ConfigError, match="n_eta"):
        G.o_grid((0, 0), _ellipse(), 5, 1)
    with pytest.raises(ConfigError, match="--angle"):
        G.h_grid(_ellipse(), float("nan"))
