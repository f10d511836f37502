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
