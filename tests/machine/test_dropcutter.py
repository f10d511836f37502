"""Drop-cutter along any axis for ball, bull-nose and flat cutters: after the lift the cutter
touches a mesh without cutting into it, checked against the cutter's signed distance over a
much finer sampling of the same surface; closed forms on a plane; chords over a dome
refined."""

import math

import numpy as np
import pytest

from ofdpath.config import ToolConfig
from ofdpath.machine import shape as S
from ofdpath.machine.dropcutter import axial_lift, drop_clear, refine_drop
from ofdpath.surface.builtin import height_field, plane

TOOLS = [ToolConfig(radius_mm=5, corner_radius_mm=1, shape="bullnose"),
         ToolConfig(radius_mm=3, shape="flat"), ToolConfig(radius_mm=2)]


def _wave(x, y):
    return 2 * np.sin(x / 7) * np.cos(y / 9)


def _grid(n, size=40.0):
    x = np.linspace(0, size, n)
    X, Y = np.meshgrid(x, x)
    V = np.c_[X.ravel(), Y.ravel(), _wave(X, Y).ravel()]
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    return V, np.r_[np.c_[a, c, b], np.c_[b, c, d]]


@pytest.mark.parametrize("tool", TOOLS, ids=lambda t: t.shape)
def test_lifted_cutter_touches_without_cutting(tool):
    V, F = _grid(121)
    rng = np.random.default_rng(0)
    m = 300
    T = np.c_[rng.uniform(10, 30, m), rng.uniform(10, 30, m), np.zeros(m)]
    T[:, 2] = _wave(T[:, 0], T[:, 1]) - 0.5                 # every cutter starts inside
    U = np.c_[rng.normal(0, 0.25, m), rng.normal(0, 0.25, m), np.ones(m)]
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    tip, lift, ok = drop_clear(tool, V, F, T, U)
    assert ok.all() and (lift > 0.4).all()
    # The mesh's own points (vertices and a fine sampling of its faces) against the cutter.
    from scipy.spatial import cKDTree
    tri = V[F]
    w = rng.dirichlet([1, 1, 1], size=(len(F), 4))
    Q = np.concatenate([V, np.einsum("fkj,fjd->fkd", w, tri).reshape(-1, 3)])
    kt = cKDTree(Q[:, :2])
    worst, touch = 0.0, []
    for i in range(0, m, 10):
        ids = kt.query_ball_point(tip[i, :2], tool.radius_mm * 1.6 + 1)
        d = S.sdf(tool, Q[ids], tip[i], U[i])
        worst = min(worst, float(d.min()))
        touch.append(float(d.min()))
    assert worst > -2e-3                 # nothing inside (sampling of the edges: < step²/8rc)
    assert np.median(touch) < 0.02       # and it rests on the mesh


@pytest.mark.parametrize("depth", [0.3, 20.0])
def test_plane_lifts_are_closed_form(depth):
    # 20 mm deep: the plane meets the axis far up the reach (only the cells round the axis
    # up there are searched).
    V, F = plane(60.0, 31)
    for tool in TOOLS:
        lam = math.radians(10.0)
        u = np.array([[math.sin(lam), 0.0, math.cos(lam)]])
        tip = np.array([[0.0, 0.0, -depth]])
        # The lowest point of the tilted cutter sits at the tip's height minus the drop of its
        # rim/corner: the lift that puts it on z = 0.
        a, rc = tool.core_radius_mm, tool.corner_radius_mm
        low = -a * math.sin(lam) - rc * (1 - math.cos(lam))
        lift = axial_lift(tool, V, F, tip, u, reach_mm=35.0)[0]
        assert lift * math.cos(lam) == pytest.approx(depth - low, abs=2e-3)


def test_chords_over_a_dome_are_refined():
    tool = TOOLS[0]
    V, F = height_field(lambda x, y: -0.004 * x * x, (-30, 30), (-30, 30), 121, 121)
    # Two positions 20 mm apart on the dome, vertical axis, touching: the chord between cuts in.
    x = np.array([-10.0, 10.0])
    tip = np.c_[x, np.zeros(2), -0.004 * x * x]
    u = np.tile([0, 0, 1.0], (2, 1))
    tip, _, _ = drop_clear(tool, V, F, tip, u)
    mid = 0.5 * (tip[0] + tip[1])
    assert axial_lift(tool, V, F, mid[None], u[:1])[0] > 0.05
    pos, t2, a2, lifts = refine_drop(tool, V, F, tip, u, np.array([2, 0]), rounds=8)
    assert len(pos) > 2 and np.all(np.diff(pos) > 0)
    # Every inserted position and every new chord midpoint is clear.
    assert np.all(axial_lift(tool, V, F, t2, a2) <= 2e-3)
    mids = 0.5 * (t2[1:] + t2[:-1])
    assert np.all(axial_lift(tool, V, F, mids, a2[1:]) <= 0.01)
