"""Rest passes through the samples a simulation left above h (ofdpath.paths.rest)."""

import numpy as np
import pytest

from ofdpath.config import PlanConfig
from ofdpath.surface.intake import from_arrays
from ofdpath.check.verify import SCALLOP_OK_BAR
from ofdpath.plan.stages import StageTimer as _Stages
from ofdpath.plan.candidates import make_tracks
from ofdpath.plan.planner import plan
from ofdpath.plan.realise import realise
from ofdpath.paths.rest import hilbert_rank, rest_points, with_rest_pass
from ofdpath.surface.builtin import plane
from ofdpath.check.verify import verify_program
from ofdpath.field.ofd import flat_strip_width


def test_hilbert_rank_keeps_neighbours_close():
    g = np.stack(np.meshgrid(np.arange(32), np.arange(32), indexing="ij"), -1).reshape(-1, 2)
    rank = hilbert_rank(g.astype(float), order=5)
    assert sorted(rank.tolist()) == list(range(32 * 32))
    step = np.abs(np.diff(g[np.argsort(rank)], axis=0)).sum(axis=1)
    assert step.max() == 1                        # a Hilbert walk moves one cell at a time


@pytest.mark.slow
def test_a_rest_pass_cuts_down_the_ridges_of_too_wide_tracks():
    """Planes 1.6 strip widths apart on a flat plate leave ridges above h along every gap; the
    rest pass through the failing samples (thinned to one per cube of half the strip width)
    brings the plate within the bar, without gouging, as a second simulation with other
    samples confirms."""
    V, F = plane(30.0, 31)
    res = plan(from_arrays(V, F, name="plate"), PlanConfig(strategy="iso-planar", verify=False))
    stage = _Stages({}, None)
    tp = make_tracks(res.analysis, "iso-planar", res.program.alpha_deg, width_factor=1.6)
    wide = realise(res.analysis, tp, "iso-planar", res.program.alpha_deg, stage, verify=True)
    v = wide.verify
    assert v.scallop_ok_fraction < 0.9                      # far below the bar
    pts = rest_points(res.analysis, v)
    cc, normal, uv, face = pts
    assert np.allclose(cc[:, 2], 0.0, atol=1e-9) and np.allclose(normal, [0, 0, 1])
    s = 0.5 * flat_strip_width(res.analysis.config.tool)
    key = np.floor(cc / s).astype(np.int64)
    assert len(np.unique(key, axis=0)) >= 0.9 * len(cc)    # about one point per cube
    bad = v.points[v.reachable & v.counted & ~(v.residual <= v.scallop_mm)]
    assert len(cc) < 0.5 * len(bad)
    tp2 = with_rest_pass(res.analysis, tp, v)
    assert tp2.n_cc == tp.n_cc + len(cc) and tp2.link[tp.n_cc] == 2
    assert np.all(np.diff(tp2.track) >= 0) and tp2.meta["rest_points"] == len(cc)
    fixed = realise(res.analysis, tp2, "iso-planar", res.program.alpha_deg, stage, verify=True)
    fv = fixed.verify
    assert fv.scallop_ok_fraction >= SCALLOP_OK_BAR
    assert fv.max_gouge_mm <= 0.01 and fv.rapid_contacts == 0
    other = verify_program(res.analysis.mesh, fixed.gcode, tool=res.analysis.config.tool, machine=res.analysis.machine,
                           samples=50000, seed=7)
    assert other.scallop_ok_fraction >= SCALLOP_OK_BAR
    # Nothing to repair: no rest pass.
    assert with_rest_pass(res.analysis, tp2, fv if fv.scallop_ok_fraction == 1.0 else
                          type(fv)(**{**fv.__dict__, "residual": np.zeros_like(fv.residual)})) is None


@pytest.mark.slow
def test_the_tracks_plot_says_a_rest_pass_is_included(tmp_path, monkeypatch):
    import matplotlib.axes

    from ofdpath.report.plot_tracks import plot_tracks

    V, F = plane(30.0, 31)
    res = plan(from_arrays(V, F, name="plate"), PlanConfig(strategy="iso-planar", verify=False))
    tp = make_tracks(res.analysis, "iso-planar", res.program.alpha_deg, width_factor=1.6)
    wide = realise(res.analysis, tp, "iso-planar", res.program.alpha_deg, _Stages({}, None), verify=True)
    tp2 = with_rest_pass(res.analysis, tp, wide.verify)
    titles = []
    real = matplotlib.axes.Axes.set_title
    monkeypatch.setattr(matplotlib.axes.Axes, "set_title",
                        lambda self, t, *a, **k: titles.append(t) or real(self, t, *a, **k))
    plot_tracks(tp2, res.analysis.smap, tmp_path / "tracks.png")
    assert any(f"rest pass through {tp2.meta['rest_points']} points" in t for t in titles)
    assert (tmp_path / "tracks.png").stat().st_size > 0


def test_enough_stretches_takes_the_densest_stretches_until_the_need_is_met():
    from ofdpath.paths.rest import STRETCH_POINTS, enough_stretches

    # Three spots 10 mm apart, in cut order: 5 points holding 10 samples each, 2 holding 20,
    # 10 holding 2 (longer than a stretch: cut in two).
    rng = np.random.default_rng(0)
    spots = [(np.array([0.0, 0, 0]), 5, 10), (np.array([10.0, 0, 0]), 2, 20),
             (np.array([0.0, 10, 0]), 10, 2)]
    P = np.vstack([c + rng.uniform(-0.3, 0.3, (k, 3)) for c, k, _ in spots])
    held = np.concatenate([np.full(k, m) for _, k, m in spots])
    which = np.repeat(np.arange(3), [k for _, k, _ in spots])
    assert set(which[enough_stretches(P, held, 1.5, need=30)]) == {1}     # 20 samples/point
    assert set(which[enough_stretches(P, held, 1.5, need=60)]) == {0, 1}  # then 10/point
    last = enough_stretches(P, held, 1.5, need=95)
    assert last[which == 2].sum() == STRETCH_POINTS                           # one stretch of it
    assert enough_stretches(P, held, 1.5, need=1000).all()
    assert not enough_stretches(P, held, 1.5, need=0).any()


@pytest.mark.slow
def test_a_rest_pass_sized_to_the_bar_visits_fewer_spots_and_links_by_time():
    V, F = plane(30.0, 31)
    res = plan(from_arrays(V, F, name="plate"), PlanConfig(strategy="iso-planar", verify=False))
    stage = _Stages({}, None)
    tp = make_tracks(res.analysis, "iso-planar", res.program.alpha_deg, width_factor=1.2)
    v = realise(res.analysis, tp, "iso-planar", res.program.alpha_deg, stage, verify=True).verify
    full = with_rest_pass(res.analysis, tp, v)
    n_full = full.meta["rest_points"]
    target = min(v.scallop_ok_fraction + 0.5 * (1.0 - v.scallop_ok_fraction), 0.999)
    part = with_rest_pass(res.analysis, tp, v, target_ok=target)
    assert 0 < part.meta["rest_points"] < n_full
    fixed = realise(res.analysis, part, "iso-planar", res.program.alpha_deg, stage, verify=True).verify
    assert fixed.scallop_ok_fraction > v.scallop_ok_fraction
    # A retract cheaper than any fed link: every gap between spots becomes a retract.
    quick = with_rest_pass(res.analysis, tp, v, retract_s=1e-6)
    rest = quick.link[tp.n_cc:]
    assert np.count_nonzero(rest == 1) == 0 and np.count_nonzero(rest == 2) >= 1
    assert np.count_nonzero(full.link[tp.n_cc:] == 1) > 0
