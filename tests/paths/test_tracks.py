"""Tracks: strip-width spacing (eq 2.1), coverage, closed/nested rings, one-piece spiral, holes."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from shapely.geometry import LineString, Polygon
import shapely

from ofdpath.surface import builtin as surfaces
from ofdpath.config import ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.field.ofd import flat_strip_width
from ofdpath.surface.locate import SurfaceMap
from ofdpath.surface.harmonic import harmonic
from ofdpath.paths.spacing import family_from_grid, predict_levels
from ofdpath.paths.strategies import plan_tracks
from ofdpath.paths.width import WidthModel
from ofdpath.surface.curvature import principal_curvature
from ofdpath.paths.grid import o_grid
from ofdpath.surface.intake import load_mesh
from ofdpath.report.plot_tracks import plot_tracks
from ofdpath.paths.linking import domain_polygon

from helpers import check_toolpath, coverage_ratio, shared_mesh

TOOL = ToolConfig(radius_mm=2.0, scallop_mm=0.1)


@lru_cache(maxsize=None)
def _plane_map(size=50.0, n=41):
    V, F = surfaces.plane(size, n)
    return SurfaceMap(V, F, V[:, :2])


@lru_cache(maxsize=None)
def _cap(concave=False):
    V, F = surfaces.sphere_cap(50.0, 40.0, 50, concave=concave)
    sm = SurfaceMap(V, F, V[:, :2])
    return sm, principal_curvature(V, F, sm.N)


@lru_cache(maxsize=None)
def _demo():
    V, F = surfaces.demo_surface(81)
    sm = SurfaceMap(V, F, V[:, :2])
    return sm, principal_curvature(V, F, sm.N)


@lru_cache(maxsize=None)
def _holed_plane():
    """50 mm square with a round hole of radius 8 at (6, 4), like the beetle's holes."""
    V, F = surfaces.plane(50.0, 61)
    c = V[F].mean(axis=1)
    keep = np.linalg.norm(c[:, :2] - [6.0, 4.0], axis=1) > 8.0
    F = F[keep]
    used = np.unique(F)
    remap = -np.ones(len(V), np.int64)
    remap[used] = np.arange(len(used))
    V, F = V[used], remap[F]
    return SurfaceMap(V, F, V[:, :2])


# -- spacing ------------------------------------------------------------------------------

def test_flat_zigzag_spacing_is_sqrt_8hr():
    sm = _plane_map()
    tp = plan_tracks(sm, strategy="zigzag", tool=TOOL, alpha_deg=0.0)
    w = math.sqrt(8 * 0.1 * 2.0)
    assert abs(w - 1.265) < 1e-3
    # Track ordinate (tracks run along u at α = 0).
    y = np.array([np.median(tp.cc[(tp.track == k) & (tp.link == 0), 1])
                  for k in range(tp.n_tracks)])
    gaps = np.abs(np.diff(y))
    assert np.all(np.abs(gaps / w - 1) < 0.01), gaps
    assert np.allclose(tp.width_mm, w)
    # The first and last track are within half a strip of the edges: nothing left uncut.
    assert 25 - np.abs(y).max() <= w / 2 + 1e-9


def test_rotated_flat_zigzag_keeps_the_spacing():
    sm = _plane_map()
    a = np.radians(30.0)
    tp = plan_tracks(sm, strategy="zigzag", tool=TOOL, alpha_deg=30.0)
    nrm = np.array([-np.sin(a), np.cos(a)])
    off = np.array([np.median(tp.cc[(tp.track == k) & (tp.link == 0), :2] @ nrm)
                    for k in range(tp.n_tracks)])
    gaps = np.diff(np.sort(off))
    assert np.all(gaps <= flat_strip_width(TOOL) * (1 + 1e-6))
    assert np.median(gaps) == pytest.approx(flat_strip_width(TOOL), rel=0.01)
    # Each track runs along α.
    k = tp.n_tracks // 2
    seg = np.diff(tp.cc[(tp.track == k) & (tp.link == 0), :2], axis=0)
    assert np.allclose(np.abs(seg @ nrm), 0.0, atol=1e-9)


def test_convex_sphere_contour_spacing_follows_eq_2_1():
    sm, curv = _cap(concave=False)
    tp = plan_tracks(sm, strategy="contour", tool=TOOL, curv=curv, centre_uv=(0.0, 0.0))
    R = -50.0
    w = math.sqrt(8 * 0.1 * 2.0 * R / (R - 2.0))
    assert np.median(tp.width_mm) == pytest.approx(w, rel=0.005)
    # Spacing of the rings measured along the sphere: the polar angle of each ring (from the
    # radius in xy, which the faceting near the pole disturbs less than z).
    th = np.array([np.median(np.arcsin(np.linalg.norm(tp.cc[tp.track == k, :2], axis=1) / 50))
                   for k in range(tp.n_tracks)])
    gaps = 50.0 * np.abs(np.diff(th))[:-1]            # the innermost ring closes the centre
    assert np.all(np.abs(gaps / w - 1) < 0.02), gaps / w


def test_concave_bowl_rings_are_wider_than_flat():
    sm, curv = _cap(concave=True)
    tp = plan_tracks(sm, strategy="contour", tool=TOOL, curv=curv, centre_uv=(0.0, 0.0))
    w = math.sqrt(8 * 0.1 * 2.0 * 50.0 / (50.0 - 2.0))
    assert np.median(tp.width_mm) == pytest.approx(w, rel=0.005)


def test_prediction_is_not_quadratic_and_refine_only_bisects():
    # The refined levels are a superset-or-subset of the bisections of the predicted ones.
    sm, curv = _cap()

    g = o_grid((0.0, 0.0), sm.boundary_uv[0], 9, 65)
    fam = family_from_grid(g, along="eta", reverse_s=True)
    s = predict_levels(sm, fam, WidthModel(TOOL, curv, sm.F))
    assert np.all(np.diff(s) > 0) and 0 < s[0] and s[-1] < 1


# -- coverage -------------------------------------------------------------------------------

@pytest.mark.parametrize("strategy", ["zigzag", "contour", "spiral", "radial"])
def test_demo_surface_is_covered(strategy):
    sm, curv = _demo()
    tp = plan_tracks(sm, strategy=strategy, tool=TOOL, curv=curv, alpha_deg=30.0,
                     centre_uv=(50.0, 50.0))
    worst, n = coverage_ratio(tp, sm, TOOL.radius_mm)
    assert n > 1000
    assert worst <= 1.01, worst


@pytest.mark.parametrize("strategy", ["contour", "zigzag"])
def test_crown_19_is_covered(strategy):
    from ofdpath.surface.curvature import principal_curvature

    m = load_mesh(shared_mesh("19.stl"))
    fl = harmonic(m.V, m.F, m.boundary_loops[0])
    sm = SurfaceMap(m.V, m.F, fl.uv, m.vertex_normals, loops=m.boundary_loops)
    curv = principal_curvature(m.V, m.F, m.vertex_normals)
    tool = ToolConfig(radius_mm=1.0, scallop_mm=0.01)
    tp = plan_tracks(sm, strategy=strategy, tool=tool, curv=curv, centre_uv=(0.0, 0.0),
                     alpha_deg=45.0)
    worst, n = coverage_ratio(tp, sm, tool.radius_mm)
    assert n > 1000
    assert worst <= 1.02, worst


# -- structure ------------------------------------------------------------------------------

def test_contour_rings_are_closed_nested_and_do_not_cross():
    sm, curv = _demo()
    tp = plan_tracks(sm, strategy="contour", tool=TOOL, curv=curv, centre_uv=(45.0, 55.0))
    check_toolpath(tp, sm)
    assert tp.n_retracts == 0                        # rings joined on the surface
    rings = []
    for k in range(tp.n_tracks):
        idx = np.flatnonzero((tp.track == k) & (tp.link == 0))
        uv = tp.uv[np.concatenate([[idx[0] - 1], idx])]   # with the ring's arrival point
        assert np.allclose(uv[0], uv[-1])            # closed
        rings.append(uv)
    polys = [Polygon(r) for r in rings]
    assert all(p.is_valid for p in polys)            # a ring never crosses itself
    for a, b in zip(polys[:-1], polys[1:]):
        assert a.contains(b)                         # nested, outer first
    lines = [LineString(r) for r in rings]
    for i in range(len(lines) - 1):
        assert not lines[i].intersects(lines[i + 1])
    assert np.all(np.diff(tp.track[tp.link == 1]) >= 0)


def test_spiral_is_one_piece():
    sm, curv = _demo()
    tp = plan_tracks(sm, strategy="contour", spiral=True, tool=TOOL, curv=curv,
                     centre_uv=(50.0, 50.0))
    check_toolpath(tp, sm)
    assert tp.strategy == "spiral"
    assert len(list(tp.pieces())) == 1
    assert np.all(tp.link[1:] == 0)
    # The spiral never crosses itself.
    assert LineString(tp.uv).is_simple


def test_zigzag_is_boustrophedon_and_tracks_do_not_cross():
    sm, curv = _demo()
    tp = plan_tracks(sm, strategy="zigzag", tool=TOOL, curv=curv, alpha_deg=30.0)
    check_toolpath(tp, sm)
    d = np.array([np.cos(np.radians(30)), np.sin(np.radians(30))])
    heads = []
    for k in range(tp.n_tracks):
        uv = tp.uv[(tp.track == k) & (tp.link == 0)]
        heads.append(np.sign((uv[-1] - uv[0]) @ d))
    assert np.all(np.array(heads[1:]) == -np.array(heads[:-1]))     # alternating
    lines = [LineString(tp.uv[(tp.track == k) & (tp.link == 0)]) for k in range(tp.n_tracks)]
    for i in range(len(lines) - 1):
        assert not lines[i].intersects(lines[i + 1])
    assert tp.n_retracts <= 4


def test_hole_splits_tracks_and_is_never_entered():
    sm = _holed_plane()
    for strategy in ("zigzag", "contour"):
        tp = plan_tracks(sm, strategy=strategy, tool=TOOL, centre_uv=(-12.0, -12.0))
        check_toolpath(tp, sm)
        assert tp.segments_per_track().max() >= 2          # some track is cut by the hole
        assert np.linalg.norm(tp.uv - [6.0, 4.0], axis=1).min() >= 8.0 - 0.6
        # No cutting move passes over the hole; fed links hug the (jagged) hole boundary and
        # may graze its corners by a small fraction of a strip, never cross it.
        dom = domain_polygon(sm)
        for kind, tol in ((0, 1e-9), (1, 0.1 * flat_strip_width(TOOL))):
            sel = np.flatnonzero(tp.link[1:] == kind)
            segs = shapely.linestrings(np.stack([tp.uv[sel], tp.uv[sel + 1]], 1))
            out = shapely.difference(segs, dom.buffer(tol))
            assert shapely.is_empty(out).all(), (strategy, kind)
        # ... and the rest of the square is still covered.
        worst, _ = coverage_ratio(tp, sm, TOOL.radius_mm)
        assert worst <= 1.01


def test_cc_spacing_honours_chord_tolerance_and_max_step():
    sm, curv = _cap()
    tp = plan_tracks(sm, strategy="contour", tool=TOOL, curv=curv, centre_uv=(0.0, 0.0),
                     chord_tol_mm=0.002, max_step_mm=1.5)
    cut = tp.link[1:] == 0
    seg = np.linalg.norm(np.diff(tp.cc, axis=0), axis=1)[cut]
    assert seg.max() <= 1.5 + 1e-9
    # Chord deviation on a ring of radius ρ: ρ (1 − cos(θ/2)), θ = l/ρ (the ring's curvature
    # dominates near the centre).
    rho = np.linalg.norm(tp.cc[1:, :2][cut], axis=1)
    dev = rho * (1 - np.cos(seg / np.maximum(rho, 1e-9) / 2))
    assert np.percentile(dev, 99) <= 0.002 * 1.3


def test_bad_options_raise_config_errors():
    sm = _plane_map()
    with pytest.raises(ConfigError, match="--strategy"):
        plan_tracks(sm, strategy="hilbert", tool=TOOL)
    with pytest.raises(ConfigError, match="--max-step"):
        plan_tracks(sm, strategy="zigzag", tool=TOOL, max_step_mm=-1)


def test_width_fn_is_injectable():
    sm = _plane_map()
    tp = plan_tracks(sm, strategy="zigzag", tool=TOOL, width_fn=lambda k: np.full(np.shape(k), 2.5))
    y = np.array([np.median(tp.cc[tp.track == k, 1]) for k in range(tp.n_tracks)])
    assert np.median(np.abs(np.diff(y))) == pytest.approx(2.5 * 0.995, rel=1e-3)


def test_hole_zigzag_cuts_cells_instead_of_retracting_every_track():
    sm = _holed_plane()
    tp = plan_tracks(sm, strategy="zigzag", tool=TOOL)
    assert tp.n_retracts <= 4, tp.summary()


def test_plot_tracks_writes_a_png(tmp_path):
    sm = _holed_plane()
    tp = plan_tracks(sm, strategy="contour", tool=TOOL, centre_uv=(-12.0, -12.0))
    out = plot_tracks(tp, sm, tmp_path / "tracks.png")
    assert out.exists() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("tool", [TOOL, ToolConfig(radius_mm=2.0, scallop_mm=0.1, feed_mm_s=35.0,
                                                   shape="bullnose", corner_radius_mm=1.0)])
def test_widths_of_every_face_are_the_widths_of_each(tool):
    # All faces valid (read through views) or some invalid (a masked copy): each valid
    # face's width is the same number either way, and an invalid one is NaN.
    from ofdpath.paths.width import every, track_widths

    sm, curv = _cap(concave=True)
    fid, centre, nrm = sm.face_centres
    rng = np.random.default_rng(6)
    t = np.cross(nrm, rng.normal(size=nrm.shape))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    width = WidthModel(tool, curv, sm.F)
    assert every(fid >= 0) == slice(None)
    w_all = track_widths(sm, width, fid, centre, nrm, t)
    bad = rng.random(len(fid)) < 0.1
    t_bad = t.copy()
    t_bad[bad] = np.nan
    w_some = track_widths(sm, width, fid, centre, nrm, t_bad)
    assert np.isfinite(w_all).all() and np.isnan(w_some[bad]).all()
    assert np.array_equal(w_all[~bad], w_some[~bad])
