"""Region decomposition: a shear half beside a curl half splits in two, a pure shear does not,
and the joined region program covers a trough-and-dome surface without gaps at the borders."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from ofdpath.config import PlanConfig
from ofdpath.errors import ConfigError
from ofdpath.field.raster import OrientationField
from ofdpath.field.moments import synthetic_field
from ofdpath.field.regions import Region, segment
from ofdpath.paths.regions import plan_regions, submesh_map

from helpers import check_toolpath as _check_toolpath, coverage_ratio as _coverage_ratio


def _field(vx, vy, mask) -> OrientationField:
    return OrientationField(vx=vx, vy=vy, mask=mask, weight=mask.astype(float),
                            extent=(0.0, 1.0, 0.0, 1.0))


def shear_curl(n=128, sigma=0.0, seed=0, alpha=30.0) -> OrientationField:
    """Left half a shear at ``alpha``, right half a curl centred in it."""
    sx, sy, m = synthetic_field("shear", n, alpha_deg=alpha, sigma=sigma, rng=seed)
    cx, cy, _ = synthetic_field("curl", n, centre=(0.75 * (n - 1), 0.5 * (n - 1)), sigma=sigma,
                                rng=seed + 1)
    left = np.arange(n)[None, :] < n // 2
    return _field(np.where(left, sx, cx), np.where(left, sy, cy), m)


def _adiff(a, b):
    return abs(((a - b + 90.0) % 180.0) - 90.0)


@pytest.mark.parametrize("sigma,alpha", [(0.0, 30.0), (0.3, -55.0)])
def test_shear_beside_curl_splits_in_two(sigma, alpha):
    n = 128
    regs = segment(shear_curl(n, sigma=sigma, alpha=alpha))
    assert len(regs) == 2
    by = {r.pattern: r for r in regs}
    assert set(by) == {"shear", "curl"}
    assert _adiff(by["shear"].alpha_deg, alpha) < 3.0
    # The curl centre is the right half's centre, (0.75, 0.5) in UV.
    assert np.allclose(by["curl"].centre_uv, [0.75, 0.5], atol=0.03)
    left = np.arange(n)[None, :] < n // 2
    agree = np.mean(by["shear"].mask == np.broadcast_to(left, (n, n)))
    assert agree > 0.95
    # Masks partition the domain; areas add up; outlines are closed and inside the box.
    assert not np.any(regs[0].mask & regs[1].mask)
    assert np.all(regs[0].mask | regs[1].mask)
    assert sum(r.area_frac for r in regs) == pytest.approx(1.0)
    for r in regs:
        P = r.polygon_uv
        assert len(P) > 10 and np.allclose(P[0], P[-1])
        assert P.min() >= -1e-9 and P.max() <= 1 + 1e-9


@pytest.mark.parametrize("sigma", [0.0, 0.3])
def test_pure_shear_is_one_region(sigma):
    vx, vy, m = synthetic_field("shear", 128, alpha_deg=-40.0, sigma=sigma, rng=5)
    regs = segment(_field(vx, vy, m))
    assert len(regs) == 1
    r = regs[0]
    assert r.pattern == "shear" and _adiff(r.alpha_deg, -40.0) < 2.0
    assert r.area_frac == pytest.approx(1.0) and r.mask.sum() == m.sum()


def test_pure_curl_is_one_region():
    vx, vy, m = synthetic_field("curl", 96, sigma=0.2, rng=2)
    regs = segment(_field(vx, vy, m))
    assert len(regs) == 1 and regs[0].pattern == "curl"


def test_min_area_frac_is_checked():
    with pytest.raises(ConfigError, match="min_area_frac"):
        segment(shear_curl(64), min_area_frac=0.0)


def test_min_area_frac_one_keeps_one_region():
    regs = segment(shear_curl(128), min_area_frac=0.9)
    assert len(regs) == 1 and regs[0].area_frac == pytest.approx(1.0)


# -- a real mesh: trough on the left, dome on the right --------------------------------------

def trough_dome(x, y):
    """100 x 60 mm: a trough along y (x < 0) blended into a rounded cone (x > 0)."""
    s = np.clip((x + 5.0) / 10.0, 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    trough = 0.01 * (x + 25.0) ** 2
    dome = 16.25 - 0.5 * np.sqrt((x - 25.0) ** 2 + y ** 2 + 25.0)
    return (1.0 - s) * trough + s * dome


@lru_cache(maxsize=None)
def _analysed():
    from ofdpath.plan.planner import prepare
    from ofdpath.surface import builtin as surfaces
    from ofdpath.surface.intake import from_arrays

    V, F = surfaces.height_field(trough_dome, (-50.0, 50.0), (-30.0, 30.0), 101, 61)
    cfg = PlanConfig(verify_samples=20000)
    res = prepare(from_arrays(V, F, name="trough-dome"), cfg)
    regs = segment(res.field, res.detection)
    return res, regs, plan_regions(res, regs)


def test_trough_dome_splits_at_the_blend():
    res, regs, _ = _analysed()
    assert len(regs) >= 2
    sh = [r for r in regs if r.pattern == "shear"]
    assert sh, [r.pattern for r in regs]
    # The shear region is the trough: its faces lie left of the blend (part x < 0 mm, the
    # part being centred on the pivot) and its feed runs along the trough axis (3D y).
    from ofdpath.field.regions import face_labels

    lab = face_labels(res.smap, res.field, regs)
    k = regs.index(sh[0])
    x = res.mesh.V[res.mesh.F].mean(axis=1)[:, 0]
    assert np.mean(x[lab == k] < 5.0) > 0.9
    assert np.mean(x[lab != k] > -5.0) > 0.9


def test_trough_dome_program_covers_and_is_valid():
    res, regs, tp = _analysed()
    _check_toolpath(tp, res.smap)
    assert tp.strategy == "regions" and tp.n_tracks == len(np.unique(tp.track))
    assert len(tp.meta["regions"]) == len(regs)
    # A new region starts with a retract, and the track ids never go back.
    firsts = np.flatnonzero(np.diff(np.r_[-1, _region_of_points(res, regs, tp)]) != 0)
    assert np.all(tp.link[firsts] == 2)
    worst, n = _coverage_ratio(tp, res.smap, res.config.tool.radius_mm)
    assert n > 1000
    assert worst <= 1.01, worst


def _region_of_points(res, regs, tp):
    """Region (position in cut order) of every CC point, from the per-region point counts."""
    counts = [r["cc_points"] for r in tp.meta["regions"]]
    return np.repeat(np.arange(len(counts)), counts)


def _border_ratio(res, regs, tp, n_samples=20000, seed=1, union=False):
    """Worst (distance to each region's own cutting path) / (w/2) over surface samples on
    faces that touch another region: with the band both regions cover the border."""
    from types import SimpleNamespace

    from scipy.spatial import cKDTree

    from ofdpath.field.regions import face_labels
    from helpers import cut_polyline as _cut_polyline

    sm = res.smap
    lab = face_labels(sm, res.field, regs)
    V, F = sm.V, sm.F
    c = V[F].mean(axis=1)
    edge = float(np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).max())
    d_other = np.full(len(F), np.inf)
    for k in range(len(regs)):
        d_k, _ = cKDTree(c[lab == k]).query(c)
        d_other = np.where(lab != k, np.minimum(d_other, d_k), d_other)
    border = np.flatnonzero(d_other <= 1.5 * edge)
    rng = np.random.default_rng(seed)
    f = border[rng.integers(0, len(border), n_samples)]
    X = np.einsum("ij,ijk->ik", rng.dirichlet(np.ones(3), n_samples), V[F[f]])
    bv = np.unique(np.concatenate(sm.boundary_loops))
    X = X[cKDTree(V[bv]).query(X)[0] > res.config.tool.radius_mm]
    counts = [r["cc_points"] for r in tp.meta["regions"]]
    if union:
        counts = [tp.n_cc]
    worst = []
    for a, b in zip(np.cumsum([0] + counts[:-1]), np.cumsum(counts)):
        part = SimpleNamespace(cc=tp.cc[a:b], link=tp.link[a:b], width_mm=tp.width_mm[a:b])
        pts, w = _cut_polyline(part, 0.02)
        d, j = cKDTree(pts).query(X)
        worst.append(float(np.max(d / (0.5 * w[j]))))
    return max(worst), len(X)


def test_border_is_covered_and_regions_overlap():
    """Border samples (on faces next to another region) are within w/2 of the joined cutting
    path, and every region's planned faces reach past its own into the neighbour (the band)."""
    res, regs, tp = _analysed()
    w_band, n = _border_ratio(res, regs, tp, union=True)
    assert n > 1000
    assert w_band <= 1.01, w_band
    for info in tp.meta["regions"]:
        assert info["faces_planned"] > info["faces"]
    thin = plan_regions(res, regs, band_mm=0.0)
    assert all(i["faces_planned"] <= i["faces"] + 8 for i in thin.meta["regions"])


def test_submesh_keeps_uv_and_reindexes():
    res, regs, _ = _analysed()
    faces = np.flatnonzero(res.smap.UV[res.smap.F].mean(axis=1)[:, 0]
                           < np.median(res.smap.UV[:, 0]))
    sub, used = submesh_map(res.smap, faces)
    assert np.array_equal(used[sub.F], res.smap.F[faces])
    assert np.allclose(sub.UV, res.smap.UV[used]) and np.allclose(sub.V, res.smap.V[used])
    assert len(sub.boundary_uv) >= 1


def test_plan_regions_needs_a_region():
    res, _, _ = _analysed()
    with pytest.raises(ConfigError, match="regions"):
        plan_regions(res, [])


def test_region_strategy_follows_the_pattern():
    mask = np.ones((4, 4), bool)
    kw = dict(mask=mask, alpha_deg=None, centre_uv=None, distances={}, area_frac=1.0,
              polygon_uv=np.zeros((0, 2)))
    assert [Region(pattern=p, **kw).strategy for p in ("curl", "spiral", "star", "shear", "none")] \
        == ["contour", "spiral", "radial", "zigzag", "zigzag"]


# -- two patterns side by side: a dome beside a ridged trough --------------------------------

def dome_ridged_trough(x, y):
    """120 x 60 mm: a trough along y with ridges along it (x < 0), blended into a dome
    (x > 0). The ridges' curvature stays below the trough's, so the feed runs along y
    throughout the trough (shear), and round the dome's top (curl)."""
    s = np.clip((x + 6.0) / 12.0, 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    trough = 0.01 * (x + 30.0) ** 2 + 0.15 * np.cos(2.0 * np.pi * x / 20.0)
    dome = 19.5 - 0.5 * np.sqrt((x - 30.0) ** 2 + y ** 2 + 25.0)
    return (1.0 - s) * trough + s * dome


@lru_cache(maxsize=None)
def _dome_trough_plan():
    from ofdpath.plan.planner import plan
    from ofdpath.surface import builtin as surfaces
    from ofdpath.surface.intake import from_arrays

    V, F = surfaces.height_field(dome_ridged_trough, (-60.0, 60.0), (-30.0, 30.0), 121, 61)
    return plan(from_arrays(V, F, name="dome-trough"),
                PlanConfig(verify_samples=20000, strategy="regions"))


@pytest.mark.slow
def test_dome_beside_ridged_trough_map_labels_the_area():
    """The detection map's regions: the trough half shear along the trough (3D y), the dome
    half curl; at least 90 % of the surface area carries its own half's pattern."""
    from ofdpath.field.regions import face_labels

    res = _dome_trough_plan().analysis
    regs = list(res.regions)
    assert sorted(r.pattern for r in regs) == ["curl", "shear"]
    lab = face_labels(res.smap, res.field, regs)
    pat = np.array([r.pattern for r in regs])[lab]
    x = res.mesh.V[res.mesh.F].mean(axis=1)[:, 0]
    truth = np.where(x < 0.5 * (res.mesh.V[:, 0].min() + res.mesh.V[:, 0].max()), "shear",
                     "curl")
    area = res.mesh.face_areas
    assert area[pat == truth].sum() / area.sum() >= 0.90


@pytest.mark.slow
def test_dome_beside_ridged_trough_regions_plan_meets_the_bars():
    """``--strategy regions``: each half with its own strategy (contour on the dome, zigzag
    along the trough), one program, within the scallop and gouge bars (SPEC §5)."""
    from ofdpath.check.verify import GOUGE_BAR_MM, SCALLOP_OK_BAR

    p = _dome_trough_plan()
    prog = p.program
    assert prog.strategy == "regions"
    parts = {r["pattern"]: r["strategy"] for r in prog.toolpath.meta["regions"]}
    assert parts == {"curl": "contour", "shear": "zigzag"}
    zz = [r for r in prog.toolpath.meta["regions"] if r["strategy"] == "zigzag"][0]
    assert zz["cc_points"] > 100
    v = prog.verify
    assert v.scallop_ok_fraction >= SCALLOP_OK_BAR
    assert v.max_gouge_mm <= GOUGE_BAR_MM and v.rapid_contacts == 0
