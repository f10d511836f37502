"""The LinuxCNC harness (check/controller.py): its program rewriting, and the times it reads off
the real controller checked against motion whose time is known in closed form.

The runs need LinuxCNC (Debian's linuxcnc-uspace, which .ci/run installs); they skip, saying
why, where it is absent. Each costs 2-3 s of wall time.
"""

from __future__ import annotations

import os
from decimal import Decimal

import numpy as np
import pytest

from ofdpath.check import controller
from ofdpath.check.controller import (
    ControllerError,
    controller_time,
    linuxcnc_missing,
    program_start,
    scale_feeds,
)
from ofdpath.machine.gcode import read_program, write_program
from ofdpath.machine.machines import load_machine
from ofdpath.machine.timing import trapezoid_time

MACHINE = load_machine("haas-vf2tr")
CYCLE = 1e-3  # the servo period: the resolution of a measured time

needs_linuxcnc = pytest.mark.skipif(linuxcnc_missing() is not None,
                                    reason=str(linuxcnc_missing()))


def program(*body: str) -> str:
    return "\n".join(["G21 G90 G94 G17 G40 G49", "G64", *body, "M2", ""])


# --------------------------------------------------------------------------- rewriting


@pytest.mark.parametrize("k", [1, 10, 7, 0.5])
@pytest.mark.parametrize("inverse", [False, True])
def test_scale_feeds_multiplies_every_feed_word_exactly(k, inverse):
    src = write_program(
        np.array([[0, 0, 0, 0, 0], [1.5, 0, 0, 0, 2], [3, 1, 0, 5, 4], [3, 1, 2, 5, 4.0]]),
        np.array([7.0, 7.0, 3.3333, 11.0]), np.array([2, 0, 0, 2]), machine=MACHINE,
        safe_z_mm=10.0, feed_mode=("inverse-time" if inverse else "units-per-minute"))
    scaled = scale_feeds(src, k)
    a = read_program(src, machine=MACHINE)
    b = read_program(scaled, machine=MACHINE)
    np.testing.assert_array_equal(a.joints, b.joints)
    words = [w for ln in src.splitlines() for w in ln.split() if w.startswith("F")]
    new = [w for ln in scaled.splitlines() for w in ln.split() if w.startswith("F")]
    assert len(words) == len(new) > 0
    kd = Decimal(int(k)) if float(k).is_integer() else Decimal(repr(float(k)))
    for w0, w1 in zip(words, new):
        assert Decimal(w1[1:]) == Decimal(w0[1:]) * kd


def test_scale_feeds_leaves_comments_and_divides_dwells():
    out = scale_feeds("(F100 stays) G1 X1 F100 ; F5 too\nG4 P3\nG1 X2 f2.5\n", 10)
    assert out == "(F100 stays) G1 X1 F1000 ; F5 too\nG4 P0.3\nG1 X2 f25\n"


def test_program_start_is_the_point_before_the_first_descent():
    j = np.array([[5, 6, 1, 10, 20], [6, 6, 1, 10, 21], [7, 6, 1, 10, 22.0]])
    text = write_program(j, 5.0, np.array([2, 0, 0]), machine=MACHINE, safe_z_mm=30.0,
                         approach_mm=2.0)
    start = program_start(text, MACHINE)
    np.testing.assert_allclose(start, [5, 6, 30, 10, 20])
    assert program_start("G21 G90\nG1 X1 F10\nM2\n", MACHINE) is None


def test_missing_linuxcnc_is_a_one_line_controller_error(monkeypatch, tmp_path):
    monkeypatch.setattr(controller, "BIN", tmp_path)
    why = linuxcnc_missing()
    assert why is not None and "linuxcnc-uspace" in why and "\n" not in why
    with pytest.raises(ControllerError, match="not installed"):
        controller_time(program("G1 X1 F600"))


# --------------------------------------------------------------------------- the controller


def no_controller_left() -> bool:
    """No process of a finished measurement is alive: every process a run starts carries the
    run's directory in its environment, and the directory is gone once the run has ended
    (other measurements, of other tests or programs, may be running meanwhile)."""
    tag = (controller.MARKER + "=").encode()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as f:
                env = f.read().split(b"\0")
        except OSError:
            continue
        for var in env:
            if var.startswith(tag) and not os.path.isdir(var[len(tag):].decode()):
                return False
    return True


@needs_linuxcnc
def test_a_line_takes_the_trapezoid_time():
    # 100 mm at 10 mm/s, X's acceleration 5000 mm/s^2: 10 + 10/5000 s.
    r = controller_time(program("G1 X100 F600"), MACHINE)
    want = float(trapezoid_time(100.0, 10.0, MACHINE.amax[0]))
    assert abs(r.time_s - want) <= 8 * CYCLE, (r.time_s, want)
    assert r.cycles * r.servo_period_s == pytest.approx(r.time_s)
    assert sum(r.line_time_s.values()) == pytest.approx(r.time_s, abs=2 * CYCLE)
    assert no_controller_left()


@needs_linuxcnc
def test_a_rotary_move_and_an_inverse_time_block():
    # C 90 deg at 3000 deg/min (50 deg/s), 1000 deg/s^2; then a G93 block: F120 is 1/120 min,
    # 0.5 s, on 10 mm (20 mm/s).
    r = controller_time(program("G1 C90 F3000", "G93 G1 X10 F120", "G94"), MACHINE)
    want = (float(trapezoid_time(90.0, 50.0, MACHINE.amax[4]))
            + float(trapezoid_time(10.0, 20.0, MACHINE.amax[0])))
    # The two blocks blend parabolically, so the total is at most the sum of the two stops.
    assert want - 0.06 <= r.time_s <= want + 8 * CYCLE, (r.time_s, want)


@needs_linuxcnc
def test_exact_stop_square_is_slower_than_the_blended_one():
    square = ["G1 X20 F3000", "G1 Y20", "G1 X0", "G1 Y0"]
    stop = controller_time(program("G61", *square), MACHINE)
    blend = controller_time(program("G64", *square), MACHINE)
    one_side = float(trapezoid_time(20.0, 50.0, MACHINE.amax[0]))
    assert abs(stop.time_s - 4 * one_side) <= 16 * CYCLE, (stop.time_s, 4 * one_side)
    assert blend.time_s < stop.time_s - 0.01


@needs_linuxcnc
@pytest.mark.slow
def test_running_ten_times_faster_changes_no_cycle():
    text = program("G1 X10 Y5 F1200", "G1 X12 C30", "G1 Y9 A5 F900", "G1 X0 Y0 A0 C0")
    fast = controller_time(text, MACHINE, speedup=10)
    real = controller_time(text, MACHINE, speedup=1)
    assert abs(fast.cycles - real.cycles) <= 2, (fast.cycles, real.cycles)


@needs_linuxcnc
def test_a_program_the_controller_rejects_is_a_controller_error():
    with pytest.raises(ControllerError, match="LinuxCNC"):
        controller_time(program("G1 X10"), MACHINE)   # refused by our reader first
    with pytest.raises(ControllerError, match="tool 99 not found"):   # by LinuxCNC's task
        controller_time(program("G1 X10 F600", "T99 M6", "G1 X20"), MACHINE)
    assert no_controller_left()


@needs_linuxcnc
def test_processes_a_killed_measurement_left_are_stopped_by_the_next(tmp_path):
    """A measurement whose owner is killed (SIGKILL: nothing of it runs any more) leaves the
    controller's daemons holding LinuxCNC's shared memory; the next measurement stops them
    and runs."""
    import subprocess
    import sys
    import time

    code = ("import sys; from ofdpath.check.controller import controller_time; "
            "controller_time(sys.argv[1])")
    long = program("G1 X2000 F600")   # 200 s: killed long before its end
    p = subprocess.Popen([sys.executable, "-c", code, long])
    try:
        deadline = time.monotonic() + 60
        while not controller.linuxcnc_in_use() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert controller.linuxcnc_in_use(), "the first measurement did not start"
        time.sleep(1.0)
    finally:
        p.kill()
        p.wait()
    r = controller_time(program("G1 X100 F600"), MACHINE)
    assert abs(r.time_s - 10.002) <= 8 * CYCLE
    assert no_controller_left() and not controller.linuxcnc_in_use()
