import numpy as np

from ofdpath.cutter import lift_clear
from ofdpath.proximity import MeshDistance
from ofdpath.surfaces import cylinder_patch, plane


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
    import doctest

    import ofdpath.cutter as cutter
    from ofdpath.cutter import clamp_to_cone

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
    from ofdpath.cutter import refine_segments

    V, F = cylinder_patch(10.0, 40.0, 80.0, n_around=81, n_along=11)
    dist = MeshDistance(V, F)
    # Two centres on the outside of the convex cylinder whose chord dips into it.
    t = np.radians([-50.0, 50.0])
    centre = np.column_stack([np.zeros(2), 12.0 * np.sin(t), 12.0 * np.cos(t)])
    s = np.sin(np.radians(120.0))
    axis = np.array([[0.0, -s, -0.5], [0.0, s, -0.5]])
    pos, c, ax, _, _ = refine_segments(centre, axis, np.array([2, 0]), dist, 2.0,
                                       max_tilt_from_z_deg=120.0)
    assert len(c) > 2                                  # a midpoint was inserted
    ang = np.degrees(np.arccos(np.clip(ax[:, 2], -1, 1)))
    assert ang.max() <= 120.0 + 1e-9
    _, _, ax_free, _, _ = refine_segments(centre, axis, np.array([2, 0]), dist, 2.0)
    assert np.degrees(np.arccos(np.clip(ax_free[:, 2], -1, 1))).max() > 170.0   # without the limit
