import doctest

import numpy as np

from ofdpath.machine.cutter import (
    lift_clear, clamp_to_cone, refine_segments, push_clear, clear_retracts, ray_clear,
)
from ofdpath.surface.proximity import MeshDistance
from ofdpath.surface.builtin import cylinder_patch, plane, height_field, sphere_cap
import ofdpath.machine.cutter as cutter


def _then_straight_up(machine, centre, axis, r):
    """Joints and rapid flags of fed moves through the ball centres ``centre`` (a rapid onto
    the first), then a G0 20 mm straight up in machine Z."""
    from ofdpath.machine.ik import ik

    joints = ik(machine, centre - r * axis, axis, tool_radius_mm=r)
    up = joints[-1].copy()
    up[2] += 20.0
    J = np.vstack([joints, up])
    rapid = np.zeros(len(J), bool)
    rapid[0] = rapid[-1] = True
    return J, rapid


def test_plane_centres_are_left_alone():
    V, F = plane(40.0, 21)
    d = MeshDistance(V, F)
    c = np.array([[0.0, 0.0, 2.0], [5.0, -3.0, 2.0]])
    res = lift_clear(c, np.tile([0, 0, 1.0], (2, 1)), d, 2.0)
    assert np.all(res.lift_mm == 0) and res.ok.all()
    assert np.allclose(res.centre, c)


def test_ball_in_a_groove_narrower_than_the_ball_is_lifted_to_touch_the_walls():
    # A concave half-pipe of radius 1.5 with a ball of radius 2: the centre at cc + r n
    # (0.5 mm above the axis... below the rim) is 1.5 - ... from the walls: it must rise until
    # it is exactly r from the surface.
    rho, r = 1.5, 2.0
    V, F = cylinder_patch(radius=rho, length=20, half_angle_deg=80, n_around=161, n_along=41,
                          concave=True)
    d = MeshDistance(V, F)
    cc = np.array([[0.0, 0.0, 0.0]])           # bottom of the groove
    c0 = cc + r * np.array([[0.0, 0.0, 1.0]])
    assert d.distance(c0)[0] < r - 0.1          # the naive centre gouges
    res = lift_clear(c0, np.array([[0.0, 0.0, 1.0]]), d, r)
    assert res.ok.all() and res.lift_mm[0] > 0.1
    dist = d.distance(res.centre)[0]
    assert r - 1e-3 - 1e-9 <= dist <= r + 2e-3
    # Geometry: the centre rises until it clears the groove's rim (80 deg on each side).
    a = np.radians(80.0)
    rim = np.array([0.0, rho * np.sin(a), rho - rho * np.cos(a)])
    assert np.linalg.norm(res.centre[0] - rim) >= r - 1e-3


def test_unclearable_points_are_reported():
    V, F = cylinder_patch(radius=1.0, length=20, half_angle_deg=85, n_around=161, concave=True)
    d = MeshDistance(V, F)
    c0 = np.array([[0.0, 0.0, 2.0]])
    res = lift_clear(c0, np.array([[0.0, 0.0, 1.0]]), d, 2.0, max_lift_mm=0.01)
    assert not res.ok[0]


def test_clamp_to_cone_keeps_azimuth_and_leaves_axes_inside_alone():
    assert doctest.testmod(cutter).failed == 0
    rng = np.random.default_rng(1)
    a = rng.normal(size=(500, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    out = clamp_to_cone(a, 120.0)
    ang = np.degrees(np.arccos(np.clip(out[:, 2], -1, 1)))
    assert ang.max() <= 120.0 + 1e-9
    assert np.allclose(np.linalg.norm(out, axis=1), 1.0)
    inside = np.degrees(np.arccos(np.clip(a[:, 2], -1, 1))) <= 120.0
    assert np.array_equal(out[inside], a[inside])
    # Outside: the same azimuth, on the cone's rim.
    az_in = np.arctan2(a[~inside, 1], a[~inside, 0])
    az_out = np.arctan2(out[~inside, 1], out[~inside, 0])
    assert np.allclose(np.angle(np.exp(1j * (az_in - az_out))), 0.0, atol=1e-9)
    assert np.allclose(ang[~inside], 120.0)


def test_inserted_midpoint_between_steep_axes_stays_in_the_tilt_range():
    """Two axes 120 deg from +Z on opposite sides average to straight down; the point that
    refine_segments inserts between them must still be one the table can tilt to."""
    V, F = cylinder_patch(10.0, 40.0, 80.0, n_around=81, n_along=11)
    dist = MeshDistance(V, F)
    # Two centres on the outside of the convex cylinder whose chord dips into it.
    t = np.radians([-50.0, 50.0])
    centre = np.column_stack([np.zeros(2), 12.0 * np.sin(t), 12.0 * np.cos(t)])
    s = np.sin(np.radians(120.0))
    axis = np.array([[0.0, -s, -0.5], [0.0, s, -0.5]])
    pos, c, ax, _, _, _ = refine_segments(centre, axis, np.array([2, 0]), dist, 2.0,
                                       max_tilt_from_z_deg=120.0)
    assert len(c) > 2                                  # a midpoint was inserted
    ang = np.degrees(np.arccos(np.clip(ax[:, 2], -1, 1)))
    assert ang.max() <= 120.0 + 1e-9
    _, _, ax_free, _, _, _ = refine_segments(centre, axis, np.array([2, 0]), dist, 2.0)
    assert np.degrees(np.arccos(np.clip(ax_free[:, 2], -1, 1))).max() > 170.0   # without the limit


def _floor_and_lip(lip_z: float = 4.5):
    """A floor z = 0 and, above its x < 0 half, an overhanging lip (a plate at ``lip_z`` whose
    faces look down at the floor)."""
    V0, F0 = plane(20.0, 41)
    V1, F1 = height_field(lambda x, y: 0.0 * x + lip_z, (-10.0, 0.0), (-10.0, 10.0), 21, 41)
    return np.vstack([V0, V1]), np.vstack([F0, F1[:, ::-1] + len(V0)])


def test_push_clear_moves_out_along_the_gradient_and_never_through_the_surface():
    V, F = plane(40.0, 21)
    d = MeshDistance(V, F)
    p = np.array([[1.0, 2.0, 0.5], [3.0, -1.0, 2.5], [0.0, 0.0, -0.5]])
    res = push_clear(p, d, 2.0, tol_mm=0.001)
    # Inside the offset: straight up to r; already clear: untouched; behind the plane: refused.
    assert res.ok.tolist() == [True, True, False]
    assert np.allclose(res.centre[0], [1.0, 2.0, 2.0005])
    assert np.allclose(res.lift_mm[:2], [1.5005, 0.0])
    assert np.array_equal(res.centre[1:], p[1:])
    # Between the floor and the lip (4.5 mm apart, ball 2 mm): pushed into the gap, clear of both.
    V, F = _floor_and_lip()
    d = MeshDistance(V, F)
    res = push_clear(np.array([[-5.0, 0.0, 3.8]]), d, 2.0, tol_mm=0.001)
    assert res.ok[0] and d.distance(res.centre)[0] >= 2.0 - 0.001
    assert 2.0 <= res.centre[0, 2] <= 2.5 and abs(res.centre[0, 0] + 5.0) < 1e-9


def test_refined_chords_climbing_out_from_under_a_lip_clear_the_lip():
    """A ball under an overhang and one beyond it, with vertical axes: lifting inserted points
    up the axis runs them into the lip round after round; every fed chord of the refined path
    must stay clear (probed densely here)."""
    V, F = _floor_and_lip()
    dist = MeshDistance(V, F)
    r = 2.0
    centre = np.array([[-3.0, 0.0, 2.0], [3.0, 0.0, 6.6]])
    assert dist.distance(centre).min() >= r - 1e-9
    axis = np.tile([0.0, 0.0, 1.0], (2, 1))
    pos, c, ax, contact, normal, broken = refine_segments(centre, axis, np.array([2, 0]), dist, r)
    assert not broken.any()
    assert len(c) > 2 and np.all(np.diff(pos) > 0)
    f = np.linspace(0.0, 1.0, 201)
    chords = c[:-1, None] + f[None, :, None] * (c[1:] - c[:-1])[:, None]
    assert dist.distance(chords.reshape(-1, 3)).min() >= r - 0.004
    # The contacts are on the surface and the centres r along their normals.
    assert np.allclose(np.linalg.norm(c - contact, axis=1).min(), r, atol=0.004)


def test_a_retract_under_an_overhang_turns_the_tool_until_its_line_is_clear():
    """A ball on the floor under a lip 8 mm up: straight up the vertical axis the retract (and
    the plunge, reversed) would run into the lip. The point must get a turned copy whose line
    clears the part, reached by turning in place; points in the open are left alone."""
    V, F = _floor_and_lip(8.0)
    dist = MeshDistance(V, F)
    r = 2.0
    box = (V.min(axis=0), V.max(axis=0))
    z = np.array([0.0, 0.0, 1.0])
    # Two pieces: one in the open (x > 2), one ending under the lip; each starts with a retract.
    centre = np.array([[5.0, 0.0, 2.0], [6.0, 0.0, 2.0], [-3.0, 0.0, 2.0], [-5.0, 0.0, 2.0]])
    axis = np.tile(z, (4, 1))
    normal = np.tile(z, (4, 1))
    link = np.array([2, 0, 2, 0])
    ok0 = ray_clear(centre, axis, dist, r, box=box)
    assert ok0.tolist() == [True, True, False, False]
    src, ax, lk, turned, left = clear_retracts(centre, axis, normal, link, dist, r, box=box,
                                               max_tilt_from_z_deg=120.0)
    assert len(left) == 0
    # The lip piece arrives on a turned copy of its first point and leaves from one of its last.
    assert src.tolist() == [0, 1, 2, 2, 3, 3]
    assert lk.tolist() == [2, 0, 2, 1, 0, 1]
    assert turned.tolist() == [False, False, True, False, False, True]
    assert np.array_equal(ax[~turned], axis[src[~turned]])
    assert ray_clear(centre[src], ax, dist, r, box=box)[turned].all()
    # The turned axes stay inside the tilt range and keep the contact on the ball.
    assert np.all(ax[turned] @ z >= np.cos(np.radians(85.0)) - 1e-12)
    # Nothing to turn in the open: the arrays come back as they were.
    src2, ax2, lk2, turned2, _ = clear_retracts(centre[:2], axis[:2], normal[:2], link[:2], dist,
                                                r, box=box, max_tilt_from_z_deg=120.0)
    assert src2.tolist() == [0, 1] and not turned2.any() and np.array_equal(lk2, link[:2])


def test_ray_clear_finds_a_wall_beside_the_line_but_not_one_beyond_the_ball():
    V, F = _floor_and_lip(8.0)
    dist = MeshDistance(V, F)
    box = (V.min(axis=0), V.max(axis=0))
    up = np.array([[0.0, 0.0, 1.0]])
    # 2.1 mm beside the lip's edge the ball passes it; 1.9 mm beside, it grazes it.
    assert ray_clear(np.array([[2.1, 0.0, 2.0]]), up, dist, 2.0, box=box)[0]
    assert not ray_clear(np.array([[1.9, 0.0, 2.0]]), up, dist, 2.0, box=box)[0]


def test_an_end_no_axis_clears_is_reported():
    """A ball inside a nearly closed shell (open only straight down, past the tilt range): no
    retract line is clear, so the point is reported for the caller to leave out."""
    V, F = sphere_cap(radius=10.0, half_angle_deg=170.0, n_rings=60, concave=True)
    V, F = V * [1.0, 1.0, -1.0], F[:, ::-1]      # the opening at the bottom
    dist = MeshDistance(V, F)
    c = np.array([[0.0, 0.0, -8.0]])
    assert dist.distance(c)[0] > 2.0
    z = np.array([[0.0, 0.0, 1.0]])
    src, ax, lk, turned, left = clear_retracts(c, z, z, np.array([2]), dist, 2.0,
                                               box=(V.min(axis=0), V.max(axis=0)),
                                               max_tilt_from_z_deg=120.0)
    assert left.tolist() == [0] and not turned.any() and src.tolist() == [0]


def _floor_and_wall(x_wall: float = 0.0, height: float = 6.0):
    """A floor z = 0 for x < ``x_wall`` and a steep wall rising ``height`` mm over 0.4 mm
    beyond it (a crown's fissure beside a cusp, sharpened)."""
    return height_field(lambda X, Y: height * np.clip((X - x_wall) / 0.4, 0.0, 1.0),
                        (-8.0, 4.0), (-6.0, 6.0), 121, 61)


def test_a_shank_wider_than_the_ball_is_swept_up_the_retract_line():
    """Ball r = 1 mm on the floor 1.5 mm from a wall, shank 4 mm across (the defaults with
    --tool-radius 1): the ball's line up the vertical axis is clear, the shank's is not, and
    the verifier counts that retract as a rapid touching the part (its shank starts one shank
    radius above the ball centre, where the wall is 1.5 mm away): a real contact of the
    verifier's tool, not a false positive. ray_clear must see it, the pose check must see it,
    and clear_retracts must turn the tool to an axis whose retract the verifier passes."""
    from ofdpath.check.verify import verify_moves
    from ofdpath.config import ToolConfig
    from ofdpath.machine.axis import Clearance
    from ofdpath.machine.machines import load_machine

    V, F = _floor_and_wall()
    dist = MeshDistance(V, F)
    box = (V.min(axis=0), V.max(axis=0))
    tool = ToolConfig(radius_mm=1.0, scallop_mm=0.05, feed_mm_s=10.0, shank_diameter_mm=4.0)
    r, rs = tool.radius_mm, tool.shank_diameter_mm / 2
    machine = load_machine("haas-vf2tr")
    z = np.array([0.0, 0.0, 1.0])
    centre = np.array([[-4.0, 0.0, r], [-1.5, 0.0, r]])     # a fed move toward the wall
    axis = np.tile(z, (2, 1))
    link = np.array([2, 0])

    def rapid_contacts(c, ax):
        """The verifier's rapid contacts of: fed moves through ``c``, then G0 straight up."""
        J, rapid = _then_straight_up(machine, c, ax, r)
        v = verify_moves(V, F, np.tile(z, (len(V), 1)), J, rapid, tool=tool, machine=machine,
                         samples=500)
        return v.rapid_contacts

    assert dist.distance(centre[1:])[0] >= r - 1e-9           # the ball itself only touches
    assert rapid_contacts(centre, axis) == 1                   # the verifier: a real contact
    assert ray_clear(centre[1:], axis[1:], dist, r, box=box)[0]   # the ball alone: clear
    assert not ray_clear(centre[1:], axis[1:], dist, r, box=box, shank_radius_mm=rs)[0]
    assert ray_clear(centre[:1], axis[:1], dist, r, box=box, shank_radius_mm=rs)[0]
    # The pose itself: the shank is in the wall while the ball cuts there.
    assert Clearance(V, F, tool).collides(centre, axis).tolist() == [False, True]

    src, ax, lk, turned, left = clear_retracts(
        centre, axis, np.tile(z, (2, 1)), link, dist, r, box=box, max_tilt_from_z_deg=120.0,
        shank_radius_mm=rs)
    assert len(left) == 0 and turned.tolist() == [False, False, True]
    assert src.tolist() == [0, 1, 1] and lk.tolist() == [2, 0, 1]
    assert ax[2, 0] < 0.0                                      # leaning away from the wall
    assert rapid_contacts(centre[src], ax) == 0


def test_retract_lines_keep_the_rapid_clearance_from_a_wall_beside_them():
    """Ball r = 2 mm on the floor 1.9 mm from the foot of a steep wall: straight up the
    vertical axis the ball passes the wall by less than RAPID_CLEARANCE_MM, which a bare
    contact test accepts. The rapid part of
    the line (beyond the approach distance) must keep RAPID_CLEARANCE_MM, so clear_retracts
    turns the tool; the verifier's own simulation of the retract measures both."""
    from types import SimpleNamespace

    from ofdpath.check.verify import rapid_clearance
    from ofdpath.config import ToolConfig
    from ofdpath.machine.cutter import APPROACH_MM, RAPID_CLEARANCE_MM
    from ofdpath.machine.machines import load_machine

    V, F = _floor_and_wall()
    dist = MeshDistance(V, F)
    box = (V.min(axis=0), V.max(axis=0))
    tool = ToolConfig(radius_mm=2.0)
    r = tool.radius_mm
    machine = load_machine("haas-vf2tr")
    z = np.array([0.0, 0.0, 1.0])
    centre = np.array([[-5.0, 0.0, r], [-1.9, 0.0, r]])     # a fed move toward the wall
    axis = np.tile(z, (2, 1))

    def least_rapid_clearance(c, ax):
        """The verifier's least clearance of the G0 straight up from the last point."""
        J, rapid = _then_straight_up(machine, c, ax, r)
        clear = rapid_clearance(SimpleNamespace(V=V, F=F), SimpleNamespace(joints=J, rapid=rapid),
                                tool=tool, machine=machine, lift_off_mm=APPROACH_MM)
        return clear[-1]

    assert dist.distance(centre[1:])[0] >= r - 1e-9           # the ball only touches the floor
    before = least_rapid_clearance(centre, axis)
    assert 0.05 < before < RAPID_CLEARANCE_MM                  # no contact, but too close
    assert ray_clear(centre[1:], axis[1:], dist, r, box=box)[0]
    assert not ray_clear(centre[1:], axis[1:], dist, r, box=box,
                         clearance_mm=RAPID_CLEARANCE_MM)[0]
    src, ax, lk, turned, left = clear_retracts(centre, axis, axis.copy(), np.array([2, 0]), dist,
                                               r, box=box, max_tilt_from_z_deg=120.0)
    assert len(left) == 0 and turned.tolist() == [False, False, True]
    assert ax[2, 0] < 0.0                                      # leaning away from the wall
    assert least_rapid_clearance(centre[src], ax) >= RAPID_CLEARANCE_MM
