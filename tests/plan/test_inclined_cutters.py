"""Flat and bull-nose end mills through the whole pipeline: every program meets the bars of
SPEC §5 in the simulation of its own cutter; the inclined bull-nose cuts the part in far
fewer passes than the ball of the same scallop height, its axis held over stretches and
turned between them in place, lifted clear of the part (LinuxCNC 2.9 plans every block that
turns a rotary axis to stop at its end); on a fixed axis it never turns one. (On this hilly
part the ball is still the faster on the machine: 55.6 s against the bull-nose's 88.3 s,
which was 184.4 s with the axis turned at every point; on the demo surface the bull-nose
takes 0.39 x the ball's time, see docs/experiments.md.)"""

from __future__ import annotations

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
