"""Tool-axis modes end to end: programs from every mode verify on the demo surface, min-rotation
beats the normal on machine time, fixed mode reports what it cannot reach, indexed retracts
between patches."""

from __future__ import annotations


import numpy as np
import pytest

from ofdpath.config import ToolConfig, PlanConfig
from ofdpath.machine.ik import ik
from ofdpath.machine.machines import load_machine
from ofdpath.machine.refine import refine_path
from ofdpath.machine.axis import AXIS_MODES, AxisConfig, tool_axes
from ofdpath.surface.builtin import cylinder_patch, demo_surface, height_field
from ofdpath.machine.timing import machining_time
from ofdpath.machine.gcode import write_program
from ofdpath.surface.intake import from_arrays
from ofdpath.plan.planner import plan
from ofdpath.check.verify import verify_program
from ofdpath.errors import ConfigError

TOOL = ToolConfig()
MACHINE = load_machine("haas-vf2tr")


def _program(plan_result, mode: str, **axis_kw):
    """The stages after the tracks as the pipeline runs them with the issue-9 edits."""
    res, tp = plan_result, plan_result.program.toolpath
    mesh, r = res.analysis.mesh, TOOL.radius_mm
    cfg = AxisConfig(mode=mode, **axis_kw)
    axes = tool_axes(tp.cc, tp.normal, np.cumsum(tp.link != 0), V=mesh.V, F=mesh.F, tool=TOOL,
                     config=cfg, tilt_limits_deg=MACHINE.tilt_limits_deg)
    sel, link = axes.select(tp.link)
    cc, normal, axis = tp.cc[sel], tp.normal[sel], axes.axis[sel]
    joints = ik(MACHINE, cc + r * normal - r * axis, axis, tool_radius_mm=r,
                axis_tol_deg=cfg.axis_tol_deg, link=link)
    ref = refine_path(MACHINE, joints, link, tool_radius_mm=r, centres=cc + r * normal)
    cc, link = ref.take(cc), ref.take_link(link)
    timing = machining_time(MACHINE, cc, ref.joints, TOOL.feed_mm_s, link, safe_z_mm=120.0)
    feed = np.concatenate([[TOOL.feed_mm_s], timing.feed_mm_s])
    return axes, ref, link, write_program(ref.joints, feed, link, machine=MACHINE, safe_z_mm=120.0)


@pytest.fixture(scope="module")
def demo_plan():
    V, F = demo_surface(n=81)
    return plan(from_arrays(V, F, name="demo"), PlanConfig(verify=False, collision_check=False))


@pytest.mark.slow
@pytest.mark.parametrize("mode", AXIS_MODES)
def test_every_mode_verifies_without_gouge_on_demo(demo_plan, mode):
    axes, ref, link, program = _program(demo_plan, mode)
    v = verify_program(demo_plan.analysis.mesh, program, tool=TOOL, machine=MACHINE, samples=50_000)
    assert v.max_gouge_mm <= 0.01, (mode, v.max_gouge_mm)
    assert v.rapid_contacts == 0
    assert v.scallop_ok_fraction >= 0.99


def _cylinder_path():
    """Zigzag across a convex cylinder (axis along x, r 20 mm): the normal turns 90 deg along
    every track."""
    R, n_tr, n_pt = 20.0, 8, 120
    a = np.linspace(-np.radians(45), np.radians(45), n_pt)
    x = np.linspace(-10, 10, n_tr)
    A = np.tile(a, (n_tr, 1))
    A[1::2] = A[1::2, ::-1]
    X = np.repeat(x[:, None], n_pt, axis=1)
    cc = np.column_stack([X.ravel(), R * np.sin(A.ravel()), R * np.cos(A.ravel())])
    normal = cc.copy()
    normal[:, 0] = 0
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    link = np.zeros(len(cc), np.int8)
    link[::n_pt] = 1
    link[0] = 2
    return cc, normal, link


def _time_and_travel(mode, cc, normal, link, V, F):
    r = TOOL.radius_mm
    axes = tool_axes(cc, normal, np.cumsum(link != 0), V=V, F=F, tool=TOOL,
                     config=AxisConfig(mode=mode, max_tilt_deg=40.0),
                     tilt_limits_deg=MACHINE.tilt_limits_deg)
    sel, lk = axes.select(link)
    assert len(sel) == len(cc)
    ax = axes.axis[sel]
    j = ik(MACHINE, cc[sel] + r * normal[sel] - r * ax, ax, tool_radius_mm=r, axis_tol_deg=1.0, link=lk)
    t = machining_time(MACHINE, cc[sel], j, TOOL.feed_mm_s, lk)
    travel = np.abs(np.diff(j[:, 3])).sum() + np.abs(np.diff(j[:, 4])).sum()
    return t.time_s, travel, axes


def test_min_rotation_beats_normal_on_convex_cylinder():
    V, F = cylinder_patch(radius=20.0, length=40.0, half_angle_deg=60.0)
    cc, normal, link = _cylinder_path()
    t_n, trav_n, _ = _time_and_travel("normal", cc, normal, link, V, F)
    t_m, trav_m, axes = _time_and_travel("min-rotation", cc, normal, link, V, F)
    assert trav_m < 0.5 * trav_n
    assert t_m < t_n
    tilt = np.degrees(np.arccos(np.clip(np.sum(axes.axis * normal, 1), -1, 1)))
    assert tilt.max() <= 40.0 + 1e-6
    # Well inside the cone (farther than the smoothing reaches) the axis is exactly vertical:
    # no rotary motion at all there.
    inside = np.degrees(np.arccos(normal[:, 2])) <= 10.0
    assert inside.sum() > 100
    np.testing.assert_allclose(axes.axis[inside], np.tile([0, 0, 1.0], (inside.sum(), 1)), atol=1e-9)
    # Never tilted further from +Z than the normal itself.
    assert (axes.axis[:, 2] >= normal[:, 2] - 1e-9).all()


def test_min_rotation_respects_min_lead():
    V, F = cylinder_patch(radius=20.0, length=40.0, half_angle_deg=60.0)
    cc, normal, link = _cylinder_path()
    axes = tool_axes(cc, normal, np.cumsum(link != 0), V=V, F=F, tool=TOOL,
                     config=AxisConfig(mode="min-rotation", min_lead_deg=10.0, max_tilt_deg=40.0))
    tilt = np.degrees(np.arccos(np.clip(np.sum(axes.axis * normal, 1), -1, 1)))
    ok = axes.reachable
    assert ok.mean() > 0.95
    assert (tilt[ok] >= 10.0 - 1e-6).all() and (tilt[ok] <= 40.0 + 1e-6).all()


def _wall_surface():
    # A 30 mm step with an 84 deg wall (slope 30 / (4 * 0.7)) between two level terraces.
    def z(x, y):
        return 30.0 / (1.0 + np.exp(-x / 0.7))

    return height_field(z, (-30, 30), (-10, 10), 241, 41)


def test_fixed_mode_reports_steep_wall_unreachable_instead_of_gouging():
    V, F = _wall_surface()
    m = from_arrays(V, F)
    steep = np.degrees(np.arccos(np.clip(m.vertex_normals[:, 2], -1, 1)))
    assert steep.max() > 80.0  # the wall is steeper than the contact limit somewhere
    sel = np.flatnonzero(np.abs(m.V[:, 1]) < 1e-9)
    cc, nrm = m.V[sel], m.vertex_normals[sel]
    res = tool_axes(cc, nrm, np.zeros(len(sel), int), V=m.V, F=m.F, tool=TOOL,
                    config=AxisConfig(mode="fixed"))
    st = steep[sel]
    assert not res.reachable[st > 80.0 + 1e-6].any()
    assert res.reachable[st < 10.0].all()
    assert res.n_unreachable == int((~res.reachable).sum()) > 0
    keep, link = res.select(np.zeros(len(sel), np.int8))
    # Every left-out run forces a retract before the next kept point.
    gaps = np.flatnonzero(np.diff(keep) > 1) + 1
    assert (link[gaps] == 2).all() and link[0] == 2


def test_indexed_mode_patches_cover_wall_and_retract_between():
    V, F = _wall_surface()
    m = from_arrays(V, F)
    sel = np.flatnonzero(np.abs(m.V[:, 1]) < 1e-9)
    cc, nrm = m.V[sel], m.vertex_normals[sel]
    res = tool_axes(cc, nrm, np.zeros(len(sel), int), V=m.V, F=m.F, tool=TOOL,
                    config=AxisConfig(mode="indexed", collision_check=False))
    assert res.reachable.all()
    assert len(res.patch_axes) >= 2
    ang = np.degrees(np.arccos(np.clip(np.sum(res.axis * nrm, 1), -1, 1)))
    assert ang.max() <= 80.0 + 1e-6
    # Each point's axis is its patch's axis; the order is a permutation; one retract per patch run.
    np.testing.assert_allclose(res.axis, res.patch_axes[res.patch])
    assert np.array_equal(np.sort(res.order), np.arange(len(sel)))
    order, link = res.select(np.zeros(len(sel), np.int8))
    p = res.patch[order]
    changes = np.flatnonzero(p[1:] != p[:-1]) + 1
    assert (link[changes] == 2).all()
    assert len(changes) == len(np.unique(p)) - 1  # each patch in one go


def test_axis_config_new_options_checked():
    for kw in (dict(max_tilt_deg=0), dict(max_tilt_deg=95), dict(min_lead_deg=70), dict(min_lead_deg=30, max_tilt_deg=20),
               dict(axis_tol_deg=-1), dict(max_patches=0)):
        with pytest.raises(ConfigError):
            AxisConfig(**kw)
