"""`ofdpath compare` on a small surface: files, keys, the improvement formula, bad input."""

import json

import numpy as np
import pytest

from ofdpath.cli import main
from ofdpath.commands.compare import ROW_KEYS, TOOL_ROW_KEYS, table_markdown
from ofdpath.plan.compare import improvement_pct
from ofdpath.surface.intake import from_arrays
from ofdpath.surface.read import write_stl
from ofdpath.surface.builtin import height_field

STRATS = ["iso-u", "iso-v", "iso-planar", "sfc", "offset"]


@pytest.fixture(scope="module")
def small_stl(tmp_path_factory):
    # A gently curved 16 x 16 mm patch, coarse, so that the whole comparison takes seconds.
    V, F = height_field(lambda x, y: 0.01 * (x - 8) ** 2 + 0.3 * np.sin(y / 4), (0.0, 16.0),
                        (0.0, 16.0), 17, 17)
    path = tmp_path_factory.mktemp("mesh") / "patch.stl"
    write_stl(from_arrays(V, F, name="patch"), path)
    return path


@pytest.fixture(scope="module")
def compared(small_stl, tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "out"
    rc = main(["compare", str(small_stl), "--out", str(out), "--verify-samples", "5000",
               "--quiet"])
    return rc, out


@pytest.mark.slow
def test_compare_writes_every_file(compared):
    rc, out = compared
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    expected = {f"{s}.nc" for s in ["auto"] + STRATS} | {"surface.stl", "compare.json",
                                                         "compare.md", "compare.png"}
    assert expected <= names
    for s in ["auto"] + STRATS:
        text = (out / f"{s}.nc").read_text()
        assert text.count("G1 ") > 10 and "M30" in text
    assert (out / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_compare_rows_and_improvement(compared):
    _, out = compared
    rows = json.loads((out / "compare.json").read_text())
    axis_rows = [f"auto-axis-{m}" for m in ("normal", "fixed", "indexed")]
    assert [r["strategy"] for r in rows] == ["auto"] + STRATS + axis_rows
    assert rows[0]["axis_mode"] == "min-rotation"
    assert [r["axis_mode"] for r in rows[-3:]] == ["normal", "fixed", "indexed"]
    # The axis rows cut auto's own tracks: same strategy, only the axis differs.
    assert {r["auto_strategy"] for r in rows[-3:]} == {rows[0]["auto_strategy"]}
    for r in rows:
        assert set(ROW_KEYS) <= set(r)
        assert r["n_cc"] > 0 and r["length_mm"] > 0 and r["time_s"] > 0
        assert 0.0 <= r["scallop_ok_fraction"] <= 1.0
        assert r["max_scallop_mm"] >= 0 and r["max_gouge_mm"] >= 0
    t_auto = rows[0]["time_s"]
    assert rows[0]["improvement_pct"] == 0.0
    for r in rows[1:]:
        want = 100.0 * (r["time_s"] - t_auto) / r["time_s"]
        # The formula on the times as written, rounded to 0.01 %.
        assert r["improvement_pct"] == pytest.approx(want, abs=0.0051)
    md = (out / "compare.md").read_text()
    table = [ln for ln in md.splitlines() if ln.startswith("|")]
    assert len(table) == len(rows) + 2
    for r in rows:
        assert f"| {r['strategy']}" in md
    # One lower bound for the surface; no row (auto included) beats it.
    floor = rows[0]["time_floor_s"]
    assert floor > 0 and all(r["time_floor_s"] == floor for r in rows)
    for r in rows:
        assert 0 < r["floor_ratio"] <= 1.0
        assert r["floor_ratio"] == pytest.approx(floor / r["time_s"], abs=1e-4)
    assert f"Lower bound of the cutting time on this surface: {floor:.1f} s" in md


def test_improvement_formula():
    assert improvement_pct(100.0, 20.0) == pytest.approx(80.0)
    assert improvement_pct(50.0, 60.0) == pytest.approx(-20.0)
    assert improvement_pct(0.0, 1.0) == 0.0


def test_table_markdown_dashes_missing_values():
    row = {"strategy": "iso-u", "n_cc": 3, "length_mm": 1.0, "time_s": 2.0, "time_accel_s": None,
           "max_scallop_mm": None, "scallop_ok_fraction": None, "max_gouge_mm": None,
           "improvement_pct": 5.0}
    md = table_markdown([row])
    assert "| iso-u | – | 3 | 1.0 | 2.0 | – | – | – | – | – | – | 5.0 |" in md


def test_table_markdown_names_the_unsettled_axis_rows_that_miss_a_bar():
    def row(name, ok, frac):
        return {"strategy": name, "n_cc": 3, "length_mm": 1.0, "time_s": 2.0,
                "max_scallop_mm": 0.1, "scallop_ok_fraction": frac, "max_gouge_mm": 0.002,
                "improvement_pct": 0.0, "ok": ok}

    md = table_markdown([row("auto", True, 0.997), row("auto-axis-fixed", False, 0.6067),
                         row("auto-axis-normal", True, 0.996)])
    assert "Missing a bar: auto-axis-fixed (60.67 % within h, gouge 0.002 mm)." in md
    assert "auto-axis-normal (" not in md
    md = table_markdown([row("auto", True, 0.997), row("auto-axis-normal", True, 0.996)])
    assert "Each meets both bars." in md
    assert "auto-axis" not in table_markdown([row("auto", True, 0.997)])


@pytest.mark.parametrize("argv", [
    ["--strategies", "iso-u", "bogus"],
    ["--tool-radius", "-1"],
    ["--verify-samples", "10"],
])
def test_bad_options_exit_2_and_write_nothing(small_stl, tmp_path, capsys, argv):
    out = tmp_path / "out"
    rc = main(["compare", str(small_stl), "--out", str(out), "--quiet"] + argv)
    assert rc == 2
    assert not out.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ofdpath: error:")


def test_missing_mesh_exits_2(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["compare", str(tmp_path / "nope.stl"), "--out", str(out), "--quiet"])
    assert rc == 2 and not out.exists()
    assert "nope.stl" in capsys.readouterr().err


# --------------------------------------------------------------------------- several --tool


@pytest.fixture(scope="module")
def compared_tools(small_stl, tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp-tools") / "out"
    rc = main(["compare", str(small_stl), "--out", str(out), "--verify-samples", "2000",
               "--quiet", "--tool", "ball:2", "--tool", "bullnose:4:1"])
    return rc, out


@pytest.mark.slow
def test_compare_of_cutters_gives_each_cutter_the_program_plan_gives_it(compared_tools,
                                                                         small_stl):
    from ofdpath.config import PlanConfig, ToolConfig
    from ofdpath.plan.planner import plan
    from ofdpath.surface.intake import load_mesh

    rc, out = compared_tools
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    assert {"ball-2.nc", "bullnose-4-1.nc", "surface.stl", "compare.json", "compare.md",
            "compare.png", "report.html", "lead_tilt_bullnose-4-1.png"} <= names
    assert "lead_tilt.png" not in names       # the page's own plan is the ball's
    assert not any(n.startswith(("auto", "iso-")) for n in names)   # no baselines
    rows = json.loads((out / "compare.json").read_text())
    assert [r["tool"] for r in rows] == ["ball:2", "bullnose:4:1"]
    ball, bull = rows
    assert ball["axis_mode"] == "min-rotation" and bull["axis_mode"] == "inclined"
    for r in rows:
        assert set(ROW_KEYS) <= set(r) and set(TOOL_ROW_KEYS) <= set(r)
        assert r["ok"] and r["scallop_ok_fraction"] >= 0.995 and r["max_gouge_mm"] <= 0.01
    assert ball["time_ratio"] == 1.0 and ball["improvement_pct"] == 0.0
    assert bull["time_ratio"] == pytest.approx(bull["time_s"] / ball["time_s"], abs=1e-4)
    assert bull["time_eq29_ratio"] == pytest.approx(bull["time_eq29_s"] / ball["time_eq29_s"],
                                                    abs=1e-4)
    assert bull["improvement_pct"] == pytest.approx(
        100.0 * (bull["time_s"] - ball["time_s"]) / bull["time_s"], abs=0.0051)
    # A ball's row has no lead; the bull-nose leans at least --tool-lead's least on most
    # of its path, and never past its most.
    assert ball["lead_min_deg"] is None and ball["lead_max_deg"] is None
    assert 0.0 <= bull["lead_min_deg"] <= bull["lead_median_deg"] <= bull["lead_max_deg"] <= 30.0
    assert bull["lead_median_deg"] >= 3.0
    # Each row's program is plan's for that cutter, as `plan --tool` makes it.
    tool = ToolConfig(radius_mm=4.0, corner_radius_mm=1.0, shape="bullnose")
    alone = plan(load_mesh(small_stl), PlanConfig(tool=tool, verify_samples=2000))
    assert (out / "bullnose-4-1.nc").read_text() == alone.program.gcode
    assert bull["strategy"] == alone.program.strategy
    assert bull["time_s"] == round(alone.program.time_s, 2)
    assert "ball r 2 mm" in (out / "ball-2.nc").read_text().splitlines()[2]
    md = (out / "compare.md").read_text()
    assert len([ln for ln in md.splitlines() if ln.startswith("|")]) == 2 + 2
    assert f"| bullnose:4:1 | {bull['strategy']}" in md and "| ball:2 |" in md
    assert f"bullnose:4:1 {bull['time_ratio']:.3f} (LinuxCNC model)" in md
    page = (out / "report.html").read_text()
    assert "Cutters compared" in page and "bullnose:4:1: lead and tilt along its path" in page


def test_tools_markdown_dashes_a_balls_lead_and_names_a_missed_bar():
    from ofdpath.commands.compare import tools_markdown

    def row(tool, t, ok, frac, lead=None):
        return {"tool": tool, "strategy": "zigzag", "angle_deg": 30.0, "axis_mode": "x",
                "time_s": t, "time_eq29_s": t / 2, "scallop_ok_fraction": frac,
                "max_gouge_mm": 0.002, "lead_min_deg": lead and lead[0],
                "lead_max_deg": lead and lead[1], "ok": ok, "time_ratio": t / 10.0,
                "time_eq29_ratio": t / 10.0, "time_floor_s": 1.0}

    md = tools_markdown([row("ball:2", 10.0, True, 0.997),
                         row("flat:3", 4.0, False, 0.98, (3.5, 12.25))])
    assert "| ball:2 | zigzag 30° | x | 10.0 | 5.0 | 99.70 | 0.0020 | – |" in md
    assert "| flat:3 | zigzag 30° | x | 4.0 | 2.0 | 98.00 | 0.0020 | 3.5–12.2 |" in md
    assert "flat:3 0.400 (LinuxCNC model), 0.400 (eq 2.9)" in md
    assert "Missing a bar after the repairs (the planner's notes say where): flat:3 (98.00 %" in md


@pytest.mark.parametrize("argv, words", [
    (["--tool", "ball:2", "--tool", "ball:2.0"], "given twice"),
    (["--tool", "ball:2", "--tool", "bullnose:5:1", "--tool-radius", "2"], "--tool-radius 2 with"),
    (["--tool", "ball:2", "--tool", "flat:3", "--strategies", "iso-u"], "--strategies with"),
    (["--tool", "ball:2", "--tool", "flat:3", "--axis-modes"], "--axis-modes with"),
    (["--tool", "ball:2", "--tool", "cone:3"], "unknown shape"),
    (["--tool", "ball:2", "--tool", "flat:0.05"], "--tool flat:0.05: --scallop"),
    (["--tool", "ball:2", "--tool", "bullnose:5:1", "--tool-lead", "20:5"], "--tool-lead"),
])
def test_bad_cutter_comparisons_exit_2_in_one_line_and_write_nothing(small_stl, tmp_path, argv,
                                                                     words):
    from helpers import run_cli

    out = tmp_path / "out"
    rc, _, err = run_cli(["compare", str(small_stl), "--out", str(out), "--quiet", *argv])
    assert rc == 2 and not out.exists()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ofdpath: error:") and words in lines[0], err
