"""`ofdpath compare` on a small surface: files, keys, the improvement formula, bad input."""

import json

import numpy as np
import pytest

from ofdpath.cli import main
from ofdpath.commands.compare import ROW_KEYS, table_markdown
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
