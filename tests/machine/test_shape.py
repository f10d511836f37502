"""Cutter shapes: the contact -> tip rule, the profile across the feed, the strip width and
the lead rule, checked against closed forms and against the simulation of passes
(:func:`ofdpath.check.sweep.sweep_residuals`) on planes, cylinders and spheres."""

import math

import numpy as np
import pytest

from ofdpath.check.sweep import sweep_residuals
from ofdpath.config import ToolConfig, parse_tool
from ofdpath.errors import ConfigError
from ofdpath.machine import shape as S

BULL = ToolConfig(radius_mm=5.0, corner_radius_mm=1.0, shape="bullnose", scallop_mm=0.1)
FLAT = ToolConfig(radius_mm=3.0, shape="flat", scallop_mm=0.01)


def test_parse_tool_and_bad_tools():
    assert parse_tool("ball:2") == ("ball", 2.0, None)
    assert parse_tool("bullnose:5:1") == ("bullnose", 5.0, 1.0)
    assert parse_tool("FLAT:3") == ("flat", 3.0, None)
    for bad in ("cone:3", "bullnose:5", "ball:2:1", "flat:x", "ball:-1", "ball:nan", "ball"):
        with pytest.raises(ConfigError, match="--tool"):
            parse_tool(bad)
    with pytest.raises(ConfigError, match="smaller than the radius"):
        ToolConfig(radius_mm=2, corner_radius_mm=2, shape="bullnose")
    with pytest.raises(ConfigError, match="--tool-lead"):
        ToolConfig(radius_mm=5, corner_radius_mm=1, shape="bullnose", lead_min_deg=10,
                   lead_max_deg=5)
    assert ToolConfig(radius_mm=3, shape="flat").corner_radius_mm == 0.0
    assert ToolConfig(radius_mm=2).corner_radius_mm == 2.0


def test_flat_end_mill_plane_width_is_the_ellipse_and_near_s2_sin_over_8R():
    R, lam = 3.0, math.radians(5.0)
    for h in (0.002, 0.01, 0.05):
        s = float(S.plane_width(ToolConfig(radius_mm=R, shape="flat", scallop_mm=h), h, lam))
        exact = R * math.sin(lam) * (1 - math.sqrt(1 - (s / (2 * R)) ** 2))
        assert exact == pytest.approx(h, rel=1e-6)
        # The second-order rule s² sin λ / (8 R), within its own error.
        assert s * s * math.sin(lam) / (8 * R) == pytest.approx(h, rel=0.12)


def test_effective_radius_is_the_profile_curvature():
    lam = math.radians(4.0)
    t = np.array([1e-3, 2e-3])
    X, Z = S.profile(BULL, lam, t)
    # Curvature radius at the bottom from two close points: X² / (2 Z).
    assert X[0] ** 2 / (2 * Z[0]) == pytest.approx(float(S.effective_radius(BULL, lam)), rel=1e-3)
    assert float(S.effective_radius(BULL, lam)) == pytest.approx(4.0 / math.sin(lam) + 1.0)


def test_lead_rule_needs_more_lead_where_concave_and_none_fits_in_a_tight_groove():
    lo = math.radians(BULL.lead_min_deg)
    assert S.lead_for(BULL, 0.0, 0.0) == pytest.approx(lo)
    assert S.lead_for(BULL, -0.1, -0.1) == pytest.approx(lo)        # convex: the minimum
    l1 = float(S.lead_for(BULL, 0.02, 0.0))
    l2 = float(S.lead_for(BULL, 0.03, 0.0))
    assert lo < l1 < l2
    # Across: R_eff(λ) κ = margin exactly at the lead found.
    assert float(S.effective_radius(BULL, l2)) * 0.03 == pytest.approx(S.GOUGE_MARGIN, rel=1e-9)
    # Along: the heel, sin λ = a κ / m.
    l3 = float(S.lead_for(BULL, 0.0, 0.02))
    assert math.sin(l3) == pytest.approx(4.0 * 0.02 / S.GOUGE_MARGIN)
    assert np.isnan(S.lead_for(BULL, 0.5, 0.0))        # concave radius 2 mm < R_eff at 30°
    assert np.isnan(S.lead_for(BULL, 0.0, 0.9))        # the corner does not fit along


def test_tip_from_contact_puts_the_cutter_surface_on_the_point_with_its_normal():
    rng = np.random.default_rng(1)
    for tool in (BULL, FLAT, ToolConfig(radius_mm=2.0)):
        n = rng.normal(size=(50, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        f = np.cross(n, rng.normal(size=(50, 3)))
        lam = np.radians(rng.uniform(2, 20, 50))
        u = S.lead_axes(n, f, lam)
        cc = rng.normal(size=(50, 3)) * 10
        tip = S.tip_from_contact(tool, cc, n, u)
        for k in range(50):
            d0 = S.sdf(tool, cc[k:k + 1], tip[k], u[k])[0]
            assert abs(d0) < 1e-9
            # The normal points into the cutter: along it the point enters, against it leaves.
            eps = 1e-4
            inside = S.sdf(tool, (cc[k] + eps * n[k])[None], tip[k], u[k])[0]
            outside = S.sdf(tool, (cc[k] - eps * n[k])[None], tip[k], u[k])[0]
            if tool.corner_radius_mm > 0:     # a smooth contact: the normals agree
                assert inside == pytest.approx(-eps, rel=1e-2)
                assert outside == pytest.approx(eps, rel=1e-2)
            else:                              # a flat end mill touches with its rim edge
                assert inside < 0 < outside


def _passes(tool, surface, lam, s, n_pass=5, length=16.0, step=0.05):
    """Tips and axes of straight passes along x, ``s`` apart across (arc length on curved
    surfaces), on an analytic surface (cc, n) = surface(x, v)."""
    tips, axes = [], []
    x = np.arange(-length / 2, length / 2 + 1e-9, step)
    for k in range(-(n_pass // 2), n_pass // 2 + 1):
        cc, n, f = surface(x, np.full(len(x), k * s))
        u = S.lead_axes(n, f, np.full(len(x), lam))
        tips.append(S.tip_from_contact(tool, cc, n, u))
        axes.append(u)
    return np.vstack(tips), np.vstack(axes)


def _plane(x, v):
    cc = np.c_[x, v, np.zeros(len(x))]
    return cc, np.tile([0, 0, 1.0], (len(x), 1)), np.tile([1.0, 0, 0], (len(x), 1))


def _cylinder(rho, concave):
    """A cylinder along x of radius rho: convex (outside) or concave (inside); v = arc length."""
    def surf(x, v):
        th = v / rho
        if concave:
            cc = np.c_[x, rho * np.sin(th), rho - rho * np.cos(th)]
            n = np.c_[np.zeros(len(x)), -np.sin(th), np.cos(th)]
        else:
            cc = np.c_[x, rho * np.sin(th), rho * np.cos(th) - rho]
            n = np.c_[np.zeros(len(x)), np.sin(th), np.cos(th)]
        return cc, n, np.tile([1.0, 0, 0], (len(x), 1))
    return surf


def _max_between(tool, surface, tips, axes, s, gouge_mm=1e-6):
    v = np.linspace(0.0, s, 61)
    cc, n, _ = surface(np.zeros(61), v)
    r = sweep_residuals(cc, n, tips, axes, radius_mm=tool.radius_mm,
                        corner_mm=tool.corner_radius_mm, t_min_mm=-1.0, t_max_mm=2.0)
    assert np.isfinite(r).all() and r.min() > -gouge_mm      # no gouge on an exact surface
    return float(r.max())


def test_simulated_flat_end_mill_on_a_plane_matches_the_ellipse():
    lam = math.radians(5.0)
    tool = ToolConfig(radius_mm=3.0, shape="flat", scallop_mm=0.05)
    s = float(S.plane_width(tool, 0.05, lam))
    tips, axes = _passes(tool, _plane, lam, s)
    h = _max_between(tool, _plane, tips, axes, s)
    # The sampled sweep over-states by at most step sin λ / 2 (0.05 mm positions).
    assert 0.05 - 1e-4 <= h <= 0.05 + 0.05 * math.sin(lam)


def test_bullnose_with_a_vertical_axis_leaves_nothing_within_2a_and_the_corner_cusp_beyond():
    def vertical(tool, s):
        x = np.arange(-8, 8.001, 0.05)
        tips = np.vstack([np.c_[x, np.full(len(x), k * s), np.zeros(len(x))] for k in range(-2, 3)])
        return tips, np.tile([0, 0, 1.0], (len(tips), 1))
    a, rc = 4.0, 1.0
    tips, axes = vertical(BULL, 7.5)            # closer than 2 a = 8
    assert _max_between(BULL, _plane, tips, axes, 7.5) < 1e-3
    d = 9.2 - 2 * a                              # beyond: two corner circles d apart
    tips, axes = vertical(BULL, 9.2)
    assert _max_between(BULL, _plane, tips, axes, 9.2) == pytest.approx(
        rc - math.sqrt(rc * rc - (d / 2) ** 2), abs=2e-3)


def _held_passes(tool, surface, incl, beta, s, n_pass=5, length=16.0, step=0.05):
    """Like :func:`_passes` with the axis inclined by ``incl`` to the normal, leaning at
    ``beta`` from the feed (a held axis)."""
    tips, axes = [], []
    x = np.arange(-length / 2, length / 2 + 1e-9, step)
    for k in range(-(n_pass // 2), n_pass // 2 + 1):
        cc, n, f = surface(x, np.full(len(x), k * s))
        side = np.cross(n, f)
        u = math.cos(incl) * n + math.sin(incl) * (math.cos(beta) * f + math.sin(beta) * side)
        tips.append(S.tip_from_contact(tool, cc, n, u))
        axes.append(u)
    return np.vstack(tips), np.vstack(axes)


@pytest.mark.parametrize("surface, k_across", [
    (_plane, 0.0),
    (_cylinder(40.0, concave=False), -1 / 40.0),
    (_cylinder(60.0, concave=True), 1 / 60.0),
])
def test_strip_width_keeps_the_simulated_scallop_at_h_for_every_axis_of_the_band(surface, k_across):
    w, lam = S.strip_width(BULL, np.array([k_across]), np.array([0.0]))
    m = S.held_lead_margin()
    incl, beta = S.band_axes(float(lam[0]) + m, m, n=8)
    hs = []
    for i, b in zip(incl, beta):
        tips, axes = _held_passes(BULL, surface, float(i), float(b), float(w[0]))
        # Placed on the contact without the drop-cutter, an axis leaning aside on the
        # concave section touches a micrometre deep (the program's drop-cutter lifts it).
        hs.append(_max_between(BULL, surface, tips, axes, float(w[0]), gouge_mm=1e-3))
    # The width is the narrowest axis's: there the simulation meets h (second-order model,
    # within 15 %), elsewhere on the band it leaves less.
    assert max(hs) == pytest.approx(BULL.scallop_mm, rel=0.15)
    assert min(hs) < 0.9 * max(hs)


@pytest.mark.parametrize("incl_deg, beta_deg", [(0, 0), (3, 0), (8, 35), (15, 90), (30, 60)])
@pytest.mark.parametrize("tool, surface, k_across", [
    (BULL, _plane, 0.0),
    (BULL, _cylinder(40.0, concave=False), -1 / 40.0),
    (ToolConfig(radius_mm=3.0, shape="flat", scallop_mm=0.05), _plane, 0.0),
])
def test_fixed_axis_width_matches_the_simulated_scallop(tool, incl_deg, beta_deg, surface, k_across):
    i, b = math.radians(incl_deg), math.radians(beta_deg)
    w = float(S.fixed_width(tool, i, b, k_across))
    tips, axes = _held_passes(tool, surface, i, b, w)
    h = _max_between(tool, surface, tips, axes, w)
    if w >= S.MAX_WIDTH_SHARE * 2.0 * tool.radius_mm - 1e-9:
        assert h <= tool.scallop_mm            # the widest strip any cutter is given
    else:
        # The exact shadow against the second-order section: within 6 % of h above (the
        # table's interpolation, the sampled sweep); a flat's sharp edge leaning across the
        # feed leaves up to 10 % less than modelled (its side wall is left out).
        assert 0.9 * tool.scallop_mm <= h <= 1.06 * tool.scallop_mm


def test_fixed_profile_is_the_lead_profile_along_the_feed_and_mirrors_across_it():
    t = np.linspace(0.0, 0.5 * np.pi, 40)
    for lam in (3.0, 10.0, 25.0):
        X, Z = S.profile(BULL, math.radians(lam), t)
        Zf, x0 = S.fixed_profile(BULL, math.radians(lam), 0.0, X)
        assert x0 == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(Zf, Z, atol=1e-3)
    X = np.linspace(-6.0, 6.0, 241)
    Zp, xp = S.fixed_profile(BULL, math.radians(12.0), math.radians(40.0), X)
    Zm, xm = S.fixed_profile(BULL, math.radians(12.0), math.radians(-40.0), -X)
    np.testing.assert_allclose(Zp, Zm, atol=1e-6)
    assert xp == pytest.approx(-xm, abs=1e-9)
    # Leaning across the feed the corner circle (radius rc) cuts beside the contact.
    Z, _ = S.fixed_profile(BULL, math.radians(20.0), math.radians(90.0), np.array([-0.3]))
    assert Z[0] == pytest.approx(1.0 - math.sqrt(1.0 - 0.09), abs=2e-3)
    # The width folds: a lean of beta, -beta and 180 - beta leaves the same shadow.
    w = S.fixed_width(BULL, 0.2, np.radians([25.0, -25.0, 155.0, 205.0]), 0.0)
    np.testing.assert_allclose(w, w[0], rtol=1e-12)


def _frames(seed, k):
    """``k`` random unit normals and unit tangent feeds."""
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    f = np.cross(n, rng.normal(size=(k, 3)))
    return rng, n, f / np.linalg.norm(f, axis=1, keepdims=True)


def test_incl_beta_recovers_the_axis_it_was_built_from():
    rng, n, f = _frames(5, 40)
    incl = rng.uniform(0.0, 1.2, 40)
    beta = rng.uniform(-np.pi, np.pi, 40)
    u = (np.cos(incl)[:, None] * n + np.sin(incl)[:, None]
         * (np.cos(beta)[:, None] * f + np.sin(beta)[:, None] * np.cross(n, f)))
    i2, b2 = S.incl_beta(n, f + 0.3 * n, u)          # the feed off the tangent plane is projected
    np.testing.assert_allclose(i2, incl, atol=1e-9)
    np.testing.assert_allclose(b2, beta, atol=1e-9)
    # band_axes: every axis lies the band's angle from the ideal one.
    lam, d = math.radians(7.0), math.radians(4.0)
    ib, bb = S.band_axes(lam, d, n=12)
    u0 = np.array([math.sin(lam), 0.0, math.cos(lam)])
    ub = np.stack([np.sin(ib) * np.cos(bb), np.sin(ib) * np.sin(bb), np.cos(ib)], axis=1)
    np.testing.assert_allclose(np.degrees(np.arccos(ub @ u0)), 4.0, atol=1e-9)


def test_sphere_scallop_follows_the_convex_width():
    rho = 50.0

    def sphere(x, v):
        # Passes along x on a sphere of radius rho: great circles tilted by v / rho.
        th, ph = x / rho, v / rho
        cc = np.c_[rho * np.sin(th), rho * np.cos(th) * np.sin(ph), rho * np.cos(th) * np.cos(ph)]
        n = cc / rho
        f = np.c_[np.cos(th), -np.sin(th) * np.sin(ph), -np.sin(th) * np.cos(ph)]
        return cc - [0, 0, rho], n, f

    w, lam = S.strip_width(BULL, np.array([-1 / rho]), np.array([-1 / rho]))
    m = S.held_lead_margin()
    incl, beta = S.band_axes(float(lam[0]) + m, m, n=8)
    hs = []
    for i, b in zip(incl, beta):
        tips, axes = _held_passes(BULL, sphere, float(i), float(b), float(w[0]), length=8.0)
        hs.append(_max_between(BULL, sphere, tips, axes, float(w[0])))
    assert max(hs) == pytest.approx(BULL.scallop_mm, rel=0.15)
    # Convex: narrower than on the plane with the same axes.
    assert float(w[0]) < float(S.strip_width(BULL, np.zeros(1), np.zeros(1), lam)[0][0])


def test_lead_tilt_recovers_the_angles_an_axis_was_built_from_whichever_way_it_travels():
    rng, normal, feed = _frames(3, 50)
    lam = rng.uniform(0.0, np.radians(40.0), 50)
    theta = rng.uniform(-np.radians(20.0), np.radians(20.0), 50)
    side = np.cross(normal, feed)
    u = (np.cos(theta)[:, None] * S.lead_axes(normal, feed, lam) + np.sin(theta)[:, None] * side)
    for f in (feed, -feed, 3.0 * feed + 0.5 * normal):   # either sense; off the tangent plane
        lead, tilt = S.lead_tilt(normal, u, f)
        np.testing.assert_allclose(lead, lam, atol=1e-9)
        np.testing.assert_allclose(tilt, theta, atol=1e-9)
    # The normal itself: no lead, no tilt; no feed direction: undefined.
    lead, tilt = S.lead_tilt(normal[:2], normal[:2], np.vstack([feed[0], np.zeros(3)]))
    assert lead[0] == pytest.approx(0.0, abs=1e-12) and tilt[0] == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(lead[1]) and np.isnan(tilt[1])
