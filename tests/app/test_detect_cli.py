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
    # the calibrated answer
    assert out["confidence"] == out["probabilities"]["shear"] > 0.99
    assert sum(out["probabilities"].values()) == pytest.approx(1.0)
    assert out["runner_up"] in out["probabilities"] and out["runner_up"] != "shear"
    assert out["score"] >= out["threshold"] > 0
    # Table 2/4 style: four sample points, the paper's distance to every template
    pts = out["sample_points"]
    assert len(pts) == 4 and all(set(out["distances"]) <= set(p) for p in pts)
    assert max(p["shear"] for p in pts) < 0.15 < min(p["curl"] for p in pts)


def test_noise_json_is_none_without_confidence(tmp_path, capsys):
    vx, vy, m = synthetic_field("noise", 24, rng=1, mask="disk")
    p = save_field(tmp_path / "noise.npz", vx, vy, m)
    assert main(["detect", str(p), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["pattern"] == "none" and out["confidence"] is None
    assert out["score"] < out["threshold"] or out["explained"] < 0.5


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
    assert "pattern: shear" in out and "alpha" in out and "confidence" in out
    assert "Table 2/4" in out
    assert len([ln for ln in out.splitlines() if ln.startswith("  (") and "row" not in ln]) == 4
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
    assert res["size"] == [40, 40] and res["noise"]["samples"] == 8
    assert 0.0 <= res["noise"]["false_pos_pct"] <= 100.0
    assert set(res["sample_points"]["points"]) == set(rows)
    assert main(["detect-bench", "--samples", "1", "--sigma", "0.3", "--size", "32"]) == 0
    out = capsys.readouterr().out
    assert "paper" in out and "shear" in out and "pure noise" in out
    assert main(["detect-bench", "--samples", "0"]) == 2


def test_detect_bench_size_range_and_both_tables(capsys):
    assert main(["detect-bench", "--samples", "2", "--sigma", "0.8", "--size", "16", "24",
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["size"] == [16, 24] and len(res["tables"]) == 1
    assert main(["detect-bench", "--samples", "1", "--sigma", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "96-200 cells across" in out and "16-24 cells across" in out
    assert out.count("pure noise") == 2


@pytest.mark.parametrize("opt", [["--size", "16", "20", "24"], ["--size", "24", "16"], ["--size", "16", "1025"],
                                 ["--size", "8"]])
def test_detect_bench_bad_size_exits_2(capsys, opt):
    assert main(["detect-bench", "--samples", "1", *opt]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--size" in err
