"""Rotary axes held in steps (ofdpath.machine.stepped)."""

from __future__ import annotations

import numpy as np
import pytest

from ofdpath.machine.gcode import write_program
from ofdpath.machine.controller_model import predict_time
from ofdpath.machine.ik import fk, ik
from ofdpath.machine.machines import load_machine
from ofdpath.machine.stepped import hold_rotaries, stretches

MACHINE = load_machine("haas-vf2tr")
R = 1.0


def _fewest(rot, band, boundary):
    """Fewest stretches by dynamic programming over every split (reference)."""
    n = len(rot)
    best = [0] + [10 ** 9] * n
    for j in range(1, n + 1):
        for i in range(j - 1, -1, -1):
            seg = slice(i, j)
            if boundary[i + 1:j].any():
                break
            lo = (rot[seg] - band[seg]).max(axis=0)
            hi = (rot[seg] + band[seg]).min(axis=0)
            if np.any(lo > hi):
                break
            best[j] = min(best[j], best[i] + 1)
    return best[n]


@pytest.mark.parametrize("seed", range(6))
def test_stretches_fewest_and_within_bands(seed):
    rng = np.random.default_rng(seed)
    n = 40
    rot = np.cumsum(rng.normal(0, 0.8, (n, 2)), axis=0)
    band = rng.uniform(0.3, 1.5, (n, 2))
    boundary = rng.random(n) < 0.1
    boundary[0] = True
    label, held = stretches(rot, band, boundary)
    assert np.all(np.diff(label) >= 0) and label[0] == 0
    assert np.all(np.abs(held[label] - rot) <= band + 1e-12)
    assert np.all(np.diff(label)[boundary[1:]] == 1)
    assert len(held) == _fewest(rot, band, boundary)


def _ring(n=400, radius=8.0, z=3.0, tilt_deg=50.0):
    """Ball centres on a ring round the C axis with the axis leaning outward (a wall seen
    from outside): C turns a full revolution along it."""
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    out = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])
    t = np.radians(tilt_deg)
    axis = np.sin(t) * out + np.cos(t) * np.array([0.0, 0.0, 1.0])
    centre = radius * out + np.array([0.0, 0.0, z])
    link = np.zeros(n, np.int8)
    link[0] = 2
    return centre, axis, link


def test_hold_keeps_centres_and_band_and_fewer_rotary_moves():
    centre, axis, link = _ring()
    joints = ik(MACHINE, centre - R * axis, axis, tool_radius_mm=R, link=link)
    tol = 1.5
    held, n_rot = hold_rotaries(MACHINE, joints, link, centre, tool_radius_mm=R, tol_deg=tol)
    tip, ax = fk(MACHINE, held)
    assert np.allclose(tip + R * ax, centre, atol=1e-9)
    ang = np.degrees(np.arccos(np.clip(np.sum(ax * axis, axis=1), -1, 1)))
    assert ang.max() <= tol + 1e-6
    # Ends of the run keep their own axes.
    assert np.allclose(held[[0, -1], 3:], joints[[0, -1], 3:])
    before = int(np.count_nonzero(np.any(np.abs(np.diff(joints[:, 3:], axis=0)) > 1e-9, axis=1)))
    assert before == len(joints) - 1
    # 360 deg of C at 50 deg tilt in steps of at most 2 * 1.5 / sin 50 deg.
    assert n_rot <= 360.0 / (2 * tol / np.sin(np.radians(50))) * 1.2 + 2
    assert n_rot < before / 4


def test_hold_refused_points_keep_their_axis():
    centre, axis, link = _ring(n=200)
    joints = ik(MACHINE, centre - R * axis, axis, tool_radius_mm=R, link=link)
    refused = np.zeros(len(joints), bool)
    refused[50:60] = True

    def admissible(rows, ax):
        return ~refused[rows]

    held, _ = hold_rotaries(MACHINE, joints, link, centre, tool_radius_mm=R, tol_deg=1.5,
                            admissible=admissible)
    assert np.allclose(held[50:60, 3:], joints[50:60, 3:])
    assert np.any(np.abs(held[100:150, 3:] - joints[100:150, 3:]) > 1e-6)


def test_hold_zero_tolerance_is_identity():
    centre, axis, link = _ring(n=50)
    joints = ik(MACHINE, centre - R * axis, axis, tool_radius_mm=R, link=link)
    held, _ = hold_rotaries(MACHINE, joints, link, centre, tool_radius_mm=R, tol_deg=0.0)
    assert np.array_equal(held, joints)


def test_held_ring_is_faster_on_the_controller_model():
    centre, axis, link = _ring()
    joints = ik(MACHINE, centre - R * axis, axis, tool_radius_mm=R, link=link)
    held, _ = hold_rotaries(MACHINE, joints, link, centre, tool_radius_mm=R, tol_deg=1.5)
    times = []
    for j in (joints, held):
        text = write_program(j, 10.0, link, machine=MACHINE, safe_z_mm=40.0, feed_mode="inverse-time",
                             duration_s=np.full(len(j), 0.0126), blend_tol_mm=0.005)
        times.append(predict_time(text, MACHINE).time_s)
    assert times[1] < 0.6 * times[0]


@pytest.mark.parametrize("bad", [-0.5, 10.5, float("nan"), float("inf")])
def test_hold_tolerance_is_checked(bad):
    from ofdpath.config import PlanConfig
    from ofdpath.errors import ConfigError
    with pytest.raises(ConfigError, match="--hold-tol"):
        PlanConfig(hold_tol_deg=bad)


def test_compiled_stretches_equal_the_plain_kernel():
    rng = np.random.default_rng(7)
    n = 30000
    rot = np.cumsum(rng.normal(0, 0.6, (n, 2)), axis=0)
    band = rng.uniform(0.2, 1.5, (n, 2))
    boundary = rng.random(n) < 0.01
    la, ha = stretches(rot, band, boundary)
    lb, hb = stretches(rot, band, boundary, compiled=False)
    assert np.array_equal(la, lb) and np.array_equal(ha, hb)
