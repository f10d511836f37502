"""Baselines on a flat square: coverage within the strip width, track directions, the SFC."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ofdpath.paths import baselines as B
from ofdpath.config import PlanConfig, ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.field.ofd import flat_strip_width
from ofdpath.surface.intake import from_arrays
from ofdpath.plan.planner import prepare, tracks_for
from ofdpath.plan.candidates import make_tracks
from ofdpath.plan.stages import StageTimer
from ofdpath.surface.builtin import height_field, plane
from ofdpath.paths.width import WidthModel

SIZE = 20.0
TOOL = ToolConfig(radius_mm=2.0, scallop_mm=0.1, feed_mm_s=35.0)
W = flat_strip_width(TOOL)


@pytest.fixture(scope="module")
def flat():
    V, F = plane(SIZE, 21)
    cfg = PlanConfig(tool=TOOL, strategy="zigzag", angle_deg=0.0, verify=False,
                     flatten="harmonic-square")
    return prepare(from_arrays(V, F, name="flat"), cfg)


@pytest.fixture(scope="module")
def toolpaths(flat):
    # iso-planar at the angle the planner chooses, as auto and compare cut it.
    return {s: tracks_for(flat, s, None, StageTimer())[1] for s in B.BASELINES}


def _dense(cc: np.ndarray, step: float = 0.02) -> np.ndarray:
    """The CC polyline (links included) sampled every ``step`` mm."""
    seg = np.diff(cc, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / step).astype(int), 1)
    i = np.repeat(np.arange(len(seg)), n)
    f = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    return np.vstack([cc[i] + f[:, None] * seg[i], cc[-1:]])


def _grid_points(mesh, margin: float = 0.0) -> np.ndarray:
    lo, hi = mesh.V.min(0), mesh.V.max(0)
    x = np.linspace(lo[0] + margin, hi[0] - margin, 161)
    y = np.linspace(lo[1] + margin, hi[1] - margin, 161)
    X, Y = np.meshgrid(x, y)
    return np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, lo[2])])


def _max_gap(tp, mesh, margin: float = 0.0) -> float:
    """Largest distance from a point of the square (``margin`` mm inside) to the path."""
    d, _ = cKDTree(_dense(tp.cc)).query(_grid_points(mesh, margin))
    return float(d.max())


@pytest.mark.parametrize("strategy", ["iso-u", "iso-v", "iso-planar", "offset"])
def test_coverage_within_half_strip(flat, toolpaths, strategy):
    tp = toolpaths[strategy]
    assert tp.strategy == strategy and tp.link[0] == 2
    # Every point of the square is within half a strip width of a track (the scallop <= h).
    # Offset rings leave the outline's corners (as every contour-parallel path does): there
    # the points farther than r from the boundary count, as in the verification (SPEC §5).
    # The rings' corners on the medial axis (the diagonals) are rounded by the linear
    # interpolation of the distance across the ridge: 5 % more there.
    margin = TOOL.radius_mm if strategy == "offset" else 0.0
    tol = 1.05 if strategy == "offset" else 1.01
    assert _max_gap(tp, flat.mesh, margin) <= 0.5 * W * tol
    # ... and the tracks are not crowded: about size / w of them (zigzags) or rings.
    if strategy != "offset":
        assert SIZE / W <= tp.n_tracks <= 1.3 * SIZE / W + 2


def test_sfc_cells_cover_the_square(flat, toolpaths):
    tp = toolpaths["sfc"]
    cell_mm = tp.meta["cell_uv"] * SIZE            # the square map: 1 UV unit = SIZE mm
    assert cell_mm <= W
    # Any point of a cell is within half a diagonal of its centre, which the curve visits.
    assert _max_gap(tp, flat.mesh) <= cell_mm / np.sqrt(2) + 1e-6


def test_iso_tracks_run_along_their_coordinate(toolpaths):
    for strategy, axis in (("iso-u", 0), ("iso-v", 1)):
        tp = toolpaths[strategy]
        cut = np.flatnonzero(tp.link[1:] == 0) + 1
        duv = tp.uv[cut] - tp.uv[cut - 1]
        # Along the track the other coordinate does not change.
        assert np.abs(duv[:, 1 - axis]).max() < 1e-9
        assert np.abs(duv[:, axis]).sum() > 10 * np.abs(duv[:, 1 - axis]).sum()
        # Each track keeps its level of the other coordinate.
        for k in np.unique(tp.track)[:5]:
            sel = (tp.track == k) & (tp.link != 1)
            assert np.ptp(tp.uv[sel, 1 - axis]) < 1e-9


@pytest.mark.parametrize("angle", [0.0, 30.0, 90.0, 135.0])
def test_planar_tracks_lie_in_their_planes(flat, angle):
    width = WidthModel(TOOL, flat.curvature, flat.mesh.F)
    tp = B.planar_tracks(flat.smap, width, angle)
    d = tp.meta["plane_normal"]
    assert np.allclose(d, [np.cos(np.radians(angle)), np.sin(np.radians(angle)), 0.0])
    on_track = tp.link != 1
    c = tp.cc @ d
    for k in np.unique(tp.track):
        sel = on_track & (tp.track == k)
        assert np.ptp(c[sel]) < 1e-6
    # Neighbouring planes are at most one strip apart (flat: the plane spacing is the gap).
    lv = np.sort(tp.meta["levels"])
    assert np.diff(lv).max() <= W * (1 + 1e-9)


def test_planar_spacing_follows_the_slope():
    # A 30-degree ramp cut by planes across its slope: the plane spacing is w cos(30 deg).
    V, F = height_field(lambda x, y: np.tan(np.radians(30.0)) * x, (0.0, 20.0), (0.0, 20.0),
                        21, 21)
    cfg = PlanConfig(tool=TOOL, strategy="zigzag", angle_deg=0.0, verify=False)
    res = prepare(from_arrays(V, F, name="ramp"), cfg)

    tp = B.planar_tracks(res.smap, WidthModel(TOOL, res.curvature, res.mesh.F), 0.0)
    step = np.diff(np.sort(tp.meta["levels"]))
    assert step.max() <= W * np.cos(np.radians(30.0)) * (1 + 1e-6)
    assert step.max() >= 0.9 * W * np.cos(np.radians(30.0))


def test_hilbert_curve_visits_every_cell_once():
    for order in range(0, 6):
        c = B.hilbert_curve(order)
        n = 1 << order
        assert c.shape == (n * n, 2)
        assert len(np.unique(c[:, 0] * n + c[:, 1])) == n * n
        assert c.min() == 0 and c.max() == n - 1
        if order:
            assert np.all(np.abs(np.diff(c, axis=0)).sum(axis=1) == 1)
            # Starts and ends at the two corners of one side.
            assert tuple(c[0]) == (0, 0) and tuple(c[-1]) in {(n - 1, 0), (0, n - 1)}


def test_width_fn_tightens_the_spacing(flat, toolpaths):
    tp = make_tracks(flat, "iso-u", None, width_factor=0.5)
    assert tp.n_tracks >= 2 * toolpaths["iso-u"].n_tracks - 2


def test_square_map_is_computed_for_a_circle_plan():
    V, F = plane(SIZE, 15)
    cfg = PlanConfig(tool=TOOL, strategy="zigzag", angle_deg=0.0, verify=False,
                     flatten="harmonic-circle")
    assert prepare(from_arrays(V, F, name="flat"), cfg).square_smap is None
    res = prepare(from_arrays(V, F, name="flat"), cfg, also=("iso-v",))
    sq = res.square_smap
    assert sq is not res.smap
    assert np.allclose(sq.UV.min(0), 0) and np.allclose(sq.UV.max(0), 1)
    tp = B.baseline_tracks(res, "iso-v")
    assert tp.meta["uv_map"] == "square"


def test_unknown_baseline_is_a_config_error(flat):
    with pytest.raises(ConfigError, match="--strategy"):
        B.baseline_tracks(flat, "spiral-ish")


def test_boundary_distance_on_a_square():
    V, F = plane(10.0, 11)
    m = from_arrays(V, F)
    d = B.boundary_distance(m.V, m.F, m.boundary_loops)
    edge = np.minimum(np.minimum(V[:, 0] + 5, 5 - V[:, 0]), np.minimum(V[:, 1] + 5, 5 - V[:, 1]))
    # The edge graph's distance is the exact one on grid lines and never shorter.
    assert np.all(d >= edge - 1e-9)
    assert np.allclose(d[np.abs(V[:, 1]) < 1e-9], edge[np.abs(V[:, 1]) < 1e-9])


def test_adaptive_hilbert_tiles_the_square_with_adjacent_leaves():
    rng = np.random.default_rng(3)
    order = 5
    n = 1 << order
    cells = B.hilbert_curve(order)
    # Fine cells wanted near one corner, coarse elsewhere.
    x, y = cells[:, 0], cells[:, 1]
    req = np.where(x + y < 12, order, np.where(x + y < 30, 3, 1))
    req = np.minimum(req + rng.integers(0, 2, len(req)), order)
    centre, level = B.adaptive_hilbert(req, order)
    side = 2.0 ** (order - level)
    # The leaves tile the square: areas add up, every finest cell is in exactly one leaf.
    assert side @ side == n * n
    lo = centre - side[:, None] / 2
    owner = np.zeros((n, n), int)
    for (a, b), s in zip(lo.astype(int), side.astype(int)):
        owner[a:a + s, b:b + s] += 1
    assert np.all(owner == 1)
    # Each leaf is as fine as its cells ask (and its parent would not be).
    lut = {tuple(c): i for i, c in enumerate(cells)}
    for (a, b), s, lev in zip(lo.astype(int), side.astype(int), level):
        need = max(req[lut[(i, j)]] for i in range(a, a + s) for j in range(b, b + s))
        assert lev >= need
    # Consecutive leaves share an edge: centre gap = half the sum of the sides, on one axis.
    d = np.abs(np.diff(centre, axis=0))
    half = 0.5 * (side[1:] + side[:-1])
    touch = (np.isclose(d[:, 0], half) & (d[:, 1] <= half - 0.5 * np.minimum(side[1:], side[:-1]) + 1e-9)) | \
            (np.isclose(d[:, 1], half) & (d[:, 0] <= half - 0.5 * np.minimum(side[1:], side[:-1]) + 1e-9))
    assert touch.all()


def test_adaptive_sfc_on_a_stretched_map_covers_with_coarser_cells():
    # A square mapped to the disk: the UV -> 3D stretch varies, so the quadtree has leaves of
    # several sizes; every leaf inside is still at most ~w in 3D.
    V, F = plane(SIZE, 21)
    res = prepare(from_arrays(V, F, name="flat"),
                  PlanConfig(tool=TOOL, strategy="zigzag", angle_deg=0.0, verify=False,
                             flatten="harmonic-circle"))
    tp = B.baseline_tracks(res, "sfc")
    used = np.flatnonzero(tp.meta["leaf_levels"])
    assert len(used) >= 2
    # A point of a leaf is within half its diagonal (<= w / sqrt 2) of the leaf's centre.
    assert _max_gap(tp, res.mesh, TOOL.radius_mm) <= W / np.sqrt(2)
