"""The planner's candidates: one door from a strategy name to its tracks, and iso-planar's angle
weighed like zigzag's, by the quick estimate of each angle's program."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ofdpath.config import STRATEGIES, PlanConfig, ToolConfig
from ofdpath.paths.baselines import PLANAR_ANGLES_DEG
from ofdpath.paths.toolpath import Toolpath
from ofdpath.plan import prepare
from ofdpath.plan.candidates import make_tracks, planar_angle
from ofdpath.plan.realise import realise
from ofdpath.plan.stages import StageTimer
from ofdpath.surface.builtin import height_field
from ofdpath.surface.intake import from_arrays

TOOL = ToolConfig(radius_mm=2.0, scallop_mm=0.1, feed_mm_s=35.0)


@pytest.fixture(scope="module")
def ridge():
    # A ridge along y: the planes across it (90 deg) and along it (0 deg) cut it differently.
    V, F = height_field(lambda x, y: 4.0 * np.cos(x / 6.0), (-15.0, 15.0), (-10.0, 10.0), 31, 21)
    return prepare(from_arrays(V, F, name="ridge"), PlanConfig(tool=TOOL, verify=False),
                   also=("iso-u",))


@pytest.mark.parametrize("strategy", [s for s in STRATEGIES if s != "auto"])
def test_every_strategy_gives_tracks_through_one_door(ridge, strategy):
    angle = 0.0 if strategy in ("zigzag", "iso-planar") else None
    tp = make_tracks(ridge, strategy, angle)
    assert isinstance(tp, Toolpath) and tp.n_cc > 10 and tp.link[0] == 2
    assert np.all(np.diff(tp.track) >= 0)


def test_planar_angle_is_the_fastest_by_the_quick_estimate(ridge):
    stage = StageTimer()
    quick = {a: realise(ridge, make_tracks(ridge, "iso-planar", a), "iso-planar", a, stage,
                        verify=False, quick=True).timing.time_s for a in PLANAR_ANGLES_DEG}
    angle, tp = planar_angle(ridge, stage)
    assert quick[angle] == min(quick.values())
    assert np.allclose(tp.meta["plane_normal"][:2], [np.cos(np.radians(angle)),
                                                     np.sin(np.radians(angle))])
    assert "tracks" in stage.timings and "tool_axis" in stage.timings


def test_the_users_planar_angle_is_kept_without_weighing(ridge):
    cfg = dataclasses.replace(ridge.config, strategy="iso-planar", angle_deg=20.0)
    stage = StageTimer()
    angle, tp = planar_angle(dataclasses.replace(ridge, config=cfg), stage)
    assert angle == 20.0 and "tool_axis" not in stage.timings
