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
