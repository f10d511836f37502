"""Moment invariants and pattern detection (ofdpath.field.moments) and field files (ofdpath.field.fieldfile)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from ofdpath.errors import FieldError
from ofdpath.field.fieldfile import load_field, save_field
from ofdpath.field.moments import (PATTERNS, centre_sums, detect, detection_map, doubled_field,
                                   invariants, point_distances, sample_points,
                                   sliding_moments, synthetic_field, window_moments, window_side)

# ---------------------------------------------------------------------------------------------
# analytic fields sampled on a grid


def _generic_theta(x, y):
    """A smooth field with no symmetry (so c01 != 0 and every invariant is exercised), plus an
    off-centre singularity; x, y normalised to [-1, 1]."""
    return (1.1 * x + 0.9 * y * y - 0.7 * x * y + 0.8 * x * x * y
            + 0.5 * np.arctan2(y - 0.31, x + 0.22))


def _sample(theta_fn, n, psi=0.0, disk=True):
    """Field rotated by psi (domain and vectors) about the grid centre, on an n x n grid."""
    c = (n - 1) / 2.0
    ys, xs = np.mgrid[0:n, 0:n].astype(float)
    x, y = (xs - c) / (n / 2.0), (ys - c) / (n / 2.0)
    # value at p is R_psi v(R_-psi p)
    xr = math.cos(psi) * x + math.sin(psi) * y
    yr = -math.sin(psi) * x + math.cos(psi) * y
    th = theta_fn(xr, yr) + psi
    mask = (xs - c) ** 2 + (ys - c) ** 2 <= (n / 2.0) ** 2 if disk else np.ones((n, n), bool)
    return np.cos(th), np.sin(th), mask


def _eps(n):
    """Discretisation error bound of one normalised moment on an n x n grid (disk of diameter n).

    Moments are means of terms bounded by 1 over N ~ pi n^2/4 cells. Rotating (or resampling)
    the field moves the pixelated disk boundary relative to it: each of the ~pi n boundary cells
    has a signed area error up to one cell, of random sign, so the net error behaves like a
    random walk, sqrt(pi n) cells: |dc| <~ sqrt(pi n) / (pi n^2 / 4) = (4/sqrt(pi)) n^-1.5.
    Interior midpoint errors (and the singular cell) are O(n^-2), smaller.
    """
    return 2.3 * n ** -1.5


_K = np.array([0, 2, 2, 3, 4, 0])           # power of c01-bar in each invariant


def _phase_normalised(inv):
    """Invariants divided by |c01|^k: c_pq e^{-ik arg c01}, magnitude |c_pq| (comparable scale)."""
    return inv / np.abs(inv[5]) ** _K


def _tol(n, c01):
    """|d(c_pq e^{-ik arg c01})| <= |dc_pq| + k |c_pq| |dc01| / |c01| <= eps (1 + k/|c01|)."""
    return _eps(n) * (1.0 + _K / c01)


# ---------------------------------------------------------------------------------------------
# invariance properties


@settings(max_examples=25, deadline=None)
@given(psi=st.floats(0.0, 2 * math.pi), n=st.sampled_from([64, 96, 128]))
def test_rotation_invariance_of_the_complete_set(psi, n):
    vx, vy, m = _sample(_generic_theta, n)
    vx2, vy2, m2 = _sample(_generic_theta, n, psi)
    a = invariants(window_moments(vx, vy, m, window=n))
    b = invariants(window_moments(vx2, vy2, m2, window=n))
    assert abs(a[5]) > 0.2                       # c01 is not degenerate: the set is informative
    assert np.all(np.abs(_phase_normalised(a) - _phase_normalised(b)) <= _tol(n, abs(a[5])))


@settings(max_examples=25, deadline=None)
@given(psi=st.floats(0.0, 2 * math.pi))
def test_moments_follow_the_doubled_weight_rule(psi):
    """c_pq -> e^{i(p-q+2) psi} c_pq (SPEC §1) for an arbitrary rotation."""
    n = 128
    c1 = window_moments(*_sample(_generic_theta, n), window=n).c
    c2 = window_moments(*_sample(_generic_theta, n, psi), window=n).c
    for (p, q), v in c1.items():
        assert abs(c2[(p, q)] - np.exp(1j * (p - q + 2) * psi) * v) <= _eps(n)


def test_quarter_turn_is_exact():
    """A 90° rotation maps the grid onto itself: the weight rule holds to rounding."""
    n = 64
    vx, vy, m = _sample(_generic_theta, n)
    Y, X = np.mgrid[0:n, 0:n]
    src = ((n - 1) - X, Y)                     # p = R90 q  ->  value at p from R-90 p
    vx2, vy2, m2 = -vy[src], vx[src], m[src]
    c1 = window_moments(vx, vy, m, window=n).c
    c2 = window_moments(vx2, vy2, m2, window=n).c
    for (p, q), v in c1.items():
        assert c2[(p, q)] == pytest.approx(1j ** (p - q + 2) * v, abs=1e-12)


@settings(max_examples=15, deadline=None)
@given(n1=st.integers(40, 80), k=st.integers(2, 3), disk=st.booleans())
def test_scale_invariance(n1, k, disk):
    """One field on an n and a k*n grid: equal invariants within the coarse grid's tolerance."""
    a = invariants(window_moments(*_sample(_generic_theta, n1, disk=disk), window=n1))
    b = invariants(window_moments(*_sample(_generic_theta, k * n1, disk=disk), window=k * n1))
    assert np.all(np.abs(_phase_normalised(a) - _phase_normalised(b)) <= _tol(n1, abs(a[5])))


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_sign_flips_change_nothing_exactly(seed):
    rng = np.random.default_rng(seed)
    vx, vy, m = synthetic_field("spiral", 64, sigma=0.3, rng=rng, flip=False, mask="disk")
    s = rng.choice([-1.0, 1.0], vx.shape)
    f1, _ = doubled_field(vx, vy, m)
    f2, _ = doubled_field(s * vx, s * vy, m)
    assert np.array_equal(f1, f2)
    a = invariants(window_moments(vx, vy, m))
    b = invariants(window_moments(s * vx, s * vy, m))
    assert np.array_equal(a, b)
    assert detect(vx, vy, m).distances == detect(s * vx, s * vy, m).distances


def test_mirror_conjugates_the_invariants():
    n = 64
    vx, vy, m = _sample(_generic_theta, n)
    a = invariants(window_moments(vx, vy, m, window=n))
    b = invariants(window_moments(vx[::-1], -vy[::-1], m[::-1], window=n))
    assert np.allclose(b, np.conj(a), atol=1e-12)


def test_fft_sliding_moments_equal_direct_sums():
    rng = np.random.default_rng(3)
    vx, vy, m = synthetic_field("curl", 57, sigma=0.5, rng=rng, mask="disk", centre=(20.3, 31.9))
    m[5:9, 30:40] = False                      # a hole
    f, valid = doubled_field(vx, vy, m)
    side = window_side(f.shape)
    s = sliding_moments(f, valid, side, full=True)
    names = {(0, 0): "S00", (0, 2): "S02", (0, 1): "S01", (1, 0): "S10", (1, 1): "S11",
             (2, 0): "S20"}
    for (i, j) in [(28, 28), (0, 0), (3, 50), (56, 10), (31, 20), (6, 34)]:
        wm = window_moments(vx, vy, m, centre_xy=(j, i), window=side)
        assert s["N"][i, j] == wm.n
        n = max(wm.n, 1)
        for pq, key in names.items():
            assert s[key][i, j] / n == pytest.approx(wm.c[pq], abs=1e-10)
        assert s["Q"][i, j] / n == pytest.approx(wm.m[(1, 1)].real, abs=1e-10)
        assert s["P02"][i, j] / n == pytest.approx(wm.m[(0, 2)], abs=1e-10)
        assert abs(s["A"][i, j]) / n == pytest.approx(wm.a_star, abs=1e-10)
        if s["Gc"][i, j]:
            assert s["G"][i, j] / s["Gc"][i, j] == pytest.approx(wm.rho2, abs=1e-10)


# ---------------------------------------------------------------------------------------------
# classification


def _random_sample(kind, rng, size=96, sigma=0.2):
    side = window_side((size, size))
    c0 = (size - 1) / 2.0
    off = rng.uniform(-side / 4, side / 4, 2)
    prm = dict(centre=(c0 + off[0], c0 + off[1]), rotation_deg=rng.uniform(0, 360),
               beta_deg=rng.uniform(20, 70) * rng.choice([-1, 1]), alpha_deg=rng.uniform(-90, 90),
               mask=str(rng.choice(["square", "disk"])))
    return prm, synthetic_field(kind, size, sigma=sigma, rng=rng, **prm)


def _angle_err(a, b, period=180.0):
    d = (a - b) % period
    return min(d, period - d)


@pytest.mark.parametrize("kind", ["star", "curl", "spiral", "shear"])
def test_clean_template_has_zero_distance_to_itself(kind):
    vx, vy, m = synthetic_field(kind, 81, beta_deg=40, alpha_deg=25, flip=False)
    det = detect(vx, vy, m)
    assert det.pattern == kind
    # not exactly 0: the coherence estimate sees the field turn between neighbours near the
    # singularity (1 - cos 2Δθ ~ 2/r², mean ~ 4 ln(R)/R² over the window)
    assert det.distances[kind] < 1e-2
    others = [v for k, v in det.distances.items() if k != kind]
    assert min(others) > 0.3                   # templates are well apart (ζ = 0.15)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), kind=st.sampled_from(["star", "curl", "spiral", "shear"]))
def test_noisy_template_classifies_as_itself(seed, kind):
    rng = np.random.default_rng(seed)
    prm, (vx, vy, m) = _random_sample(kind, rng)
    det = detect(vx, vy, m)
    assert det.pattern == kind
    if kind == "shear":
        assert _angle_err(det.alpha_deg, prm["alpha_deg"] + prm["rotation_deg"]) <= 2.0
        assert det.centre_xy is None and det.beta_deg is None
    else:
        cx, cy = prm["centre"]
        assert math.hypot(det.centre_xy[0] - cx, det.centre_xy[1] - cy) <= 1.0
        assert det.alpha_deg is None
    if kind == "spiral":
        assert abs(det.beta_deg - prm["beta_deg"]) <= 5.0


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_curl_centre_within_one_cell(seed):
    rng = np.random.default_rng(seed)
    cx, cy = rng.uniform(30, 66, 2)
    vx, vy, m = synthetic_field("curl", 96, centre=(cx, cy), sigma=0.2, rng=rng, mask="disk")
    det = detect(vx, vy, m)
    assert det.pattern == "curl"
    assert math.hypot(det.centre_xy[0] - cx, det.centre_xy[1] - cy) <= 1.0


@pytest.mark.parametrize("seed", range(4))
def test_random_noise_is_none(seed):
    vx, vy, m = synthetic_field("noise", 96, rng=seed, mask=["square", "disk"][seed % 2])
    det = detect(vx, vy, m)
    assert det.pattern == "none"
    assert min(det.distances.values()) > 0.5


def test_saddle_is_none():
    """θ = −φ (index −1/2) is not in the library."""
    n = 80
    c = (n - 1) / 2
    ys, xs = np.mgrid[0:n, 0:n]
    th = -np.arctan2(ys - c, xs - c)
    assert detect(np.cos(th), np.sin(th)).pattern == "none"


def test_detection_map_shapes_and_centre_window():
    vx, vy, m = synthetic_field("star", 72, sigma=0.2, rng=1, mask="disk")
    pat, dist, side = detection_map(vx, vy, m)
    assert pat.shape == (72, 72) and pat.dtype == np.int8
    assert dist.shape == (72, 72, 4)
    assert pat[36, 36] == PATTERNS.index("star")
    assert np.all(pat[~m] == -1) and np.all(np.isnan(dist[~m]))
    det = detect(vx, vy, m, with_map=True)
    assert np.array_equal(det.map_pattern, pat)
    assert det.window == side == 47


def test_scale_free_classification_on_small_grids():
    for kind in ("star", "curl", "spiral", "shear"):
        vx, vy, m = synthetic_field(kind, 32, sigma=0.2, rng=7, beta_deg=45, alpha_deg=-30)
        assert detect(vx, vy, m).pattern == kind


# ---------------------------------------------------------------------------------------------
# field files


def test_field_file_round_trip(tmp_path):
    vx, vy, m = synthetic_field("curl", 20, rng=0, mask="disk")
    p = save_field(tmp_path / "f.npz", vx, vy, m, weight=np.ones((20, 20)))
    vx2, vy2, m2 = load_field(p)
    assert np.array_equal(vx2, vx) and np.array_equal(vy2, vy) and np.array_equal(m2, m)
    assert set(np.load(p).files) == {"vx", "vy", "mask", "weight"}
    save_field(tmp_path / "g.npz", vx, vy)
    assert load_field(tmp_path / "g.npz")[2].all()
    assert not list(tmp_path.glob(".*"))       # no temporary left behind


def _write(path, **arrays):
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("case", ["missing", "text", "no_vy", "shapes", "ndim", "nan", "empty",
                                  "zero", "mask_shape"])
def test_bad_field_files_raise_one_line(tmp_path, case):
    a = np.ones((8, 8))
    p = tmp_path / "bad.npz"
    if case == "text":
        p.write_text("not a field")
    elif case == "no_vy":
        _write(p, vx=a)
    elif case == "shapes":
        _write(p, vx=a, vy=np.ones((8, 7)))
    elif case == "ndim":
        _write(p, vx=np.ones(8), vy=np.ones(8))
    elif case == "nan":
        b = a.copy()
        b[2, 3] = np.nan
        _write(p, vx=a, vy=b)
    elif case == "empty":
        _write(p, vx=a, vy=a, mask=np.zeros((8, 8), bool))
    elif case == "zero":
        z = np.zeros((8, 8))
        z[0, 0] = 1.0                          # nonzero only outside the mask
        m = np.ones((8, 8), bool)
        m[0, 0] = False
        _write(p, vx=z, vy=z, mask=m)
    elif case == "mask_shape":
        _write(p, vx=a, vy=a, mask=np.ones((4, 4), bool))
    with pytest.raises(FieldError) as ei:
        load_field(p)
    msg = str(ei.value)
    assert "\n" not in msg and str(p) in msg


# ---------------------------------------------------------------------------------------------
# the matched filter: invariance, small noisy fields, calibration


def test_centre_sums_equal_direct_sums():
    rng = np.random.default_rng(4)
    vx, vy, m = synthetic_field("spiral", 23, sigma=0.5, rng=rng, mask="notched")
    f, valid = doubled_field(vx, vy, m)
    T = centre_sums(f)
    ys, xs = np.nonzero(valid)
    for i, j in [(11, 11), (0, 0), (22, 5), (7, 19)]:
        d = (xs - j) + 1j * (ys - i)
        keep = d != 0
        ref = np.sum(np.conj(d[keep]) / d[keep] * f[ys[keep], xs[keep]])
        assert T[i, j] == pytest.approx(ref, abs=1e-9)


@pytest.mark.parametrize("kind", ["star", "curl", "spiral", "shear"])
def test_quarter_turn_gives_the_same_detection(kind):
    """A 90° turn of domain and vectors maps the grid onto itself: the matched filter's
    significance and probabilities are unchanged, the centre turns with the field."""
    n = 21
    vx, vy, m = synthetic_field(kind, n, sigma=0.8, rng=9, centre=(9.3, 11.6), beta_deg=40,
                                alpha_deg=15, mask="ellipse", magnitude="random")
    Y, X = np.mgrid[0:n, 0:n]
    src = ((n - 1) - X, Y)
    a = detect(vx, vy, m)
    b = detect(-vy[src], vx[src], m[src])
    assert a.pattern == b.pattern == kind
    assert b.score == pytest.approx(a.score, rel=1e-9)
    for k in PATTERNS:
        assert b.probabilities[k] == pytest.approx(a.probabilities[k], abs=1e-9)
    if a.centre_xy is not None:                # (x, y) -> (n - 1 - y, x)
        assert b.centre_xy == pytest.approx((n - 1 - a.centre_xy[1], a.centre_xy[0]), abs=1e-6)
    if kind == "shear":
        assert _angle_err(b.alpha_deg, a.alpha_deg + 90.0) < 1e-6


def _bench_sample(kind, rng, lo, hi, sigma, index):
    from ofdpath.commands.detect_bench import sample_params

    n = int(rng.integers(lo, hi + 1))
    prm = sample_params(kind, n, rng, index)
    return prm, synthetic_field(sigma=sigma, rng=rng, **prm)


@pytest.mark.parametrize("kind", ["star", "curl", "spiral", "shear"])
def test_small_noisy_windows_are_detected(kind):
    """16-24 cells across, σ 0.8, random offsets, rotations, masks, lengths and flips (the
    bench's generator): at least 95 % right in every pattern (40 seeded fields)."""
    rng = np.random.default_rng([21, PATTERNS.index(kind)])
    got = [detect(*_bench_sample(kind, rng, 16, 24, 0.8, i)[1]).pattern for i in range(40)]
    assert sum(g == kind for g in got) >= 38, got


def test_large_fields_are_detected_and_shear_angle_within_a_degree():
    rng = np.random.default_rng(22)
    for i in range(12):
        kind = ("star", "curl", "spiral", "shear")[i % 4]
        prm, (vx, vy, m) = _bench_sample(kind, rng, 96, 200, 0.4, i)
        det = detect(vx, vy, m)
        assert det.pattern == kind, (i, det.pattern)
        assert det.confidence > 0.99
        if kind == "shear":
            assert _angle_err(det.alpha_deg, prm["alpha_deg"] + prm["rotation_deg"]) <= 1.0


def test_pure_noise_is_none_and_templates_are_confident():
    """The none threshold's false-positive rate on pure noise stays near the calibrated ~1 %
    (at most 2 of 100 small fields named); a named answer carries its probability."""
    rng = np.random.default_rng(23)
    named = 0
    for i in range(100):
        det = detect(*_bench_sample("noise", rng, 16, 24, 0.0, i)[1])
        assert sum(det.probabilities.values()) == pytest.approx(1.0)
        if det.pattern == "none":
            assert det.confidence is None
            assert det.score < det.threshold or det.explained < 0.5
        else:
            named += 1
    assert named <= 2
    det = detect(*synthetic_field("curl", 20, sigma=0.8, rng=3, mask="disk"))
    assert det.pattern == "curl" and det.confidence == det.probabilities["curl"] > 0.5
    assert det.runner_up != "curl" and det.score >= det.threshold
    assert det.to_json()["confidence"] == det.confidence


def test_sample_point_distances_are_the_paper_distances():
    """Table 2/4 style: the first sample point is the centre found; its window's distances are
    those detect reports for the centred templates."""
    vx, vy, m = synthetic_field("curl", 81, sigma=0.2, rng=5, mask="disk")
    det = detect(vx, vy, m)
    pts = sample_points(det, vx.shape)
    assert len(pts) == 4 and pts[0] == (round(det.centre_xy[1]), round(det.centre_xy[0]))
    rows = point_distances(vx, vy, m, pts)
    for k in ("curl", "star", "spiral"):
        assert rows[0][k] == pytest.approx(det.distances[k], abs=1e-9)
    assert rows[0]["curl"] < 0.15 < min(rows[0]["star"], rows[0]["shear"])
