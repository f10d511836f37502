"""Flat and bull-nose end mills through the whole pipeline: every program meets the bars of
SPEC §5 in the simulation of its own cutter; the inclined bull-nose cuts the part in far
fewer passes than the ball of the same scallop height, its axis held over stretches and
turned between them in place, lifted clear of the part (LinuxCNC 2.9 plans every block that
turns a rotary axis to stop at its end); on a fixed axis it never turns one. (On this hilly
part the ball is still the faster on the machine: 55.6 s against the bull-nose's 88.3 s,
which was 184.4 s with the axis turned at every point; on the demo surface the bull-nose
takes 0.39 x the ball's time, see docs/experiments.md.)"""

from __future__ import annotations

import re

import numpy as np
import pytest

from ofdpath.config import PlanConfig, ToolConfig
from ofdpath.plan.planner import plan
from ofdpath.plan.realise import TURN_LIFT_MM
from ofdpath.surface.builtin import height_field
from ofdpath.surface.intake import from_arrays


def _part():
    V, F = height_field(lambda x, y: 3.0 * np.sin(x / 11.0) * np.cos(y / 13.0) + 0.01 * x * y / 10,
                        (-20, 20), (-20, 20), 81, 81)
    return from_arrays(V, F, name="wave")


def _bars(res):
    v = res.program.verify
    assert v.judged_samples > 10000
    assert v.scallop_ok_fraction >= 0.995, (v.scallop_ok_fraction, v.max_scallop_mm)
    assert v.max_gouge_mm <= 0.01
    assert v.rapid_contacts == 0 and v.a_limit_violations == 0


@pytest.mark.slow
def test_bullnose_and_flat_programs_meet_the_bars_and_the_bullnose_beats_the_ball():
    mesh = _part()
    common = dict(verify_samples=30000, strategy="zigzag")
    ball = plan(mesh, PlanConfig(tool=ToolConfig(radius_mm=2.0, scallop_mm=0.05), **common))
    bull = plan(mesh, PlanConfig(tool=ToolConfig(radius_mm=4.0, corner_radius_mm=1.0,
                                                 shape="bullnose", scallop_mm=0.05), **common))
    flat = plan(mesh, PlanConfig(tool=ToolConfig(radius_mm=3.0, shape="flat", scallop_mm=0.05),
                                 **common))
    for res in (ball, bull, flat):
        _bars(res)
    # The program states its cutter, and its axis leans in the feed direction.
    assert "tool bullnose:4:1" in bull.program.gcode.splitlines()[2]
    assert bull.program.axes.mode == "inclined"
    assert bull.program.toolpath.n_tracks < 0.6 * ball.program.toolpath.n_tracks
    # The held axis turns in few blocks, each lifted clear of the contact at both ends.
    pb = bull.program
    fed = pb.link[1:] != 2
    turns = 1 + np.flatnonzero(fed & np.any(np.abs(np.diff(pb.joints[:, 3:], axis=0)) > 1e-9, axis=1))
    assert 0 < len(turns) < 0.1 * fed.sum()
    assert (pb.lift_mm[turns] >= TURN_LIFT_MM - 1e-9).all()
    assert (pb.lift_mm[turns - 1] >= TURN_LIFT_MM - 1e-9).all()
    # Each lift and turn is planned to stop exactly at the axes' full acceleration (G61),
    # the blending (the header's G64 P) restored right after the turn.
    lines = pb.gcode.splitlines()
    blend = next(ln for ln in lines if ln.startswith("G64"))     # the header's
    at = [k for k, ln in enumerate(lines) if ln == "G61"]
    assert 0 < len(at) <= len(turns)
    for k in at:
        assert re.fullmatch(r"G1 Z-?[\d.]+ F[\d.]+", lines[k + 1]), lines[k + 1]
        assert lines[k + 2].startswith("G93 G1") and (" A" in lines[k + 2] or " C" in lines[k + 2])
        assert lines[k + 3] == blend

    # plan.json says how far the inclined cutters leaned along their paths (the lead of the
    # axis to the surface in the feed direction); the ball's tool axis summary is as before.
    assert set(ball.summary()["tool_axis"]) == set(ball.program.axes.summary())
    for res in (bull, flat):
        ax = res.summary()["tool_axis"]
        lead, tilt = ax["lead_deg"], ax["tilt_deg"]
        assert 0.0 <= lead["min"] <= lead["median"] <= lead["max"] <= 30.0 + 1.0
        assert lead["median"] >= 3.0                      # --tool-lead's least, 3 deg
        assert tilt["min"] <= tilt["median"] <= tilt["max"]
        lead_deg, _ = res.program.lead_tilt_deg()
        assert lead["max"] == pytest.approx(np.nanmax(lead_deg), abs=1e-3)


@pytest.mark.slow
def test_bullnose_on_a_fixed_axis_meets_the_bars_without_turning_a_rotary_axis():
    mesh = _part()
    res = plan(mesh, PlanConfig(tool=ToolConfig(radius_mm=4.0, corner_radius_mm=1.0,
                                                shape="bullnose", scallop_mm=0.05),
                                axis="fixed", verify_samples=30000))
    _bars(res)
    p = res.program
    assert p.axes.mode == "fixed" and res.analysis.tool_axis == (0.0, 0.0, 1.0)
    # The strips were planned for the vertical axis: no rotary motion anywhere.
    assert np.ptp(p.joints[:, 3]) < 1e-9 and np.ptp(p.joints[:, 4]) < 1e-9


@pytest.mark.parametrize("length", [0.3, 0.45])
def test_short_fed_moves_are_probed_between_their_ends(length):
    """The joint-linear motion between two clear positions of a flat end mill crossing a
    spike narrower than the move: realise's motion check (realise.clear_motion) probes every
    move at least at its middle and every MOTION_PROBE_MM, and makes a lifted program point
    where the cutter would cut in, however short the move (a 0.49 mm move of a bullnose:5:1
    on nefertiti's face once dipped 0.010 mm unprobed, past the gouge bar)."""
    from ofdpath.check.verify import subdivide_moves
    from ofdpath.machine.dropcutter import axial_lift
    from ofdpath.machine.ik import machine_coords
    from ofdpath.machine.machines import load_machine
    from ofdpath.machine.refine import Refined
    from ofdpath.plan.realise import MOTION_LIFT_MM, clear_motion

    machine = load_machine("haas-vf2tr")
    tool = ToolConfig(shape="flat", radius_mm=0.1, scallop_mm=0.01)
    # A plane at z = 0 with a spike 0.05 mm high at the origin.
    V = np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0],
                  [-0.02, -0.02, 0], [0.02, -0.02, 0], [0.0, 0.03, 0], [0.0, 0.0, 0.05]], float)
    F = np.array([[0, 1, 4], [1, 5, 4], [1, 2, 5], [2, 6, 5], [2, 3, 6], [3, 4, 6], [3, 0, 4],
                  [4, 5, 7], [5, 6, 7], [6, 4, 7]], np.int64)
    mesh = from_arrays(V, F, name="spike")
    tip = np.array([[-length / 2, 0.0, 0.04], [length / 2, 0.0, 0.04]])
    axis = np.array([[0.0, 0.0, 1.0]] * 2)
    assert (axial_lift(tool, V, F, tip, axis) <= 0).all()          # both ends clear
    J = np.zeros((2, 5))
    J[:, :3] = machine_coords(machine, tip, J)
    _, Js = subdivide_moves(machine, J[:1], J[1:], radius_mm=0.1, tol_mm=0.002,
                            max_piece_mm=10.0, min_steps=2)
    assert len(Js) == 3                                             # the middle, at least
    ref = Refined(joints=J, index=np.arange(2), frac=np.ones(2), max_dev_mm=0.0, rounds=0)
    out = clear_motion(tool, mesh, machine, ref, np.array([2, 0], np.int8), reach_mm=5.0)
    assert len(out.joints) > 2
    from ofdpath.machine.ik import fk
    t, a = fk(machine, out.joints)
    assert t[1:-1, 2].max() >= 0.05 - MOTION_LIFT_MM                # lifted over the spike
    # The motion between the program points no longer cuts in beyond the threshold.
    move, Jd = subdivide_moves(machine, out.joints[:-1], out.joints[1:], radius_mm=0.1,
                               tol_mm=0.002, max_piece_mm=0.01)
    td, ad = fk(machine, Jd)
    assert axial_lift(tool, V, F, td, ad).max() <= 0.0105


def test_a_held_axis_turns_the_way_the_controller_runs_faster():
    """realise plans both ways to turn a bull-nose's held axis between stretches (in place,
    along the move) up to the controller's time, and probes the motion (clear_motion) of the
    faster only: the program kept is, to the byte, the faster of the two each planned with
    its motion probes, and its verdict is the simulation's (realise.verified)."""
    from ofdpath.plan.realise import realise, verified
    from ofdpath.plan.stages import StageTimer

    tool = ToolConfig(radius_mm=4.0, corner_radius_mm=1.0, shape="bullnose", scallop_mm=0.05)
    res = plan(_part(), PlanConfig(tool=tool, strategy="zigzag", verify=False))
    a, p, stage = res.analysis, res.program, StageTimer()

    def again(**kw):
        return realise(a, p.toolpath, p.strategy, p.alpha_deg, stage, verify=False, **kw)

    along, in_place = again(turn_in_place=False), again(turn_in_place=True)
    # The two ways give different programs (else the choice would test nothing).
    assert along.gcode != in_place.gcode and along.time_s != in_place.time_s
    faster = min((along, in_place), key=lambda q: q.time_s)
    kept = again()
    assert kept.gcode == faster.gcode == p.gcode and kept.time_s == faster.time_s
    assert kept.verify is None
    checked = verified(a, kept, stage)
    assert checked.gcode == kept.gcode and checked.verify is not None
    assert checked.verify.judged_samples > 1000
    assert checked.verify.max_gouge_mm <= 0.01 and checked.verify.rapid_contacts == 0
