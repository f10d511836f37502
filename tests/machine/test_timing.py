"""Machining time: eq 2.8/2.9 exactly, the acceleration model's bounds and closed forms."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ofdpath.machine.machines import Machine, load_machine
from ofdpath.machine import timing as T

HAAS = load_machine("haas-vf2tr")


def _with(machine, **kw):
    fields = {f.name: getattr(machine, f.name) for f in dataclasses.fields(machine)}
    fields.update(kw)
    return Machine(**fields)


def test_straight_move_without_rotation_takes_l_over_f0():
    cc = np.array([[0.0, 0, 0], [100.0, 0, 0]])
    j = np.array([[0.0, 0, 0, 0, 0], [100.0, 0, 0, 0, 0]])
    tm = T.machining_time(HAAS, cc, j, 35.0, np.array([2, 0]))
    assert tm.cut_time_s == pytest.approx(100.0 / 35.0, rel=1e-15)
    assert tm.time_s == tm.cut_time_s  # no safe Z: nothing else is timed
    assert tm.feed_mm_s[0] == pytest.approx(35.0)
    assert tm.limiting_axis[0] == T.LIMIT_FEED
    assert tm.length_mm == pytest.approx(100.0) and tm.feed_mean_mm_s == pytest.approx(35.0)


def test_c_rotation_limits_feed_exactly_as_eq_2_8():
    """1 mm of CC travel while C turns 90 deg: F = v_C l / d_C = 150 * 1 / 90 mm/s."""
    j0 = np.array([[10.0, 0, 0, 30.0, 0.0]])
    j1 = np.array([[10.0, 1.0, 0, 30.0, 90.0]])
    f = T.segment_feed(HAAS, j0, j1, np.array([1.0]), 35.0)
    assert f[0] == pytest.approx(150.0 * 1.0 / 90.0, rel=1e-15)
    t, _, lim = T.segment_time(HAAS, j0, j1, np.array([1.0]), 35.0)
    assert lim[0] == 4 and t[0] == pytest.approx(90.0 / 150.0, rel=1e-15)
    # The programmed feed governs when it is the smaller one.
    f2 = T.segment_feed(HAAS, j0, j1, np.array([1.0]), 1.0)
    assert f2[0] == 1.0


def test_time_lost_to_each_axis_cap_is_t_minus_l_over_f0():
    """Three fed moves: one at F0, one capped by C (90 deg over 1 mm), one capped by A (50 deg
    over 1 mm); a retract between them loses nothing to the caps."""
    cc = np.array([[0.0, 0, 0], [10.0, 0, 0], [10.0, 1.0, 0], [20.0, 1.0, 0], [20.0, 2.0, 0]])
    j = np.array([[0.0, 0, 0, 30, 0], [10.0, 0, 0, 30, 0], [10.0, 1.0, 0, 30, 90],
                  [20.0, 1.0, 0, 30, 90], [20.0, 2.0, 0, 80, 90]])
    tm = T.machining_time(HAAS, cc, j, 35.0, np.array([2, 0, 0, 2, 0]), safe_z_mm=50.0)
    assert list(tm.limiting_axis) == [T.LIMIT_FEED, 4, T.LIMIT_RAPID, 3]
    assert tm.capped_s[4] == pytest.approx(90.0 / 150.0 - 1.0 / 35.0, rel=1e-12)
    assert tm.capped_s[3] == pytest.approx(50.0 / 100.0 - 1.0 / 35.0, rel=1e-12)
    assert np.all(tm.capped_s[:3] == 0.0)
    assert tm.cut_time_s == pytest.approx(12.0 / 35.0 + tm.capped_s.sum(), rel=1e-12)  # 12 mm fed


def test_eq_2_8_by_definition():
    rng = np.random.default_rng(0)
    j0 = rng.normal(size=(500, 5)) * [10, 10, 10, 20, 40]
    j1 = j0 + rng.normal(size=(500, 5)) * [1, 1, 1, 2, 4] * (rng.random((500, 5)) < 0.7)
    ln = rng.uniform(0.01, 3, 500)
    f0 = rng.uniform(1, 300, 500)
    got = T.segment_feed(HAAS, j0, j1, ln, f0)
    d = np.abs(j1 - j0)
    with np.errstate(divide="ignore"):
        ref = np.minimum(f0, np.min(np.where(d > 0, HAAS.vmax * ln[:, None] / d, np.inf), axis=1))
    np.testing.assert_allclose(got, ref, rtol=1e-13)


def test_zero_travel_axes_impose_nothing_and_zero_length():
    j = np.zeros((2, 5))
    f = T.segment_feed(HAAS, j[:1], j[1:], np.array([0.0]), 20.0)
    assert f[0] == 20.0
    t, _, _ = T.segment_time(HAAS, j[:1], j[1:] + [0, 0, 0, 0, 30.0], np.array([0.0]), 20.0)
    assert t[0] == pytest.approx(30.0 / 150.0)


def test_total_is_sum_of_segment_times_and_links():
    rng = np.random.default_rng(1)
    n = 300
    cc = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    j = np.column_stack([cc, np.cumsum(rng.normal(size=n)), np.cumsum(rng.normal(size=n) * 5)])
    link = np.zeros(n, np.int8)
    link[[0, 100, 200]] = 2
    link[[50, 150]] = 1
    tm = T.machining_time(HAAS, cc, j, 30.0, link, safe_z_mm=float(cc[:, 2].max() + 30))
    ln = np.linalg.norm(np.diff(cc, axis=0), axis=1)
    t_ref = ln / T.segment_feed(HAAS, j[:-1], j[1:], ln, 30.0)
    fed = link[1:] != 2
    assert tm.cut_time_s + tm.link_time_s == pytest.approx(t_ref[fed].sum(), rel=1e-12)
    assert tm.link_time_s == pytest.approx(t_ref[link[1:] == 1].sum(), rel=1e-12)
    assert tm.time_s == pytest.approx(tm.cut_time_s + tm.link_time_s + tm.rapid_time_s)
    assert tm.rapid_time_s > 0
    assert (tm.limiting_axis[~fed] == T.LIMIT_RAPID).all()
    assert tm.feed_mm_s.shape == (n - 1,)
    assert tm.time_accel_s >= tm.time_s


def test_rapid_link_time_by_hand():
    """Retract to safe Z, turn the table while moving X Y, rapid down, plunge: each phase at
    its own axis limits."""
    j = np.array([[0.0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0], [50.0, 20.0, 5.0, 10.0, 90.0]])
    cc = j[:, :3].copy()
    safe, appr, plunge = 100.0, 2.0, 10.0
    tm = T.machining_time(HAAS, cc, j, plunge, np.array([2, 0, 2]), safe_z_mm=safe,
                          approach_mm=appr)
    rv = HAAS.rapid
    first = (safe - appr) / rv[2] + appr / plunge
    link = (safe / rv[2] + max(10 / rv[3], 90 / rv[4], 49 / rv[0], 20 / rv[1])
            + (safe - 5 - appr) / rv[2] + appr / plunge)
    final = (safe - 5) / rv[2]
    assert tm.rapid_time_s == pytest.approx(first + link + final, rel=1e-12)
    assert tm.segment_time_s[1] == pytest.approx(link, rel=1e-12)


def test_trapezoid_closed_form_single_move():
    """A single straight move from rest to rest: t = L/F + F/a (trapezoid), 2 sqrt(L/a) else."""
    F = 35.0
    for L, a in ((100.0, 5000.0), (0.1, 5000.0), (0.2, 100.0), (50.0, 3.0)):
        m = _with(HAAS, amax=(a, a, a, 1000.0, 1000.0))
        cc = np.array([[0.0, 0, 0], [L, 0, 0]])
        j = np.column_stack([cc, np.zeros((2, 2))])
        tm = T.machining_time(m, cc, j, F, np.array([2, 0]))
        ref = L / F + F / a if L >= F * F / a else 2 * np.sqrt(L / a)
        assert tm.time_accel_s == pytest.approx(ref, rel=1e-12)
        assert tm.time_s == pytest.approx(L / F, rel=1e-15)


def test_trapezoid_split_into_many_collinear_segments():
    """Collinear segments have no junction limit: the same closed form as one move."""
    F, a, L = 35.0, 500.0, 40.0
    m = _with(HAAS, amax=(a, a, a, 1000.0, 1000.0))
    x = np.linspace(0, L, 401)
    cc = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    j = np.column_stack([cc, np.zeros((len(x), 2))])
    link = np.zeros(len(x), np.int8)
    link[0] = 2
    tm = T.machining_time(m, cc, j, F, link)
    assert tm.time_accel_s == pytest.approx(L / F + F / a, rel=1e-9)


def test_circle_respects_centripetal_limit():
    """A full circle of radius R cut at F0 above sqrt(a R): the steady speed is sqrt(a R)."""
    R, a, F = 10.0, 100.0, 200.0
    m = _with(HAAS, amax=(a, a, a, 1000.0, 1000.0), vmax=(1e4, 1e4, 1e4, 100.0, 150.0))
    s = np.linspace(0, 20 * np.pi, 20001)
    cc = np.column_stack([R * np.cos(s), R * np.sin(s), np.zeros_like(s)])
    j = np.column_stack([cc, np.zeros((len(s), 2))])
    link = np.zeros(len(s), np.int8)
    link[0] = 2
    tm = T.machining_time(m, cc, j, F, link)
    v = np.sqrt(a * R)
    length = 10 * 2 * np.pi * R
    # The axes' own components need sqrt(2) more headroom at worst; bound both ways.
    assert length / F < tm.time_accel_s
    assert length / (v * np.sqrt(2)) * 0.95 < tm.time_accel_s < length / v * 1.1


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 80))
def test_accel_time_bounds_and_limit(seed, n):
    rng = np.random.default_rng(seed)
    cc = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    j = np.column_stack([cc, np.cumsum(rng.normal(size=n) * 3), np.cumsum(rng.normal(size=n) * 9)])
    j[rng.random(n) < 0.1, :3] += 0  # keep the CC/joint correspondence
    link = rng.choice([0, 0, 0, 1, 2], n).astype(np.int8)
    link[0] = 2
    feed = rng.uniform(5, 100, n)
    tm = T.machining_time(HAAS, cc, j, feed, link, safe_z_mm=float(cc[:, 2].max() + 5))
    assert tm.time_accel_s >= tm.time_s * (1 - 1e-12)
    assert tm.cut_accel_s >= tm.cut_time_s * (1 - 1e-12)
    fast = _with(HAAS, amax=(1e13,) * 5)
    tf = T.machining_time(fast, cc, j, feed, link, safe_z_mm=float(cc[:, 2].max() + 5))
    assert tf.time_s == pytest.approx(tm.time_s, rel=1e-12)
    assert tf.time_accel_s == pytest.approx(tf.time_s, rel=1e-4)


def test_accel_time_decreases_with_acceleration():
    rng = np.random.default_rng(5)
    n = 400
    cc = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    j = np.column_stack([cc, np.cumsum(rng.normal(size=n)), np.cumsum(rng.normal(size=n) * 5)])
    link = np.zeros(n, np.int8)
    link[0] = 2
    times = [T.machining_time(_with(HAAS, amax=(s * 5000,) * 3 + (s * 1000,) * 2), cc, j, 50.0,
                              link).time_accel_s for s in (0.1, 1, 10, 100, 1e4)]
    assert all(a >= b for a, b in zip(times, times[1:]))


def test_reorientation_in_place():
    """No CC travel, C turns 45 deg: eq 2.8 gives d/v; with acceleration a rest-to-rest move."""
    cc = np.zeros((2, 3))
    j = np.array([[0, 0, 0, 20.0, 0], [0, 0, 0, 20.0, 45.0]])
    tm = T.machining_time(HAAS, cc, j, 30.0, np.array([2, 0]))
    assert tm.cut_time_s == pytest.approx(45 / 150)
    assert tm.cut_accel_s == pytest.approx(T.trapezoid_time(45.0, 150.0, 1000.0))
    assert tm.cut_accel_s == pytest.approx(45 / 150 + 150 / 1000)


def test_bad_arguments():
    with pytest.raises(ValueError):
        T.machining_time(HAAS, np.zeros((2, 3)), np.zeros((3, 5)), 1.0, np.array([2, 0]))
    with pytest.raises(ValueError):
        T.segment_feed(HAAS, np.zeros((1, 5)), np.zeros((1, 5)), np.ones(1), 0.0)
