"""The command line reads its defaults from the config dataclasses (one source for each)."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from ofdpath import cli
from ofdpath.commands.plan import config_from_args
from ofdpath.config import PlanConfig, ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.surface.intake import INTAKE_OPTIONS, load_mesh

#: `plan` option (argparse dest) -> (config, field); a ``no_`` flag is the negated field.
PLAN_FIELDS = {
    "scallop": (ToolConfig, "scallop_mm"),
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
    "hold_tol": (PlanConfig, "hold_tol_deg"),
    "lead": (PlanConfig, "lead_deg"), "tilt": (PlanConfig, "tilt_deg"),
    "no_collision_check": (PlanConfig, "collision_check"), "origin": (PlanConfig, "origin"),
    "feed_mode": (PlanConfig, "feed_mode"), "no_verify": (PlanConfig, "verify"),
    "verify_samples": (PlanConfig, "verify_samples"), "seed": (PlanConfig, "seed"),
}
#: The cutter's options: unset (None) they mean the config's ball (``--tool`` spells the
#: shape, radius and corner; ``--tool-radius`` the ball's radius; ``--tool-lead`` the range).
TOOL_DESTS = {"tool", "tool_radius", "tool_lead"}
#: Options of `plan` that are not planning settings (where and how to write).
from ofdpath.commands.plan import SELECTION_OPTIONS  # noqa: E402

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
    # The faces to finish are plan's alone, no planning setting, and none is selected unless asked.
    selection = set(SELECTION_OPTIONS) if command == "plan" else set()
    assert all(actions[d].default is None for d in selection | TOOL_DESTS)
    assert set(actions) - OUTPUT_DESTS - intake - selection - TOOL_DESTS \
        - {"meshes", "jobs", "scheduler", "resume"} == set(PLAN_FIELDS)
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


# --------------------------------------------------------------------------- --config FILE.toml


def _from_config(tmp_path, text: str, argv=("plan", "part.stl")):
    """The PlanConfig and namespace `plan` builds with ``--config`` holding ``text``."""
    path = tmp_path / "c.toml"
    path.write_text(text)
    argv = [*argv, "--config", str(path)]
    parser = cli.build_parser()
    cli.apply_config_file(parser, argv, str(path))
    args = parser.parse_args(argv)
    return args


def test_config_values_are_taken_when_well_typed(tmp_path):
    args = _from_config(tmp_path, 'no-verify = true\ntool-radius = 1\nfield-size = 64\n'
                                  'strategy = "zigzag"\n[tool]\nside = "-z"\n')
    cfg = config_from_args(args)
    assert cfg.verify is False and cfg.tool.radius_mm == 1.0 and cfg.field_size == 64
    assert isinstance(args.tool_radius, float) and cfg.strategy == "zigzag"
    assert args.tool_side == "-z"
    args = _from_config(tmp_path, "no-verify = false\n")
    assert config_from_args(args).verify is True
    # The command line overrides the file.
    args = _from_config(tmp_path, "tool-radius = 1.5\n", argv=("plan", "p.stl", "--tool-radius", "3"))
    assert args.tool_radius == 3.0
    # An option of several values takes a list, or one value as on the command line.
    args = _from_config(tmp_path, 'strategies = ["zigzag", "contour"]\n', argv=("compare", "p.stl"))
    assert args.strategies == ["zigzag", "contour"]
    args = _from_config(tmp_path, 'strategies = "zigzag"\n', argv=("compare", "p.stl"))
    assert args.strategies == ["zigzag"]


@pytest.mark.parametrize("text, words", [
    ('no-verify = "false"\n', ["no-verify", "true or false", "'false'"]),
    ("no-verify = 0\n", ["no-verify", "true or false"]),
    ("tool-radius = true\n", ["tool-radius", "must be a number", "boolean"]),
    ('tool-radius = "2"\n', ["tool-radius", "must be a number", "string"]),
    ("field-size = 16.9\n", ["field-size", "must be an integer", "16.9"]),
    ("field-size = true\n", ["field-size", "must be an integer"]),
    ("strategy = 3\n", ["strategy", "must be a string"]),
    ('strategy = "nonesuch"\n', ["strategy", "must be one of"]),
    ("tool-radius = [1.0, 2.0]\n", ["tool-radius", "takes one value"]),
    ("machine = 1979-05-27\n", ["machine", "must be a string"]),
    ('mesh = "other.stl"\n', ["unknown option 'mesh'"]),
    ('bogus = 1\n', ["unknown option 'bogus'"]),
    ("tool-radius = \n", ["invalid TOML"]),
])
def test_config_values_are_checked_as_the_command_line_checks_them(tmp_path, capsys, text, words):
    path = tmp_path / "c.toml"
    path.write_text(text)
    assert cli.main(["plan", str(tmp_path / "part.stl"), "--config", str(path),
                     "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "c.toml" in err[0], err
    for w in words:
        assert w in err[0], (w, err[0])
    assert not (tmp_path / "out").exists()


def test_config_file_defects_are_one_line(tmp_path, capsys):
    import os

    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'strategy = "zigzag" # \xe9t\xe9\n')
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    one, two = tmp_path / "a.toml", tmp_path / "b.toml"
    one.write_text("tool-radius = 1.0\n")
    two.write_text("tool-radius = 3.0\n")
    for argv, words in (
            (["--config", str(latin)], ["latin.toml", "not a UTF-8"]),
            (["--config", str(fifo)], ["fifo.toml", "not a regular file"]),
            (["--config", str(tmp_path / "none.toml")], ["none.toml", "not found"]),
            (["--config", str(one), f"--config={two}"], ["--config", "2 times", "a.toml",
                                                         "b.toml"])):
        assert cli.main(["plan", str(tmp_path / "part.stl"), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        for w in words:
            assert w in err[0], (w, err[0])


@pytest.mark.parametrize("argv, want", [
    (["--tool", "bullnose:5:1"], ToolConfig(radius_mm=5, corner_radius_mm=1, shape="bullnose")),
    (["--tool", "flat:3", "--tool-lead", "2:10"],
     ToolConfig(radius_mm=3, shape="flat", lead_min_deg=2, lead_max_deg=10)),
    (["--tool", "ball:1.5"], ToolConfig(radius_mm=1.5)),
    (["--tool-radius", "1.5"], ToolConfig(radius_mm=1.5)),
])
def test_tool_options_build_the_cutter(argv, want):
    args = cli.build_parser().parse_args(["plan", "part.stl", *argv])
    assert config_from_args(args).tool == want


@pytest.mark.parametrize("argv, words", [
    (["--tool", "cone:3"], "unknown shape"),
    (["--tool", "bullnose:5"], "bullnose:R:RC"),
    (["--tool", "bullnose:2:2"], "smaller than the radius"),
    (["--tool", "flat:-3"], "positive"),
    (["--tool", "ball:2", "--tool-radius", "3"], "give one of them"),
    (["--tool", "flat:3", "--tool-lead", "x"], "--tool-lead"),
    (["--tool", "flat:3", "--tool-lead", "20:5"], "--tool-lead"),
    (["--tool", "bullnose:5:1", "--axis", "indexed"], "--axis fixed"),
    (["--tool", "flat:3", "--axis", "normal"], "--axis fixed"),
])
def test_bad_tools_are_one_line_exit_2(tmp_path, argv, words):
    from helpers import flat_strip, run_cli, write_mesh
    V, F, _ = flat_strip(10.0, 20.0)
    part = write_mesh(tmp_path / "strip.stl", V, F)
    rc, out, err = run_cli(["plan", str(part), "--out", str(tmp_path / "o"), *argv])
    assert rc == 2 and words in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_exit_codes_agree_in_help_and_readme(capsys):
    """`ofdpath --help` and the README's table list the same exit codes with the same words;
    0, 1 and 2 mean what the contract says."""
    import re
    from pathlib import Path

    assert cli.EXIT_CODES[0].startswith("done") and cli.EXIT_CODES[1].startswith("internal")
    assert cli.EXIT_CODES[2].startswith("bad input") and "verify" in cli.EXIT_CODES[3]
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    helped = dict(re.findall(r"^  (\d+) +(.+)$", out.split("exit codes:")[1], re.M))
    assert {int(k): v for k, v in helped.items()} == cli.EXIT_CODES
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    rows = dict(re.findall(r"^\| (\d+) \| (.+) \|$", readme, re.M))
    assert {int(k): v.replace("`", "") for k, v in rows.items()} == cli.EXIT_CODES
    from ofdpath.commands import verify
    assert verify.EXIT_FAIL == 3


def test_compare_takes_several_tools_from_the_line_or_a_config_the_line_replacing_it(tmp_path):
    args = cli.build_parser().parse_args(["compare", "part.stl", "--tool", "ball:2",
                                          "--tool", "bullnose:5:1"])
    assert args.tool == ["ball:2", "bullnose:5:1"]
    args = _from_config(tmp_path, 'tool = ["ball:2", "flat:3"]\n', ("compare", "part.stl"))
    assert args.tool == ["ball:2", "flat:3"]
    args = _from_config(tmp_path, 'tool = "flat:3"\n', ("compare", "part.stl"))
    assert args.tool == ["flat:3"]
    args = _from_config(tmp_path, 'tool = ["ball:2", "flat:3"]\n',
                        ("compare", "part.stl", "--tool", "bullnose:5:1"))
    assert args.tool == ["bullnose:5:1"]
    # plan takes one cutter.
    path = tmp_path / "c.toml"
    path.write_text('tool = ["ball:2", "flat:3"]\n')
    with pytest.raises(ConfigError, match="takes one value"):
        cli.apply_config_file(cli.build_parser(), ["plan", "part.stl"], str(path))
