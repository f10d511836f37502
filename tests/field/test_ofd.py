"""Optimal feed directions: eq 2.1 / 2.2 on analytic surfaces, guards, kinematic mode."""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ofdpath.config import ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.field.ofd import (FeedField, KinematicModel, kinematic_feed, optimal_feed,
                               strip_width, tool_fits)
from ofdpath.machine.machines import load_machine
from ofdpath.surface.builtin import cylinder_patch
from ofdpath.surface.curvature import principal_curvature

TOOL = ToolConfig(radius_mm=2.0, scallop_mm=0.1, feed_mm_s=35.0)


@dataclass(frozen=True)
class Curv:
    """Curvature-like input built analytically."""
    k1: np.ndarray
    k2: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    normal: np.ndarray


def cylinder_x(radius: float, *, concave: bool, n: int = 50):
    """Points, curvature of a cylinder patch around the X axis seen from +Z.
    Convex: k1 = 0 along the axis, k2 = −1/R around. Concave: k1 = +1/R around, k2 = 0.
    """
    a = np.linspace(-0.9, 0.9, n)
    x = np.linspace(-15, 15, n)
    A, X = np.meshgrid(a, x)
    A, X = A.ravel(), X.ravel()
    axis = np.tile([1.0, 0.0, 0.0], (A.size, 1))
    around = np.column_stack([np.zeros_like(A), np.cos(A), -np.sin(A)])
    if concave:
        normal = np.column_stack([np.zeros_like(A), -np.sin(A), np.cos(A)])
        pts = np.column_stack([X, radius * np.sin(A), radius - radius * np.cos(A)])
        around = np.column_stack([np.zeros_like(A), np.cos(A), np.sin(A)])
        k1 = np.full(A.size, 1.0 / radius)
        k2 = np.zeros(A.size)
        d1, d2 = around, np.cross(normal, around)
    else:
        normal = np.column_stack([np.zeros_like(A), np.sin(A), np.cos(A)])
        pts = np.column_stack([X, radius * np.sin(A), radius * np.cos(A)])
        k1 = np.zeros(A.size)
        k2 = np.full(A.size, -1.0 / radius)
        d1, d2 = axis, np.cross(normal, axis)
    return pts, Curv(k1, k2, d1, d2, normal), axis, around


def test_strip_width_matches_eq_2_1():
    R = np.array([-1e6, -50.0, -10.0, -2.5, 3.0, 10.0, 50.0, 1e9])
    w = strip_width(1.0 / R, tool=TOOL)
    h, r = TOOL.scallop_mm, TOOL.radius_mm
    ref = np.sqrt(8 * h * r * R / (R - r))
    np.testing.assert_allclose(w, ref, rtol=1e-9, atol=0)
    assert strip_width(0.0, tool=TOOL) == pytest.approx(math.sqrt(8 * TOOL.scallop_mm * TOOL.radius_mm), abs=1e-12)
    assert isinstance(strip_width(0.0, tool=TOOL), float)


def test_strip_width_guards_tool_not_fitting():
    k = np.array([0.5, 0.6, 1.0, 0.4999])
    with np.errstate(all="raise"):  # no division by zero anywhere
        w = strip_width(k, tool=TOOL)
    assert np.isnan(w[:3]).all() and np.isfinite(w[3])
    assert tool_fits(k, tool=TOOL).tolist() == [False, False, False, True]


def test_convex_cylinder_feeds_around():
    _, curv, axis, around = cylinder_x(10.0, concave=False)
    ff = optimal_feed(curv, tool=TOOL, mode="strip")
    assert isinstance(ff, FeedField) and ff.mode == "strip"
    np.testing.assert_allclose(np.abs(np.sum(ff.f * around, axis=1)), 1.0, atol=1e-9)
    # Across the feed is the straight axis: flat strip.
    np.testing.assert_allclose(ff.w_mm, np.sqrt(8 * 0.1 * 2.0), atol=1e-6)
    np.testing.assert_allclose(ff.mrr, 35.0 * ff.w_mm, rtol=1e-12)
    np.testing.assert_allclose(ff.feed_mm_s, 35.0)
    w_min = strip_width(-0.1, tool=TOOL)
    np.testing.assert_allclose(ff.confidence, 1 - w_min / np.sqrt(1.6), rtol=1e-9)
    assert not ff.isotropic.any() and ff.n_no_fit == 0


def test_concave_cylinder_feeds_along_axis():
    _, curv, axis, _ = cylinder_x(10.0, concave=True)
    ff = optimal_feed(curv, tool=TOOL)
    np.testing.assert_allclose(np.abs(ff.f[:, 0]), 1.0, atol=1e-9)
    R, r, h = 10.0, 2.0, 0.1
    np.testing.assert_allclose(ff.w_mm, np.sqrt(8 * h * r * R / (R - r)), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(ff.f, axis=1), 1.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    k1=st.floats(-0.3, 0.45), dk=st.floats(0.02, 0.5), rot=st.floats(0, 2 * np.pi),
    tilt=st.floats(-1.2, 1.2),
)
def test_feed_is_minimum_curvature_direction(k1, dk, rot, tilt):
    # f* is the direction whose perpendicular carries the largest curvature k1: f* = ±d2.
    k2 = k1 - dk
    nrm = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    e1 = np.cross(nrm, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(nrm, e1)
    d1 = np.cos(rot) * e1 + np.sin(rot) * e2
    d2 = np.cross(nrm, d1)
    curv = Curv(np.array([k1]), np.array([k2]), d1[None], d2[None], nrm[None])
    ff = optimal_feed(curv, tool=TOOL)
    assert abs(abs(ff.f[0] @ d2) - 1.0) < 1e-9
    assert abs(ff.f[0] @ nrm) < 1e-12
    assert ff.w_mm[0] == pytest.approx(strip_width(k1, tool=TOOL), abs=1e-6)
    lo = strip_width(k2, tool=TOOL)
    assert ff.confidence[0] == pytest.approx(1 - lo / ff.w_mm[0], rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("k", [-0.02, 0.0, 0.1])
def test_sphere_and_plane_are_isotropic(k):
    n = 200
    rng = np.random.default_rng(1)
    nrm = rng.normal(size=(n, 3))
    nrm[:, 2] = np.abs(nrm[:, 2]) + 0.5
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    d1 = np.cross(nrm, [1.0, 0.0, 0.0])
    d1 /= np.linalg.norm(d1, axis=1, keepdims=True)
    d2 = np.cross(nrm, d1)
    curv = Curv(np.full(n, k), np.full(n, k), d1, d2, nrm)
    ff = optimal_feed(curv, tool=TOOL)
    assert np.all(ff.confidence < 1e-12)
    assert ff.isotropic.all() and ff.n_isotropic == n
    np.testing.assert_allclose(ff.w_mm, strip_width(k, tool=TOOL), rtol=1e-12)


def test_tool_larger_than_concave_radius_is_reported():
    _, curv, _, _ = cylinder_x(1.5, concave=True, n=10)   # groove radius 1.5 < tool radius 2
    k1 = curv.k1.copy()
    k1[:50] = 0.05                                        # half of the points fit
    curv = Curv(k1, curv.k2, curv.d1, curv.d2, curv.normal)
    with np.errstate(divide="raise", invalid="raise"):
        ff = optimal_feed(curv, tool=TOOL)
    assert ff.n_no_fit == 50 and ff.no_fit[50:].all() and not ff.no_fit[:50].any()
    assert np.isnan(ff.w_mm[ff.no_fit]).all() and np.isnan(ff.mrr[ff.no_fit]).all()
    assert np.isnan(ff.feed_mm_s[ff.no_fit]).all()
    assert np.all(ff.confidence[ff.no_fit] == 0) and not ff.isotropic[ff.no_fit].any()
    assert np.isfinite(ff.w_mm[~ff.no_fit]).all()
    # Along the groove where the tool does not fit.
    np.testing.assert_allclose(np.abs(ff.f[ff.no_fit, 0]), 1.0, atol=1e-12)
    assert ff.summary()["no_fit"] == 50


def test_bad_options():
    _, curv, _, _ = cylinder_x(10.0, concave=False, n=4)
    with pytest.raises(ConfigError, match="--ofd"):
        optimal_feed(curv, tool=TOOL, mode="fast")
    with pytest.raises(ConfigError, match="n_dirs"):
        optimal_feed(curv, tool=TOOL, n_dirs=12)
    with pytest.raises(ConfigError, match="machine"):
        optimal_feed(curv, tool=TOOL, mode="kinematic")


def test_more_directions_same_answer():
    _, curv, _, around = cylinder_x(10.0, concave=False, n=6)
    ff = optimal_feed(curv, tool=TOOL, n_dirs=72)
    np.testing.assert_allclose(np.abs(np.sum(ff.f * around, axis=1)), 1.0, atol=1e-9)




@pytest.mark.parametrize("concave", [False, True])
def test_meshed_cylinder_with_estimated_curvature(concave):
    V, F = cylinder_patch(radius=10.0, concave=concave, axis="x")
    curv = principal_curvature(V, F)
    ff = optimal_feed(curv, tool=TOOL)
    inner = (np.abs(V[:, 0]) < 15) & (np.abs(V[:, 1]) < 7)
    along = np.abs(ff.f[inner, 0])
    if concave:
        assert np.percentile(along, 5) > np.cos(np.radians(3))
        ref = np.sqrt(8 * 0.1 * 2 * 10 / (10 - 2))
    else:
        assert np.percentile(along, 95) < np.sin(np.radians(3))
        ref = np.sqrt(8 * 0.1 * 2)
    np.testing.assert_allclose(np.median(ff.w_mm[inner]), ref, rtol=2e-3)
    assert not ff.isotropic[inner].any()


def _machine_toml(tmp_path, rotary_deg_s: float):
    p = tmp_path / f"m{rotary_deg_s:g}.toml"
    p.write_text(
        'name = "test-trt"\nkind = "xyzac-trt"\n'
        f"velocity_max = [275.0, 275.0, 275.0, {rotary_deg_s}, {rotary_deg_s}]\n"
        f"acceleration_max = [5000.0, 5000.0, 5000.0, 1000.0, 1000.0]\n"
        f"rapid_velocity = [275.0, 275.0, 275.0, {rotary_deg_s}, {rotary_deg_s}]\n"
        "tilt_limits_deg = [-120.0, 120.0]\n"
    )
    return load_machine(str(p))


@pytest.mark.parametrize("rotary, along_axis", [(0.5, True), (1e5, False)])
def test_kinematic_mode_on_a_convex_bar(tmp_path, rotary, along_axis):
    pytest.importorskip("ofdpath.machine.timing")
    machine = _machine_toml(tmp_path, rotary)
    pts, curv, axis, around = cylinder_x(10.0, concave=False, n=12)
    pts = pts - [0.0, 0.0, pts[:, 2].min()]            # on the table: bottom centre at the pivot
    ff = optimal_feed(curv, tool=TOOL, mode="kinematic", points=pts, machine=machine)
    assert ff.mode == "kinematic"
    if along_axis:   # slow rotary axes: feeding around the bar would need A moves
        np.testing.assert_allclose(np.abs(ff.f[:, 0]), 1.0, atol=1e-6)
        np.testing.assert_allclose(ff.feed_mm_s, TOOL.feed_mm_s, rtol=1e-9)
    else:            # fast rotary axes: the same answer as the strip model
        np.testing.assert_allclose(np.abs(np.sum(ff.f * around, axis=1)), 1.0, atol=1e-6)
        strip = optimal_feed(curv, tool=TOOL)
        np.testing.assert_allclose(ff.w_mm, strip.w_mm, rtol=1e-9)
    np.testing.assert_allclose(ff.mrr, ff.feed_mm_s * ff.w_mm, rtol=1e-12)
    assert np.all(ff.feed_mm_s <= TOOL.feed_mm_s + 1e-9)


def test_kinematic_needs_points():
    _, curv, _, _ = cylinder_x(10.0, concave=False, n=4)
    with pytest.raises(ValueError, match="points"):
        optimal_feed(curv, tool=TOOL, mode="kinematic", machine=object())


def test_kinematic_linear_model_matches_direct_steps(tmp_path):
    pytest.importorskip("ofdpath.machine.timing")

    machine = _machine_toml(tmp_path, 20.0)
    pts, curv, _, _ = cylinder_x(10.0, concave=False, n=8)
    pts = pts - [0.0, 0.0, pts[:, 2].min()] + [3.0, -2.0, 0.0]
    model = KinematicModel(pts, curv.normal, curv.d1, curv.d2, curv.k1, curv.k2, tool=TOOL,
                            machine=machine, step_mm=1e-3)
    assert model.safe.all()
    phi = np.linspace(0, np.pi, 36, endpoint=False)
    c = np.broadcast_to(np.cos(phi), (len(pts), 36))
    s = np.broadcast_to(np.sin(phi), (len(pts), 36))
    lin = model.feed(0, len(pts), c, s)
    f = curv.d1[:, None, :] * c[..., None] + curv.d2[:, None, :] * s[..., None]
    direct = kinematic_feed(pts, curv.normal, curv.d1, curv.d2, curv.k1, curv.k2, f, tool=TOOL,
                            machine=machine, step_mm=1e-3)
    np.testing.assert_allclose(lin, direct, rtol=1e-3)
    assert lin.min() < 0.5 * TOOL.feed_mm_s      # the rotary limit binds for some directions
