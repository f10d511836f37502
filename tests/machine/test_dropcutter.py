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


def _positions(V, F, tool, m, *, seed, lead_deg=4.0, size=40.0):
    """Cutters touching the wave surface with the axis leaned by the lead along x, in track
    order, a third of them pushed into it by up to 0.5 mm and some lifted clear."""
    rng = np.random.default_rng(seed)
    x = np.tile(np.linspace(6, size - 6, m // 6), 6)[:m]
    y = np.repeat(np.linspace(8, size - 8, 6), m // 6)[:m]
    m = len(x)
    gx = 2 / 7 * np.cos(x / 7) * np.cos(y / 9)
    gy = -2 / 9 * np.sin(x / 7) * np.sin(y / 9)
    n = np.c_[-gx, -gy, np.ones(m)]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    feed = np.c_[np.ones(m), np.zeros(m), gx]
    feed -= np.sum(feed * n, axis=1, keepdims=True) * n
    feed /= np.linalg.norm(feed, axis=1, keepdims=True)
    lam = math.radians(lead_deg)
    u = math.cos(lam) * n + math.sin(lam) * feed
    T = S.tip_from_contact(tool, np.c_[x, y, _wave(x, y)], n, u)
    T += np.where(np.arange(m) % 3 == 0, -rng.uniform(0, 0.5, m), 0.0)[:, None] * u
    T[1::7] += 3.0 * u[1::7]
    return T, u


@pytest.mark.parametrize("tool", TOOLS, ids=lambda t: t.shape)
def test_tree_descent_gives_the_lifts_of_the_grid_search(tool):
    V, F = _grid(161)
    T, U = _positions(V, F, tool, 3000, seed=1)
    # Random axes too (the unit test of the first test), and no triangle in reach.
    rng = np.random.default_rng(2)
    T2 = np.c_[rng.uniform(2, 38, 600), rng.uniform(2, 38, 600), rng.uniform(-3, 3, 600)]
    U2 = np.c_[rng.normal(0, 0.4, 600), rng.normal(0, 0.4, 600), np.ones(600)]
    T = np.concatenate([T, T2, [[20.0, 20.0, 30.0]]])
    U = np.concatenate([U, U2, [[0.0, 0.0, 1.0]]])
    for kw in ({}, {"reach_mm": 35.0}, {"reach_mm": tool.radius_mm, "floor_mm": 0.0}):
        ref = axial_lift(tool, V, F, T, U, search="grid", **kw)
        got = axial_lift(tool, V, F, T, U, **kw)
        assert np.max(np.abs(got - ref)) <= 1e-9
        assert np.mean(got == ref) > 0.99
        assert got[-1] == -1e300 and (ref > 0.1).sum() > 500 and (ref < 0).sum() > 300


def test_tree_nodes_hold_their_faces():
    from ofdpath.machine.dropcutter import drop_tree

    V, F = _grid(41)
    t = drop_tree(V, F)
    tp = drop_tree(V, F, compiled=False)
    for a, b in ((t.centre, tp.centre), (t.radius, tp.radius), (t.normal, tp.normal),
                 (t.lo, tp.lo), (t.hi, tp.hi)):
        assert np.allclose(a, b, rtol=0, atol=1e-12)
    m = len(F)
    width = t.first_leaf + 1
    for k in range(len(t.radius)):
        d = int(math.floor(math.log2(k + 1)))
        span = width >> d
        l0 = (k - (2 ** d - 1)) * span
        faces = t.order[l0 * t.leaf:min((l0 + span) * t.leaf, m)]
        if not len(faces):
            assert t.radius[k] < 0
            continue
        P = V[F[faces]].reshape(-1, 3) - t.centre[k]
        assert np.linalg.norm(P, axis=1).max() <= t.radius[k]
        h = P @ t.normal[k]
        assert h.min() >= t.lo[k] and h.max() <= t.hi[k]
        assert abs(np.linalg.norm(t.normal[k]) - 1) < 1e-12
    # The leaves' slabs are thin on a smooth surface: the bound they give is tight.
    leaves = slice(t.first_leaf, t.first_leaf + -(-m // t.leaf))
    assert np.median(t.hi[leaves] - t.lo[leaves]) < 0.05


def test_plain_python_tree_kernel_equals_the_compiled_one():
    V, F = _grid(61)
    tool = TOOLS[0]
    T, U = _positions(V, F, tool, 120, seed=3)
    got = axial_lift(tool, V, F, T, U, compiled=False)
    ref = axial_lift(tool, V, F, T, U)
    assert np.max(np.abs(got - ref)) <= 1e-12
    with pytest.raises(ValueError, match="search"):
        axial_lift(tool, V, F, T, U, search="all")


def test_edge_bound_is_above_every_sample_of_the_stretch():
    # The corner's samples of an edge are skipped where this bound is no higher than the
    # lift so far: it must hold over the whole stretch, for edges over the flat bottom, the
    # corner and both.
    from ofdpath.machine import dropcutter as D

    a, rc = 4.0, 1.0
    rng = np.random.default_rng(5)
    tight = []
    for _ in range(2000):
        p0 = np.r_[rng.uniform(-6, 6, 2), rng.uniform(-1, 1)]
        d = np.r_[rng.uniform(-4, 4, 2), rng.uniform(-1, 1)]
        aa = d[0] ** 2 + d[1] ** 2
        bb = 2.0 * (p0[0] * d[0] + p0[1] * d[1])
        s0, s1 = np.sort(rng.uniform(0, 1, 2))
        s = np.linspace(s0, s1, 401)
        q = p0[None, :] + s[:, None] * d[None, :]
        rho = np.hypot(q[:, 0], q[:, 1])
        inside = rho <= a + rc
        if not inside.any():
            continue
        val = q[inside, 2] - np.array([D._prof_py(r, a, rc) for r in rho[inside]])
        bound = D._edge_bound(*p0, *d, aa, bb, s0, s1, a, rc)
        assert bound >= val.max()
        tight.append(bound - val.max())
    # And it is a bound worth testing against: often within a tenth of a mm.
    assert len(tight) > 500 and np.median(tight) < 0.1


@pytest.mark.parametrize("search", ["tree", "grid"])
def test_least_lift_gives_the_lifts_above_it(search):
    # A caller that acts only on lifts above a threshold asks for max(lift, threshold): the
    # lifts above it must be the very same numbers.
    V, F = _grid(81)
    tool = TOOLS[0]
    T, U = _positions(V, F, tool, 800, seed=4)
    ref = axial_lift(tool, V, F, T, U, search=search, reach_mm=35.0)
    for least in (0.0, 0.003, 0.5):
        got = axial_lift(tool, V, F, T, U, search=search, reach_mm=35.0, least_mm=least)
        assert np.array_equal(got, np.maximum(ref, least))
        assert (ref > least).sum() > 50 and (ref <= least).sum() > 50
    got = axial_lift(tool, V, F, T[:60], U[:60], search=search, reach_mm=35.0, least_mm=0.003,
                     compiled=False)
    assert np.array_equal(got, np.maximum(ref[:60], 0.003))
