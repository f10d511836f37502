"""realise's feed words: from the planned durations, never a zero feed."""

from __future__ import annotations

import numpy as np

from ofdpath.machine.gcode import read_program, write_program
from ofdpath.machine.machines import load_machine
from ofdpath.machine.timing import machining_time
from ofdpath.plan.realise import program_feeds

HAAS = load_machine("haas-vf2tr")


def test_a_turn_in_place_is_written_at_its_duration_not_at_a_zero_feed():
    # A cut, a turn of the table about the standing contact (the ball centre's tip moves in
    # machine coordinates, the contact does not), and a cut again.
    cc = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    joints = np.array([[0.0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0], [1.0, 0, 0, 0, 30.0],
                       [2.0, 0, 0, 0, 30.0]])
    link = np.array([2, 0, 0, 0])
    timing = machining_time(HAAS, cc, joints, 10.0, link, safe_z_mm=50.0)
    assert timing.feed_mm_s[1] == 0.0 and timing.segment_time_s[1] > 0   # eq 2.8: no travel
    feed, duration = program_feeds(timing, 10.0)
    assert (feed > 0).all()
    text = write_program(joints, feed, link, machine=HAAS, safe_z_mm=50.0, duration_s=duration)
    mv = read_program(text, HAAS)
    turn = np.flatnonzero(~mv.rapid)[2]
    assert mv.inverse_time[turn]
    np.testing.assert_allclose(60.0 / mv.f_word[turn], timing.segment_time_s[1], rtol=1e-4)


def test_every_rapid_of_a_program_keeps_the_clearance_from_the_whole_surface():
    """A wavy height field no other test plans (z = 3 sin(x/4) cos(y/5) on 40 x 40 mm): the
    verifier's own simulation of every rapid of the program (ball and shank, joint-linear,
    exact distances to every triangle) keeps RAPID_CLEARANCE_MM from the whole surface past
    the lift-off of a retract. Radial tracks: over a hundred retracts, traverses and approaches
    (bench/bench_rapid_clearance.py measures every strategy's verified program)."""
    from ofdpath.check.verify import rapid_clearance
    from ofdpath.config import PlanConfig
    from ofdpath.machine.cutter import RAPID_CLEARANCE_MM
    from ofdpath.plan import plan
    from ofdpath.surface.builtin import height_field
    from ofdpath.surface.intake import from_arrays

    V, F = height_field(lambda x, y: 3 * np.sin(x / 4) * np.cos(y / 5), (-20, 20), (-20, 20),
                        41, 41)
    res = plan(from_arrays(V, F, name="wavy"), PlanConfig(strategy="radial", verify=False))
    machine = res.analysis.machine
    moves = read_program(res.program.gcode, machine)
    clear = rapid_clearance(res.analysis.mesh, moves, tool=res.analysis.config.tool,
                            machine=machine, part=res.analysis.part)
    kinds = [(moves.rapid[i - 1], moves.rapid[i + 1]) for i in np.flatnonzero(moves.rapid[1:-1]) + 1]
    assert kinds.count((False, True)) >= 20 and kinds.count((True, False)) >= 20
    assert np.isnan(clear[~moves.rapid]).all() and np.isfinite(clear[moves.rapid]).all()
    assert clear[moves.rapid].min() >= RAPID_CLEARANCE_MM
