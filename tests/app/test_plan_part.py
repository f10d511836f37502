"""`ofdpath plan` of the faces a user selects: bad selections are one line and exit 2 with
nothing written; a selection plans within the bars and never cuts the faces it leaves."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ofdpath.check.verify import verify_moves
from ofdpath.config import ToolConfig
from ofdpath.machine.gcode import read_program
from ofdpath.machine.machines import load_machine
from ofdpath.surface.builtin import sphere_cap
from ofdpath.surface.intake import Mesh, load_mesh, place_on_table
from tests.helpers import run_cli, write_mesh


def _cap(tmp_path):
    V, F = sphere_cap(radius=40.0, half_angle_deg=35.0, n_rings=24)
    return write_mesh(tmp_path / "cap.stl", V, F)


def _refused(tmp_path, src, *extra) -> str:
    out = tmp_path / "out"
    rc, _, err = run_cli(["plan", str(src), "--out", str(out), "--quiet", *extra])
    lines = err.strip().splitlines()
    assert rc == 2 and not out.exists(), (rc, err)
    assert len(lines) == 1, lines
    return lines[0]


def test_bad_selections_are_one_line_and_exit_2(tmp_path):
    src = _cap(tmp_path)
    n = len(load_mesh(src).F)
    faces = tmp_path / "faces.txt"
    faces.write_text(f"0\n1\n{n}\n")
    assert f"face index {n} out of range 0..{n - 1}" in _refused(tmp_path, src, "--faces", str(faces))
    far = tmp_path / "far.json"
    far.write_text(json.dumps([[500, 500], [510, 500], [510, 510]]))
    assert "contains no face" in _refused(tmp_path, src, "--boundary", str(far))
    bad = tmp_path / "bad.json"
    bad.write_text("[[0, 0], [1,")
    assert "not JSON" in _refused(tmp_path, src, "--boundary", str(bad))
    assert "leaves no face to finish" in _refused(tmp_path, src, "--fixture-z", "1000")
    assert "not an OBJ file" in _refused(tmp_path, src, "--group", "top")
    assert "cannot read" in _refused(tmp_path, src, "--faces", str(tmp_path / "missing.txt"))
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n")
    assert "no face index" in _refused(tmp_path, src, "--faces", str(empty))


@pytest.mark.slow
def test_a_selected_half_plans_and_leaves_the_other_half_uncut(tmp_path):
    src = _cap(tmp_path)
    part = place_on_table(load_mesh(src))
    c = part.V[part.F].mean(axis=1)
    half = np.flatnonzero(c[:, 0] < 0)
    # The STL's faces are the part's faces in the same order (intake keeps them).
    faces = tmp_path / "half.json"
    faces.write_text(json.dumps(half.tolist()))
    out = tmp_path / "out"
    rc, stdout, err = run_cli(["plan", str(src), "--faces", str(faces), "--out", str(out),
                               "--verify-samples", "30000", "--quiet"])
    assert rc == 0, err
    s = json.loads((out / "plan.json").read_text())
    assert s["part"]["selection"]["faces"] == len(half)
    assert len(s["part"]["setups"]) == 1 and s["part"]["unreached"]["faces"] == 0
    v = s["verify"]
    assert v["scallop_ok_fraction"] >= 0.995 and v["max_gouge_mm"] <= 0.01 and v["rapid_contacts"] == 0
    assert s["mesh"]["faces"] == len(half)
    # The other half: simulated against the program, no sample below its surface by 0.01 mm.
    machine = load_machine(s["params"]["machine"])
    moves = read_program((out / "toolpath.nc").read_text(), machine)
    rest = np.setdiff1d(np.arange(len(part.F)), half)
    other = Mesh(part.V, part.F[rest], part.path, {})
    res = verify_moves(other.V, other.F, other.vertex_normals, moves.joints, moves.rapid,
                       tool=ToolConfig(), machine=machine, samples=30000,
                       obstacle=(part.V, part.F))
    assert np.isfinite(res.residual).any()
    assert not (res.residual < -0.01).any()
    # ... while the program does reach past the seam: some samples of the other half within
    # a radius of it are cut to within h.
    assert (res.residual <= 0.1).any()
