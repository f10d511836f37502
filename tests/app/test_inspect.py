"""`ofdpath inspect`: the SPEC §3 JSON, the text summary, the PNG, and bad input (exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ofdpath import cli

from ofdpath.surface import builtin as surfaces
from ofdpath.surface.intake import Mesh
from ofdpath.surface.read import write_stl

KEYS = ["vertices", "faces", "boundary_loops", "components", "manifold", "bbox_mm", "area_mm2",
        "curvature", "flatten"]


def _bowl_stl(path, n=25):
    V, F = surfaces.height_field(lambda x, y: 0.01 * (x ** 2 + y ** 2), (-20, 20), (-20, 20), n, n)
    write_stl(Mesh(V, F), path)
    return V, F


def test_json_on_a_bowl(tmp_path, capsys):
    p = tmp_path / "bowl.stl"
    V, F = _bowl_stl(p)
    assert cli.main(["inspect", str(p), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert list(rep) == KEYS
    assert rep["vertices"] == len(V) and rep["faces"] == len(F)
    assert rep["boundary_loops"] == 1 and rep["components"] == 1 and rep["manifold"] is True
    assert np.allclose(rep["bbox_mm"], [40, 40, 8], atol=1e-4)
    # z = 0.01 r²: a bowl seen from above, curvature 2 * 0.01 at the bottom, positive.
    assert rep["curvature"]["k2_p50"] > 0
    assert 0.005 < rep["curvature"]["k1_p50"] < 0.025
    assert rep["flatten"]["flipped"] == 0


def test_options_reach_intake(tmp_path, capsys):
    p = tmp_path / "bowl.stl"
    _bowl_stl(p, 9)
    assert cli.main(["inspect", str(p), "--json", "--units", "inch"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert np.isclose(rep["bbox_mm"][0], 40 * 25.4)
    assert cli.main(["inspect", str(p), "--json", "--fit", "100"]) == 0
    assert np.isclose(max(json.loads(capsys.readouterr().out)["bbox_mm"]), 100)


@pytest.mark.slow
def test_text_summary_and_png(shared_data, tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["inspect", str(shared_data / "beetle.off"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("beetle.off: 19887 vertices, 38656 faces")
    assert "boundary loops: 11" in text and "10 holes" in text
    assert "split 2 weld-made pinch vertices" in text
    png = out / "inspect.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [f.name for f in tmp_path.iterdir()] == ["run"]   # no staging directory left


@pytest.mark.parametrize("name, words", [
    ("bunny.off", "closed surface"),
    ("t6.obj", "closed surface"),
    ("truck.obj", "54 edges shared by more than 2 faces"),
])
def test_refused_files_exit_2(shared_data, tmp_path, capsys, name, words):
    out = tmp_path / "out"
    assert cli.main(["inspect", str(shared_data / name), "--out", str(out)]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and name in lines[0] and words in lines[0]
    assert cap.out == ""
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name, content", [
    ("empty.stl", b""),
    ("cut.stl", None),
    ("junk.off", b"OFF\n3 1\n0 0 0\n1 0 zz\n"),
    ("mesh.3ds", b"xx"),
])
def test_bad_input_exit_2_one_line(tmp_path, capsys, name, content):
    p = tmp_path / name
    if content is None:
        _bowl_stl(p, 5)
        p.write_bytes(p.read_bytes()[:-7])
    else:
        p.write_bytes(content)
    out = tmp_path / "out"
    assert cli.main(["inspect", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and name in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def test_console_script_subprocess(tmp_path):
    missing = tmp_path / "missing.stl"
    r = subprocess.run([sys.executable, "-m", "ofdpath", "inspect", str(missing)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["ofdpath: error: missing.stl: file not found"]
    assert r.stdout == ""
