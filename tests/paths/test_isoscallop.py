"""Iso-scallop rings: the fast-marching distance, and rings one local strip width apart."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import Delaunay

from ofdpath.paths import isoscallop as S
from ofdpath.config import PlanConfig, ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.surface.intake import from_arrays
from ofdpath.field.ofd import flat_strip_width, strip_width, widths
from ofdpath.plan.planner import plan, prepare
from ofdpath.plan import settle
from ofdpath.plan.candidates import auto_candidates, make_tracks
from ofdpath.surface.builtin import plane, sphere_cap, cylinder_patch
from ofdpath.surface.curvature import principal_curvature
from ofdpath.surface.locate import SurfaceMap
from ofdpath.paths.width import WidthModel

TOOL = ToolConfig(radius_mm=2.0, scallop_mm=0.1, feed_mm_s=35.0)
W_FLAT = flat_strip_width(TOOL)


def _flat(n: int = 41, size: float = 20.0):
    V, F = plane(size, n)
    return V, F


def test_line_source_is_exact_on_a_grid():
    # A straight front crosses every triangle as a plane wave: the distance to the edge
    # x = x_min is x - x_min to rounding, on both diagonals of the grid.
    V, F = _flat()
    src = np.flatnonzero(np.isclose(V[:, 0], V[:, 0].min()))
    d = S.weighted_distance(V, F, src)
    assert np.abs(d - (V[:, 0] - V[:, 0].min())).max() < 1e-9


def test_cost_weights_each_face():
    # Cost 1 left of x = 0, cost 3 right of it: d = x + 10 on the left, 10 + 3 x on the right.
    V, F = _flat()
    cost = np.where(V[F].mean(axis=1)[:, 0] < 0.0, 1.0, 3.0)
    src = np.flatnonzero(np.isclose(V[:, 0], -10.0))
    d = S.weighted_distance(V, F, src, cost)
    x = V[:, 0]
    expect = np.where(x <= 0.0, x + 10.0, 10.0 + 3.0 * x)
    assert np.abs(d - expect).max() < 1e-9
    # A constant cost scales the distance.
    d2 = S.weighted_distance(V, F, src, np.full(len(F), 2.5))
    assert np.allclose(d2, 2.5 * (x + 10.0), atol=1e-9)


def test_point_source_on_an_irregular_mesh():
    rng = np.random.default_rng(3)
    xy = np.vstack([[0.0, 0.0], rng.uniform(-1.0, 1.0, (6000, 2))])
    F = Delaunay(xy).simplices.astype(np.int64)
    V = np.column_stack([xy, np.zeros(len(xy))])
    d = S.weighted_distance(V, F, [0])
    r = np.linalg.norm(xy, axis=1)
    far = r > 0.2
    rel = d[far] / r[far] - 1.0
    # First order: never shorter than the straight line by more than rounding, a few per
    # cent longer at worst, about 1 % typically.
    assert rel.min() > -1e-6
    assert rel.max() < 0.08 and np.median(rel) < 0.02


def test_bad_costs_and_sources_are_refused():
    V, F = _flat(5, 4.0)
    with pytest.raises(ConfigError, match="face costs"):
        S.weighted_distance(V, F, [0], np.zeros(len(F)))
    with pytest.raises(ConfigError, match="face costs"):
        S.weighted_distance(V, F, [0], np.full(len(F), np.nan))
    with pytest.raises(ConfigError, match="no source"):
        S.weighted_distance(V, F, [])


@pytest.fixture(scope="module")
def cap_plan():
    V, F = sphere_cap(radius=10.0, half_angle_deg=60.0, n_rings=60)
    cfg = PlanConfig(tool=TOOL, strategy="iso-scallop", verify_samples=60000)
    return plan(from_arrays(V, F, name="cap"), cfg)


@pytest.mark.slow
def test_rings_are_one_convex_strip_apart_on_a_sphere(cap_plan):
    # The boundary of the cap is a circle about the pole: the rings are circles of latitude,
    # their geodesic distance from the boundary R (θ_max - θ), and neighbours 0.95 w apart with
    # w the CONVEX strip width (eq 2.1, κ = -1/R), 9 % narrower than the flat one.
    R = 10.0
    tp = make_tracks(cap_plan.analysis, "iso-scallop", None)
    P = tp.cc - np.array([0.0, 0.0, tp.cc[:, 2].max() - R])       # sphere centre at the origin
    theta = np.arccos(np.clip(P[:, 2] / np.linalg.norm(P, axis=1), -1, 1))
    s = R * (np.radians(60.0) - theta)
    rings = [s[(tp.track == k) & (tp.link == 0)] for k in np.unique(tp.track)]
    rings = [r for r in rings if len(r) > 20]
    mean = np.array([r.mean() for r in rings])
    # Each ring keeps its distance to the boundary (a circle, to the solver's first order).
    assert max(float(np.ptp(r)) for r in rings) < 0.1 * W_FLAT
    w = float(strip_width(-1.0 / R, tool=TOOL))
    gaps = np.diff(np.sort(mean))
    assert abs(np.median(gaps) / (S.SAFETY * w) - 1.0) < 0.03
    assert abs(mean.min() - 0.5 * S.SAFETY * w) < 0.1 * w          # half a strip in


@pytest.mark.slow
def test_isoscallop_program_meets_the_bars(cap_plan):
    v = cap_plan.program.verify
    assert cap_plan.program.strategy == "iso-scallop"
    assert v.scallop_ok_fraction >= 0.995 and v.max_gouge_mm <= 0.01
    assert v.rapid_contacts == 0


@pytest.mark.slow
def test_auto_weighs_isoscallop(cap_plan):
    assert ("iso-scallop", None) in auto_candidates(cap_plan.analysis)


class _Sim:
    """The per-sample arrays of a simulation result that local_factors reads."""

    def __init__(self, points, residual):
        self.points = points
        self.residual = residual
        self.reachable = np.ones(len(points), bool)
        self.counted = np.ones(len(points), bool)


def test_local_factors_follow_the_residual():
    # Residual 0.04 mm on the left half of a plane and 0.4 mm on the right: with h = 0.1 the
    # spacing may be sqrt(2.5) = 1.58 times as wide on the left and must be half as wide on
    # the right (floored at 0.7); within a strip of the middle the higher residual wins.
    lo, hi = S.ADAPT_RANGE
    assert (lo, hi) == (0.7, 2.0)
    V, F = _flat(81, 20.0)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-10, 10, (40000, 2)), np.zeros(40000)])
    res = np.where(pts[:, 0] < 0.0, 0.04, 0.4)
    res[:50] = np.inf                          # uncut samples round (-8, -8): no slack there
    pts[:50, :2] = rng.uniform(-8.2, -7.8, (50, 2))
    f = S.local_factors(V, F, _Sim(pts, res), scallop_mm=0.1, radius_mm=2.0)
    cx = V[F].mean(axis=1)[:, 0]
    far = np.abs(cx) > 2.0 * W_FLAT
    cy = V[F].mean(axis=1)[:, 1]
    spot = np.hypot(cx + 8.0, cy + 8.0) < 0.5
    left = far & (cx < 0) & (np.hypot(cx + 8.0, cy + 8.0) > 2.5 * W_FLAT)
    assert np.all(f[left] == pytest.approx(np.sqrt(2.5)))
    assert np.all(f[spot] == pytest.approx(lo))
    assert np.all(f[far & (cx > 0)] == pytest.approx(lo))
    assert np.all(f[np.abs(cx) < 0.5 * W_FLAT] == pytest.approx(lo))
    # Where the residual is exactly h nothing changes; a previous factor is carried.
    g = S.local_factors(V, F, _Sim(pts[50:], np.full(len(pts) - 50, 0.1)), scallop_mm=0.1,
                        radius_mm=2.0, previous=np.full(len(F), 1.2))
    assert np.allclose(g, 1.2)
    h = S.local_factors(V, F, _Sim(pts[50:], np.full(len(pts) - 50, 0.064)), scallop_mm=0.1,
                        radius_mm=2.0)
    assert np.allclose(h, 1.25)


def test_local_factors_open_out_where_the_ball_cannot_reach():
    # A groove x in (-2, 2) the ball cannot reach: its faces take the top of the range, the
    # reachable sides (residual h) keep 1, and faces within a strip of them follow them.
    V, F = _flat(81, 20.0)
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-10, 10, (40000, 2)), np.zeros(40000)])
    sim = _Sim(pts, np.full(len(pts), 0.1))
    sim.reachable = np.abs(pts[:, 0]) >= 2.0
    f = S.local_factors(V, F, sim, scallop_mm=0.1, radius_mm=2.0)
    cx = V[F].mean(axis=1)[:, 0]
    assert np.all(f[np.abs(cx) < 1.5] == S.ADAPT_RANGE[1])
    assert np.allclose(f[np.abs(cx) > 2.5], 1.0)


class _V:
    def __init__(self, ok):
        self.scallop_ok_fraction = ok
        self.passed = ok >= 0.995


class _P:
    def __init__(self, ok, t):
        self.verify = _V(ok)
        self.time_s = t
        self.toolpath = SimpleNamespace(meta={})
        self.width_factor = 1.0


def _adapt(monkeypatch, start, trials):
    monkeypatch.setattr(settle, "local_factors", lambda V, F, v, **kw: np.ones(len(F)))
    seq = iter(trials)
    result = SimpleNamespace(mesh=SimpleNamespace(V=np.zeros((3, 3)), F=np.array([[0, 1, 2]])),
                             config=SimpleNamespace(tool=TOOL))
    return settle.adapt_locally(result, start, lambda factor, lf: next(seq), "")


def test_adaptation_keeps_the_fastest_round_that_meets_the_bar(monkeypatch):
    start = _P(0.997, 45.8)
    a, b, c = _P(0.988, 42.2), _P(0.9967, 41.3), _P(0.998, 42.7)
    got, notes = _adapt(monkeypatch, start, [a, b, c])
    assert got is b and len(notes) == 3 and notes[1].endswith(": kept")


def test_adaptation_hands_the_nearest_round_to_the_repairs(monkeypatch):
    # No round meets the bar: the repairs go on from the round closest to it, not from the
    # start (beetle: 95.1 % at the start, 98.98 % after the third round).
    start = _P(0.951, 200.1)
    a, b, c = _P(0.9875, 213.7), _P(0.9898, 216.7), _P(0.9888, 222.6)
    got, notes = _adapt(monkeypatch, start, [a, b, c])
    assert got is b and "no round met the bar" in notes[-1]
    # Rounds no nearer than the start leave it.
    start = _P(0.99, 100.0)
    got, _ = _adapt(monkeypatch, start, [_P(0.98, 90.0), _P(0.985, 95.0), _P(0.97, 80.0)])
    assert got is start


@pytest.mark.parametrize("concave", [False, True])
def test_narrowest_width_on_a_cylinder(concave):
    # Across the axis the curvature is ∓1/R, along it 0: the narrowest strip of the convex bar
    # is eq 2.1 at -1/R (narrower than flat), of the concave half-pipe the flat one (0 along
    # the axis), whatever direction the faces' tangent basis starts from.

    R = 8.0
    m = from_arrays(*cylinder_patch(radius=R, concave=concave, axis="y"), name="cyl")
    curv = principal_curvature(m.V, m.F, m.vertex_normals)
    smap = SurfaceMap(m.V, m.F, m.V[:, :2], m.vertex_normals, loops=m.boundary_loops)
    width = WidthModel(TOOL, curv, m.F)
    fid, centre, nrm = smap.face_centres
    w = S.narrowest_widths(smap, width, fid, centre, nrm)
    inner = np.abs(m.V[m.F].mean(axis=1)[:, 1]) < 15.0
    inner &= np.abs(np.arcsin(np.clip(m.V[m.F].mean(axis=1)[:, 0] / R, -1, 1))) < np.radians(45)
    expect = float(strip_width(0.0 if concave else -1.0 / R, tool=TOOL))
    assert np.allclose(w[inner], expect, rtol=0.02)
    # Never wider than the width across any of 16 directions.
    t0 = np.cross(nrm, [0.0, 1.0, 0.0])
    t0 /= np.linalg.norm(t0, axis=1, keepdims=True)
    t1 = np.cross(nrm, t0)
    for a in np.linspace(0.0, np.pi, 16, endpoint=False):
        t = np.cos(a) * t0 + np.sin(a) * t1
        assert np.all(w <= S.face_widths(smap, width, fid, centre, nrm, t) * (1 + 1e-6))
    # Given the smallest curvature (the analysis keeps it for every solve), the same widths.
    kmin = S.smallest_curvature(curv, m.F, fid, centre, nrm)
    assert np.array_equal(S.narrowest_widths(smap, width, fid, centre, nrm, kappa_min=kmin), w)


@pytest.mark.slow
def test_rings_round_a_hole_meet_the_bars():
    # Two boundary loops: the rings grow from the outline and from the hole and meet between
    # them, where the last rings of the two fronts may be up to two steps apart; the
    # simulation-driven spacing and the repairs close that.
    V, F = plane(30.0, 61)
    c = V[F].mean(axis=1)
    F = F[np.hypot(c[:, 0], c[:, 1]) > 5.0]
    used = np.unique(F)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    m = from_arrays(V[used], remap[F], name="holed")
    assert len(m.boundary_loops) == 2
    r = plan(m, PlanConfig(tool=TOOL, strategy="iso-scallop", verify_samples=60000))
    assert r.program.verify.passed
    # Rings round the hole: some CC points lie within a strip of its edge.
    rad = np.hypot(r.program.cc[:, 0] - r.program.cc[:, 0].mean(), r.program.cc[:, 1] - r.program.cc[:, 1].mean())
    assert rad.min() < 5.0 + W_FLAT


def test_weighted_distance_with_the_map_s_vertex_faces_is_the_same():
    rng = np.random.default_rng(5)
    xy = rng.uniform(-1.0, 1.0, (800, 2))
    F = Delaunay(xy).simplices.astype(np.int64)
    V = np.column_stack([xy, 0.1 * np.sin(3 * xy[:, 0])])
    smap = SurfaceMap(V, F, xy)
    cost = 1.0 + rng.random(len(F))
    direct = S.weighted_distance(V, F, [0, 1], cost)
    assert np.array_equal(direct, S.weighted_distance(V, F, [0, 1], cost, around=smap.vertex_faces))


def test_rings_from_the_analysis_curvature_are_the_rings_from_scratch():
    # make_tracks hands the analysis' face_kappa_min to the solves: the rings are those of a
    # solve that computes it itself, number for number.
    V, F = sphere_cap(radius=10.0, half_angle_deg=50.0, n_rings=30)
    a = prepare(from_arrays(V, F, name="cap"), PlanConfig(tool=TOOL, strategy="iso-scallop"))
    assert a.face_kappa_min is a.face_kappa_min and len(a.face_kappa_min) == len(a.mesh.F)
    assert np.all(a.face_kappa_min < 0)                   # convex: -1/R in every direction
    tp = make_tracks(a, "iso-scallop", None, width_factor=0.9)
    width = WidthModel(TOOL, a.curvature, a.mesh.F,
                       width_fn=lambda k, k_along=0.0: 0.9 * widths(k, k_along, tool=TOOL)[0])
    ref = S.isoscallop_tracks(a.smap, width, chord_tol_mm=a.config.chord_tol_mm,
                              max_step_mm=a.config.max_step_mm)
    assert np.array_equal(tp.cc, ref.cc) and np.array_equal(tp.width_mm, ref.width_mm)


def test_local_factors_read_the_vertex_graph_built_once_per_mesh():
    from ofdpath.surface.proximity import mesh_cached

    V, F = _flat(41, 20.0)
    rng = np.random.default_rng(8)
    pts = np.column_stack([rng.uniform(-10, 10, (5000, 2)), np.zeros(5000)])
    sim = _Sim(pts, np.where(pts[:, 0] < 0.0, 0.04, 0.4))
    f = S.local_factors(V, F, sim, scallop_mm=0.1, radius_mm=2.0)
    graph = mesh_cached("vertex-graph", V, F, lambda: None)
    assert graph is not None                          # kept from the first call
    tree, A, edge = graph
    assert edge == pytest.approx(0.5) and A.shape == (len(V), len(V))
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    assert A.nnz == 2 * len(np.unique(e, axis=0)) and (A != A.T).nnz == 0
    assert np.allclose(tree.data, V)
    assert np.array_equal(S.local_factors(V, F, sim, scallop_mm=0.1, radius_mm=2.0), f)
    # Another mesh (the same numbers in new arrays) gets its own graph and the same factors.
    assert np.array_equal(S.local_factors(V.copy(), F.copy(), sim, scallop_mm=0.1, radius_mm=2.0), f)
