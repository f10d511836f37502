"""The controller time model (machine/controller_model.py) against closed forms and, when
LinuxCNC is installed, against LinuxCNC 2.9 itself on short hand-made programs."""

from __future__ import annotations

import numpy as np
import pytest

from ofdpath.machine.controller_model import WINDOW_CYCLES, block_limits, predict_time
from ofdpath.machine.machines import load_machine

H = "G21 G90 G94 G17\n"
END = "M2\n"
DT = 1e-3
WINDOW = WINDOW_CYCLES * DT
MACH = load_machine("haas-vf2tr")
A_XYZ = float(MACH.amax[0])  # 5000 mm/s²
A_ROT = float(MACH.amax[4])  # 1000 deg/s²


def _t(program: str, **kw) -> float:
    return predict_time(H + program + END, start=None, **kw).time_s


_TURNS = "".join(
    f"G1 X{10 * k + 8:.1f} Y0 Z0 F2100\n{{pre}}G1 Z0.2\nG93 G1 X{10 * k + 9:.1f} Z0.6 "
    f"A{2.5 * (k + 1):.1f} C{7.0 * (k + 1):.1f} F1500\n{{post}}G94 G1 Z0.4 F2100\n"
    for k in range(6))


def _trapezoid(length: float, v: float, a: float) -> float:
    """Rest to rest at speed v and acceleration a."""
    if v * v / a >= length:
        return 2.0 * np.sqrt(length / a)
    return length / v + v / a


SQUARE = "G1 X50 F3000\nG1 Y50\nG1 X0\nG1 Y0\n"
_ROT_ROWS = "\n".join("G1 X%.4f A%.4f C%.4f F1200" % (0.2 * i, 3 * np.sin(i / 10), 0.5 * i)
                      for i in range(1, 201)) + "\n"
_XYZ_ROWS = "\n".join("G1 X%.4f F1200" % (0.2 * i) for i in range(1, 201)) + "\n"


# --------------------------------------------------------------------------- closed forms


def test_exact_stop_line_is_a_trapezoid():
    # G61.1: the planner stops at the end with the full acceleration.
    t = _t("G61.1\nG1 X100 F6000\n")
    assert t == pytest.approx(_trapezoid(100.0, 100.0, A_XYZ) + WINDOW, abs=3 * DT)


def test_blended_last_line_has_half_the_acceleration():
    # G64: the last segment keeps its parabolic terminal condition, which halves its
    # acceleration (tcGetOverallMaxAccel).
    t = _t("G1 X100 F6000\n")
    assert t == pytest.approx(_trapezoid(100.0, 100.0, A_XYZ / 2) + WINDOW, abs=3 * DT)


def test_short_line_is_a_triangle():
    t = _t("G61.1\nG1 X1 F12000\n")
    assert t == pytest.approx(2.0 * np.sqrt(1.0 / A_XYZ) + WINDOW, abs=3 * DT)


def test_rotary_only_move_feeds_in_degrees_per_minute():
    # F3000 on a C-only block: 50 deg/s against C's 150 deg/s and 1000 deg/s² (halved).
    t = _t("G1 C90 F3000\n")
    assert t == pytest.approx(_trapezoid(90.0, 50.0, A_ROT / 2) + WINDOW, abs=3 * DT)


def test_rotary_move_is_capped_by_the_axis_limit():
    # F60000 asks 1000 deg/s; A allows 100 deg/s.
    t = _t("G61.1\nG1 A90 F60000\n")
    assert t == pytest.approx(_trapezoid(90.0, 100.0, A_ROT) + WINDOW, abs=3 * DT)


def test_g93_block_durations():
    m = predict_time(H + "G93\nG1 X20 A30 F6\nG1 X40 A0 F12\n" + END, start=None)
    # 1/6 min and 1/12 min, plus a few tens of ms of acceleration.
    assert m.line_time_s[3] == pytest.approx(10.0, abs=0.05)
    assert m.line_time_s[4] == pytest.approx(5.0, abs=0.05)
    assert m.time_s == pytest.approx(15.0, abs=0.05)


def test_mixed_block_limits_follow_the_slowest_axis():
    vmax, amax = np.asarray(MACH.vmax), np.asarray(MACH.amax)
    lim = block_limits(np.zeros(5), np.array([[10.0, 0, 0, 50.0, 0]]), np.array([False]),
                       np.array([60000.0]), np.array([False]), vmax, amax)
    # A needs 0.5 s for 50 deg: the 10 mm of X get 20 mm/s; accel 10 / (50 / 1000) mm/s².
    assert lim["maxvel"][0] == pytest.approx(20.0)
    assert lim["reqvel"][0] == pytest.approx(20.0)
    assert lim["maxacc"][0] == pytest.approx(200.0)
    assert lim["length"][0] == pytest.approx(10.0)
    assert lim["rotary"][0]


def test_blending_beats_exact_stop():
    t61, t64 = _t("G61\n" + SQUARE), _t("G64\n" + SQUARE)
    assert t64 < t61
    m = predict_time(H + "G64\n" + SQUARE + END, start=None)
    assert m.arcs == 3  # one blend arc per corner


def test_short_rotary_segments_are_slower_than_xyz():
    # The same X motion, once with rotary motion in every block (parabolic blends: each
    # segment planned to a stop) and once XYZ only (tangent, look-ahead).
    t_rot, t_xyz = _t(_ROT_ROWS), _t(_XYZ_ROWS)
    assert t_rot > 1.5 * t_xyz
    assert t_xyz == pytest.approx(40.0 / 20.0, rel=0.02)  # 40 mm at 20 mm/s


def test_breakdown_adds_up():
    m = predict_time(H + "G0 Z5\n" + _ROT_ROWS + "G1 Y5\n" + END, start=None)
    assert m.rapid_s > 0 and m.rotary_s > 0 and m.xyz_s > 0
    assert m.rapid_s + m.rotary_s + m.xyz_s == pytest.approx(m.time_s - WINDOW, abs=1e-9)
    assert sum(m.line_time_s.values()) == pytest.approx(m.time_s - WINDOW, abs=1e-9)


def test_auto_start_skips_the_approach():
    prog = H + "G0 Z50\nG0 X30 Y20\nG0 Z5\nG1 Z0 F600\nG1 X40\n" + END
    auto = predict_time(prog)  # starts above the first point
    zero = predict_time(prog, start=None)
    assert auto.time_s < zero.time_s
    assert auto.xyz_s == pytest.approx(zero.xyz_s)  # the cut is the same
    # From (30, 20, 50) the header's G0 Z50 and G0 X30 Y20 do not move: only G0 Z5 remains
    # (a stop before the feed moves), 45 mm at 275 mm/s and 5000 mm/s².
    assert set(auto.line_time_s) == {4, 5, 6}
    assert auto.rapid_s == pytest.approx(_trapezoid(45.0, 275.0, A_XYZ), abs=3 * DT)


# --------------------------------------------------------------------------- LinuxCNC itself

LCNC_PROGRAMS = {
    "line": "G1 X100 F600\n",
    "square-g61": "G61\n" + SQUARE,
    "square-g64": "G64\n" + SQUARE,
    "rotary": "G1 C90 F3000\n",
    "g93": "G93\nG1 X20 A30 F6\nG1 X40 A0 F12\n",
    "rotary-200": _ROT_ROWS,
    # Turns in place between a cut, a short lift and a plunge (a bull-nose's held axis),
    # blended (G64) and stopping exactly (G61 on the lift and the turn).
    "turns-g64": "G64 P0.005\n" + _TURNS.format(pre="", post=""),
    "turns-g61": "G64 P0.005\n" + _TURNS.format(pre="G61\n", post="G64 P0.005\n"),
}


@pytest.fixture(scope="module")
def lcnc():
    from ofdpath.check.controller import controller_time, linuxcnc_missing

    why = linuxcnc_missing()
    if why is not None:
        pytest.skip(why)
    return controller_time


@pytest.mark.parametrize("name", list(LCNC_PROGRAMS))
def test_model_matches_linuxcnc(lcnc, name):
    prog = H + LCNC_PROGRAMS[name] + END
    measured = lcnc(prog, start=None).time_s
    model = predict_time(prog, start=None).time_s
    assert model == pytest.approx(measured, rel=0.01, abs=5 * DT)


def test_turns_in_place_stopping_exactly_are_faster(lcnc):
    # Under G64 LinuxCNC 2.9 halves a rotary block's acceleration for the parabolic blend
    # with its neighbours (and plans it to stop at its end anyway); stopping exactly it turns
    # at the axes' full acceleration: faster, on the controller as on the model.
    blended, exact = (H + LCNC_PROGRAMS[k] + END for k in ("turns-g64", "turns-g61"))
    t_b, t_e = lcnc(blended, start=None).time_s, lcnc(exact, start=None).time_s
    assert t_e < 0.95 * t_b
    assert predict_time(exact, start=None).time_s < 0.95 * predict_time(blended, start=None).time_s


_WAVE = "G64 P0.01\n" + "\n".join(
    "G1 X%.4f Y%.4f Z%.4f F%d" % (0.5 * i, 5 * np.sin(i / 7), np.cos(i / 5), 600 + 40 * (i % 9))
    for i in range(1, 301)) + "\n"


@pytest.mark.parametrize("program, cycles", [(_ROT_ROWS, 6434), ("G64\n" + SQUARE, 4001),
                                             (_WAVE, 17190)])
def test_the_cycle_count_is_that_of_blend_speeds_taken_every_cycle(program, cycles):
    """The queue's run takes the blend speeds of its head into the next segment once per head
    (they depend on neither's progress): the cycles are those of 7636eeb, which took them every
    cycle, on blended rotary rows, a blended square and a wave of changing feeds with a
    path tolerance."""
    got = predict_time(H + program + END, start=None)
    assert got.cycles == cycles
    assert sum(got.line_time_s.values()) == pytest.approx(got.time_s - WINDOW, abs=1e-9)
