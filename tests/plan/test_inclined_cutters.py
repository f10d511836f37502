"""Flat and bull-nose end mills through the whole pipeline: every program meets the bars of
SPEC §5 in the simulation of its own cutter, and the inclined bull-nose cuts the part in far
fewer passes and less eq 2.9 time than the ball of the same scallop height. (On this part the
controller's time is not less: the axis leans with the normal over every hill top, and
LinuxCNC blends the rotary-moving segments parabolically; see docs/experiments.md.)"""

from __future__ import annotations

import numpy as np
import pytest

from ofdpath.config import PlanConfig, ToolConfig
from ofdpath.plan.planner import plan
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
    assert bull.program.timing.time_s < 0.8 * ball.program.timing.time_s
    assert bull.program.toolpath.n_tracks < 0.5 * ball.program.toolpath.n_tracks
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
