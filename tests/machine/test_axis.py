import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ofdpath.config import ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.machine.axis import (
    AxisConfig, feed_directions, smooth_along, tool_axes, AXIS_MODES, project_to_cone, Clearance,
)
from ofdpath.surface.builtin import cylinder_patch, height_field, plane
from ofdpath.surface.intake import from_arrays

TOOL = ToolConfig()


def _line_on_plane(n=50):
    cc = np.column_stack([np.linspace(-10, 10, n), np.zeros(n), np.zeros(n)])
    nrm = np.tile([0.0, 0.0, 1.0], (n, 1))
    return cc, nrm, np.zeros(n, int)


def test_normal_mode_follows_normal_on_convex_cylinder():
    V, F = cylinder_patch(radius=10, axis="x")
    a = np.linspace(-0.8, 0.8, 40)
    cc = np.column_stack([np.zeros_like(a), 10 * np.sin(a), 10 * np.cos(a)])
    nrm = cc / 10.0
    res = tool_axes(cc, nrm, np.zeros(len(a), int), V=V, F=F, tool=TOOL,
                    config=AxisConfig(mode="normal", smooth_mm=0.0))
    assert res.reachable.all()
    assert np.allclose(res.axis, nrm, atol=1e-12)


def test_lead_angle_tilts_against_feed_by_the_angle():
    V, F = plane()
    cc, nrm, piece = _line_on_plane()
    res = tool_axes(cc, nrm, piece, V=V, F=F, tool=TOOL, config=AxisConfig(mode="normal", lead_deg=10, smooth_mm=0))
    ang = np.degrees(np.arccos(res.axis[:, 2]))
    assert np.allclose(ang, 10.0, atol=1e-9)
    # Feed is +x: the spindle leans back, toward -x.
    assert np.all(res.axis[:, 0] < 0)
    assert np.allclose(res.axis[:, 1], 0, atol=1e-12)


def test_fixed_mode_is_vertical_everywhere():
    V, F = cylinder_patch(radius=10, axis="x")
    a = np.linspace(-0.8, 0.8, 20)
    cc = np.column_stack([np.zeros_like(a), 10 * np.sin(a), 10 * np.cos(a)])
    res = tool_axes(cc, cc / 10, np.zeros(20, int), V=V, F=F, tool=TOOL, config=AxisConfig(mode="fixed"))
    assert np.allclose(res.axis, [0, 0, 1])
    assert res.reachable.all()


def test_holder_collision_in_a_pocket_is_tilted_clear_or_reported():
    # A deep narrow pocket with steep walls: the holder (30 mm) cannot follow a tilted normal
    # on the wall foot; the axis must be moved toward +Z or the point reported.
    def z(x, y):
        return -25.0 * np.exp(-((x / 12.0) ** 2 + (y / 12.0) ** 2))

    V, F = height_field(z, (-40, 40), (-40, 40), 121, 121)

    m = from_arrays(V, F)
    idx = np.flatnonzero((np.abs(V[:, 1]) < 1e-9) & (np.abs(V[:, 0]) < 20))
    cc, nrm = m.V[idx], m.vertex_normals[idx]
    res = tool_axes(cc, nrm, np.zeros(len(idx), int), V=m.V, F=m.F, tool=TOOL,
                    config=AxisConfig(mode="normal", smooth_mm=0.0))

    clear = Clearance(m.V, m.F, TOOL)
    ok = res.reachable
    # Whatever is kept is clear; the normal itself collided somewhere (the test is meaningful).
    assert not clear.collides(cc[ok] + 2 * nrm[ok], res.axis[ok]).any()
    assert clear.collides(cc + 2 * nrm, nrm).any()
    assert res.n_tilted + res.n_unreachable > 0


def test_smoothing_does_not_cross_pieces_and_averages_within():
    s = np.arange(10, dtype=float)
    piece = np.array([0] * 5 + [1] * 5)
    v = np.column_stack([np.where(piece == 0, 1.0, -1.0), np.zeros(10), np.zeros(10)])
    out = smooth_along(v, s, piece, 3.0)
    assert np.all(out[piece == 0, 0] == 1.0) and np.all(out[piece == 1, 0] == -1.0)


def test_feed_directions_are_tangent_and_unit():
    cc, nrm, piece = _line_on_plane(10)
    f = feed_directions(cc, nrm, piece)
    assert np.allclose(f, [1, 0, 0])


@pytest.mark.parametrize("kw", [dict(mode="wild"), dict(lead_deg=60), dict(smooth_mm=-1),
                                dict(fixed_axis=(0, 0, 0))])
def test_bad_axis_options_raise_config_error(kw):
    with pytest.raises(ConfigError):
        AxisConfig(**kw)


# --------------------------------------------------------------------------- cone projection, modes


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), lo=st.floats(0, 20), hi=st.floats(25, 80))
def test_project_to_cone_lands_in_annulus_and_fixes_inside(seed, lo, hi):
    rng = np.random.default_rng(seed)
    n = 200
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    g = rng.normal(size=(n, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    out = project_to_cone(g, nrm, np.radians(lo), np.radians(hi))
    ang = np.degrees(np.arccos(np.clip(np.sum(out * nrm, 1), -1, 1)))
    assert np.allclose(np.linalg.norm(out, axis=1), 1.0)
    assert (ang >= lo - 1e-6).all() and (ang <= hi + 1e-6).all()
    g_ang = np.degrees(np.arccos(np.clip(np.sum(g * nrm, 1), -1, 1)))
    inside = (g_ang >= lo) & (g_ang <= hi)
    np.testing.assert_allclose(out[inside], g[inside], atol=1e-9)
    # Nearest point of the annulus: on the great circle through n and g (coplanar).
    det = np.einsum("ij,ij->i", np.cross(nrm, g), out)
    assert np.abs(det).max() < 1e-9


def test_min_rotation_is_vertical_on_gentle_surface_and_tilts_on_steep_one():
    V, F = plane()
    cc, nrm, piece = _line_on_plane()
    res = tool_axes(cc, nrm, piece, V=V, F=F, tool=TOOL, config=AxisConfig(mode="min-rotation"))
    np.testing.assert_allclose(res.axis, np.tile([0, 0, 1.0], (len(cc), 1)), atol=1e-12)
    # On a 60 deg slope with a 40 deg cone the axis leans exactly 20 deg from vertical.
    s = np.radians(60)
    nn = np.tile([np.sin(s), 0, np.cos(s)], (len(cc), 1))
    res = tool_axes(cc, nn, piece, V=V, F=F, tool=TOOL,
                    config=AxisConfig(mode="min-rotation", max_tilt_deg=40.0, collision_check=False))
    ang_z = np.degrees(np.arccos(res.axis[:, 2]))
    np.testing.assert_allclose(ang_z, 20.0, atol=1e-9)
    np.testing.assert_allclose(res.max_tilt_deg, 40.0, atol=1e-9)


def test_modes_listed():
    assert AXIS_MODES == ("normal", "min-rotation", "fixed", "indexed")


@pytest.mark.parametrize("mode", ["min-rotation", "normal"])
def test_a_point_under_an_overhang_gets_a_clear_axis_off_the_swing_plane(mode):
    """On the floor under a lip 8 mm up, the preferred axis, the normal and +Z are one and the
    same vertical line, and it runs into the lip: the swings toward the normal and +Z find
    nothing. The search of the whole admissible cone must find a tilted axis that clears the
    shank and holder, within the cone and leaning out from under the lip (+X)."""
    V0, F0 = plane(60.0, 61)
    V1, F1 = height_field(lambda x, y: 0.0 * x + 8.0, (-30.0, 0.0), (-30.0, 30.0), 31, 61)
    V, F = np.vstack([V0, V1]), np.vstack([F0, F1[:, ::-1] + len(V0)])
    cc = np.array([[-5.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    nrm = np.tile([0.0, 0.0, 1.0], (2, 1))
    res = tool_axes(cc, nrm, np.array([0, 1]), V=V, F=F, tool=TOOL, config=AxisConfig(mode=mode))
    assert res.reachable.all()
    assert np.allclose(res.axis[1], [0.0, 0.0, 1.0])          # in the open: left vertical
    a = res.axis[0]
    tilt = np.degrees(np.arccos(a[2]))
    assert a[0] > 0.5 and 20.0 < tilt <= res_cone(mode) + 1e-6

    assert not Clearance(V, F, TOOL).collides(cc[:1] + TOOL.radius_mm * nrm[:1], a[None])[0]


def res_cone(mode):
    return AxisConfig().max_tilt_deg if mode == "min-rotation" else AxisConfig().max_contact_deg


def _rounded_square_ring(side=8.0, corner=0.5, step=0.05):
    """A ring round a vertical wall with a rounded-square outline: horizontal normals whose
    azimuth is constant along the sides and turns 90 deg in each corner."""
    half = side / 2 - corner
    pts, nrm = [], []
    for k in range(4):
        rot = np.array([[np.cos(k * np.pi / 2), -np.sin(k * np.pi / 2)],
                        [np.sin(k * np.pi / 2), np.cos(k * np.pi / 2)]])
        y = np.arange(-half, half, step)
        side_p = np.column_stack([np.full_like(y, half + corner), y])
        a = np.arange(0, np.pi / 2, step / corner)
        arc_p = np.column_stack([half + corner * np.cos(a), half + corner * np.sin(a)])
        arc_n = np.column_stack([np.cos(a), np.sin(a)])
        pts += [side_p @ rot.T, arc_p @ rot.T]
        nrm += [np.tile([1.0, 0.0], (len(y), 1)) @ rot.T, arc_n @ rot.T]
    p, n = np.vstack(pts), np.vstack(nrm)
    # Start and end in the middle of a side.
    mid = int(np.argmin(np.abs(p[:len(p) // 4, 1])))
    p, n = np.roll(p, -mid, axis=0), np.roll(n, -mid, axis=0)
    cc = np.column_stack([p, np.zeros(len(p))])
    return cc, np.column_stack([n, np.zeros(len(n))])


def _azimuth_rate(cc, axis):
    psi = np.unwrap(np.arctan2(axis[:, 1], axis[:, 0]))
    ds = np.linalg.norm(np.diff(cc, axis=0), axis=1)
    return np.degrees(np.abs(np.diff(psi))) / ds


def test_spread_c_turns_the_table_evenly_round_a_wall_and_keeps_the_cone():
    V, F = plane()
    cc, nrm = _rounded_square_ring()
    piece = np.zeros(len(cc), int)
    kw = dict(V=V, F=F, tool=TOOL)
    cfg = dict(mode="min-rotation", collision_check=False, rotation_smooth_mm=0.0)
    off = tool_axes(cc, nrm, piece, config=AxisConfig(spread_c=False, **cfg), **kw)
    on = tool_axes(cc, nrm, piece, config=AxisConfig(**cfg), **kw)
    # Without spreading the axis leans 30 deg in the normal's azimuth: 90 deg of C per corner
    # arc of 0.79 mm, ~115 deg/mm there.
    tilt_off = np.degrees(np.arccos(off.axis[:, 2]))
    assert np.allclose(tilt_off, 30.0, atol=1e-6)
    r_off, r_on = _azimuth_rate(cc, off.axis), _azimuth_rate(cc, on.axis)
    assert r_off.max() > 100.0
    # Spread within +-45 deg (and 12 deg of extra tilt), the corners' turn runs into the sides.
    assert on.n_spread > len(cc) // 2
    assert r_on.max() < 0.5 * r_off.max()
    ang_n = np.degrees(np.arccos(np.clip(np.sum(on.axis * nrm, axis=1), -1, 1)))
    assert ang_n.max() <= 60.0 + 1e-6
    tilt_on = np.degrees(np.arccos(on.axis[:, 2]))
    assert np.all(np.abs(tilt_on - 30.0) <= 12.0 + 1e-6)
    # The ring still turns the table once round.
    psi = np.unwrap(np.arctan2(on.axis[:, 1], on.axis[:, 0]))
    assert abs(np.degrees(psi[-1] - psi[0])) > 270.0


def test_spread_c_leaves_vertical_axes_and_other_modes_alone():
    V, F = plane()
    cc, nrm = _line_on_plane()[:2]
    res = tool_axes(cc, nrm, np.zeros(len(cc), int), V=V, F=F, tool=TOOL,
                    config=AxisConfig(mode="min-rotation"))
    assert res.n_spread == 0 and np.allclose(res.axis, [0, 0, 1])
    cc, nrm = _rounded_square_ring()
    res = tool_axes(cc, nrm, np.zeros(len(cc), int), V=V, F=F, tool=TOOL,
                    config=AxisConfig(mode="normal", smooth_mm=0.0, collision_check=False))
    assert res.n_spread == 0 and np.allclose(res.axis, nrm)


def test_held_axes_are_piecewise_constant_within_the_band_and_turn_little_between_stretches():
    from ofdpath.machine.axis import held_axes
    from ofdpath.machine.stepped import stretches
    rng = np.random.default_rng(11)
    n = 600
    # Ideal axes wandering up to ~25 deg from +Z, through the pole, in two runs.
    t = np.linspace(0.0, 6.0, n)
    ideal = np.column_stack([0.3 * np.sin(t), 0.2 * np.cos(1.7 * t) + 0.01 * rng.normal(size=n),
                             np.ones(n)])
    ideal /= np.linalg.norm(ideal, axis=1, keepdims=True)
    run = (np.arange(n) >= 400).astype(np.int64)
    tol = 3.0
    held = held_axes(ideal, run, tol)
    ang = np.degrees(np.arccos(np.clip(np.sum(held * ideal, axis=1), -1, 1)))
    assert ang.max() <= np.degrees(np.sqrt(2.0) * np.tan(np.radians(tol))) + 1e-9
    change = np.flatnonzero(np.any(np.abs(np.diff(held, axis=0)) > 1e-12, axis=1)) + 1
    assert 399 + 1 in change or 400 in change          # a new run starts a new stretch
    assert 3 < len(change) < n // 20                   # few stretches, not one per point
    # Each stretch takes, of what it allows, the value nearest the previous one: the axis
    # travels less between stretches than with every stretch at its middle.
    g = ideal[:, :2] / ideal[:, 2:3]
    label, mid = stretches(g, np.full((n, 2), np.tan(np.radians(tol))),
                           np.concatenate([[True], run[1:] != run[:-1]]))
    gh = held[:, :2] / held[:, 2:3]
    travel = lambda x: np.abs(np.diff(x, axis=0)).sum()
    assert travel(gh) < travel(mid[label])


def test_fed_link_samples_lean_as_the_track_they_leave_not_along_the_bare_normal():
    # Two anti-parallel passes of a zigzag on a plane joined by a fed link of three samples,
    # each of them a piece of its own (link 1): the link keeps the first pass's lean (the
    # second pass leans the same way, travelling back), so a held axis never turns there.
    from ofdpath.machine.axis import inclined_axes, lean_directions

    V, F = plane()
    x = np.linspace(-10, 10, 21)
    first = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    link = np.column_stack([np.full(3, 10.0), [0.5, 1.0, 1.5], np.zeros(3)])
    second = np.column_stack([x[::-1], np.full_like(x, 2.0), np.zeros_like(x)])
    cc = np.vstack([first, link, second])
    nrm = np.tile([0.0, 0.0, 1.0], (len(cc), 1))
    links = np.concatenate([[2], np.zeros(20), [1, 1, 1], [1], np.zeros(20)]).astype(np.int8)
    piece = np.cumsum(links != 0)
    t = lean_directions(cc, nrm, piece)
    assert np.allclose(t, [1.0, 0.0, 0.0], atol=1e-12)
    bull = ToolConfig(radius_mm=5.0, corner_radius_mm=1.0, shape="bullnose")
    res = inclined_axes(cc, nrm, piece, np.full(len(cc), np.radians(5.0)), V=V, F=F, tool=bull,
                        config=AxisConfig(collision_check=False, smooth_mm=0.0))
    lean = np.degrees(np.arctan2(res.axis[:, 0], res.axis[:, 2]))
    assert np.allclose(lean, 5.0, atol=1e-9)           # the link too (it was 0: the normal)
    assert np.allclose(res.axis[:, 1], 0.0, atol=1e-12)
