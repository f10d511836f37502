"""The command line reads its defaults from the config dataclasses (one source for each)."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from ofdpath import cli
from ofdpath.commands.plan import config_from_args
from ofdpath.config import PlanConfig, ToolConfig
from ofdpath.surface.intake import INTAKE_OPTIONS, load_mesh

#: `plan` option (argparse dest) -> (config, field); a ``no_`` flag is the negated field.
PLAN_FIELDS = {
    "tool_radius": (ToolConfig, "radius_mm"), "scallop": (ToolConfig, "scallop_mm"),
    "feed": (ToolConfig, "feed_mm_s"), "shank_diameter": (ToolConfig, "shank_diameter_mm"),
    "shank_length": (ToolConfig, "shank_length_mm"),
    "holder_diameter": (ToolConfig, "holder_diameter_mm"),
    "holder_length": (ToolConfig, "holder_length_mm"), "machine": (PlanConfig, "machine"),
    "strategy": (PlanConfig, "strategy"), "angle": (PlanConfig, "angle_deg"),
    "flatten": (PlanConfig, "flatten"), "ofd": (PlanConfig, "ofd"),
    "field_size": (PlanConfig, "field_size"), "chord_tol": (PlanConfig, "chord_tol_mm"),
    "max_step": (PlanConfig, "max_step_mm"), "axis": (PlanConfig, "axis"),
    "max_tilt": (PlanConfig, "max_tilt_deg"), "min_lead": (PlanConfig, "min_lead_deg"),
    "axis_tol": (PlanConfig, "axis_tol_deg"), "kin_tol": (PlanConfig, "kin_tol_mm"),
    "lead": (PlanConfig, "lead_deg"), "tilt": (PlanConfig, "tilt_deg"),
    "no_collision_check": (PlanConfig, "collision_check"), "origin": (PlanConfig, "origin"),
    "feed_mode": (PlanConfig, "feed_mode"), "no_verify": (PlanConfig, "verify"),
    "verify_samples": (PlanConfig, "verify_samples"), "seed": (PlanConfig, "seed"),
}
#: Options of `plan` that are not planning settings (where and how to write).
OUTPUT_DESTS = {"help", "mesh", "out", "json", "save_field", "quiet", "config"}


def _subparser(name: str) -> argparse.ArgumentParser:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _config_default(cls, name: str):
    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


@pytest.mark.parametrize("command", ["plan", "demo", "batch"])
def test_every_plan_option_defaults_to_the_config(command):
    actions = {a.dest: a for a in _subparser(command)._actions}
    intake = set(INTAKE_OPTIONS.values())
    assert set(actions) - OUTPUT_DESTS - intake - {"meshes", "jobs"} == set(PLAN_FIELDS)
    for dest, (cls, name) in PLAN_FIELDS.items():
        want = _config_default(cls, name)
        if dest.startswith("no_"):
            want = not want
        assert actions[dest].default == want, dest
    for kw, dest in INTAKE_OPTIONS.items():
        assert actions[dest].default == load_mesh.__kwdefaults__[kw], dest


@pytest.mark.parametrize("argv", [["plan", "part.stl"], ["demo"], ["batch", "part.stl"]])
def test_unset_options_build_the_default_config(argv):
    args = cli.build_parser().parse_args(argv)
    assert config_from_args(args) == PlanConfig()


def test_help_names_each_default(capsys):
    with pytest.raises(SystemExit):
        cli.main(["plan", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for phrase in ["ball radius r in mm (default: 2)", "in mm/s (default: 35)",
                   "(default: haas-vf2tr)", "(default: min-rotation)",
                   "cut simulation (default: 200000)", "table: bounding-box bottom centre at the "
                   "pivot (default); as-is: file origin"]:
        assert phrase in text, phrase
