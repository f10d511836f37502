"""`ofdpath detect` and `ofdpath detect-bench` command lines."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ofdpath.cli import main
from ofdpath.field.fieldfile import save_field
from ofdpath.field.moments import synthetic_field


@pytest.fixture()
def shear_file(tmp_path):
    vx, vy, m = synthetic_field("shear", 64, alpha_deg=30.0, sigma=0.2, rng=0, mask="disk")
    return save_field(tmp_path / "shear.npz", vx, vy, m)


def test_json_has_the_spec_keys(shear_file, capsys):
    assert main(["detect", str(shear_file), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"pattern", "alpha_deg", "distances"} <= set(out)
    assert set(out["distances"]) == {"curl", "star", "spiral", "shear"}
    assert all(isinstance(v, float) for v in out["distances"].values())
    assert out["pattern"] == "shear"
    assert abs(out["alpha_deg"] - 30.0) < 2.0


def test_curl_json_gives_centre_and_null_alpha(tmp_path, capsys):
    vx, vy, m = synthetic_field("curl", 64, centre=(28.0, 35.0), sigma=0.1, rng=2)
    p = save_field(tmp_path / "curl.npz", vx, vy, m)
    assert main(["detect", str(p), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["pattern"] == "curl" and out["alpha_deg"] is None
    assert abs(out["centre_xy"][0] - 28.0) < 1 and abs(out["centre_xy"][1] - 35.0) < 1


def test_human_summary_and_map(shear_file, tmp_path, capsys):
    png = tmp_path / "maps" / "map.png"
    assert main(["detect", str(shear_file), "--map", str(png), "--zeta", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "pattern: shear" in out and "alpha" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [q for q in png.parent.iterdir() if q.name.startswith(".")]


def _bad(tmp_path, case):
    a = np.ones((8, 8))
    p = tmp_path / "bad.npz"
    if case == "missing":
        return tmp_path / "nothing.npz"
    if case == "not_npz":
        p.write_bytes(b"\x00\x01garbage")
    elif case == "no_vx":
        np.savez(p, vy=a)
    elif case == "shapes":
        np.savez(p, vx=a, vy=np.ones((7, 8)))
    elif case == "not_2d":
        np.savez(p, vx=np.ones((2, 8, 8)), vy=np.ones((2, 8, 8)))
    elif case == "inf":
        b = a.copy()
        b[1, 1] = np.inf
        np.savez(p, vx=b, vy=a)
    elif case == "empty_mask":
        np.savez(p, vx=a, vy=a, mask=np.zeros((8, 8), bool))
    elif case == "all_zero":
        np.savez(p, vx=0 * a, vy=0 * a)
    return p


@pytest.mark.parametrize("case", ["missing", "not_npz", "no_vx", "shapes", "not_2d", "inf",
                                  "empty_mask", "all_zero"])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, case):
    p = _bad(tmp_path, case)
    assert main(["detect", str(p), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err


@pytest.mark.parametrize("opt", [["--zeta", "0"], ["--zeta", "nan"], ["--window-frac", "1.5"],
                                 ["--window-frac", "0"], ["--map", "x.jpg"]])
def test_bad_options_exit_2(shear_file, capsys, opt):
    assert main(["detect", str(shear_file), *opt]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and opt[0] in err


def test_detect_bench_runs_and_reports_paper_rates(capsys):
    assert main(["detect-bench", "--samples", "2", "--sigma", "0.2", "--size", "40",
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    rows = {r["pattern"]: r for r in res["rows"]}
    assert set(rows) == {"star", "curl", "spiral", "shear"}
    assert rows["curl"]["paper_pct"] == 100 and rows["shear"]["paper_pct"] == 98
    assert all(r["rate_pct"] == 100.0 for r in rows.values())
    assert set(res["sample_points"]["points"]) == set(rows)
    assert main(["detect-bench", "--samples", "1", "--sigma", "0.3", "--size", "32"]) == 0
    out = capsys.readouterr().out
    assert "paper" in out and "shear" in out
    assert main(["detect-bench", "--samples", "0"]) == 2
