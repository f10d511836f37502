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


def test_faces_no_setup_reaches_are_refused(tmp_path):
    """On a table that tilts only 30 deg, the sides of a box face beyond reach in both
    placements (upright and upside down): one line, exit 2."""
    import trimesh

    from importlib.resources import files

    box = trimesh.creation.box(extents=(20.0, 20.0, 10.0))
    src = tmp_path / "box.stl"
    box.export(src)
    part = load_mesh(src, closed=True)
    sides = np.flatnonzero(np.abs(part.face_normals[:, 2]) < 0.1)
    faces = tmp_path / "sides.json"
    faces.write_text(json.dumps(sides.tolist()))
    text = (files("ofdpath.machine") / "builtin" / "haas-vf2tr.toml").read_text()
    machine = tmp_path / "stiff.toml"
    machine.write_text(text.replace('name = "haas-vf2tr"', 'name = "stiff"')
                       .replace("tilt_limits_deg = [-120.0, 120.0]", "tilt_limits_deg = [-30.0, 30.0]"))
    msg = _refused(tmp_path, src, "--faces", str(faces), "--machine", str(machine))
    assert "no setup reaches the selected faces" in msg and "box.stl" in msg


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


@pytest.mark.slow
def test_a_closed_part_plans_in_two_setups_and_passes_over_the_whole_part(tmp_path):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3, radius=15.0)
    src = tmp_path / "ball.stl"
    s.export(src)
    out = tmp_path / "out"
    rc, stdout, err = run_cli(["plan", str(src), "--out", str(out), "--strategy", "spiral",
                               "--verify-samples", "30000", "--fixture-z", "1", "--quiet"])
    assert rc == 0, err
    plan = json.loads((out / "plan.json").read_text())
    part = plan["part"]
    assert [st["id"] for st in part["setups"]] == [1, 2]
    assert "180 deg about the part's X axis" in part["setups"][1]["placement"]
    v = part["verify"]
    assert v["passed"] and v["scallop_ok_fraction"] >= 0.995 and v["max_gouge_mm"] <= 0.01
    assert v["rapid_contacts"] == 0 and v["reachable_share"] == 1.0
    assert part["unreached"]["faces"] == 0 and part["selection"]["excluded_faces"] > 0
    machine = load_machine(plan["machine"])
    for st in part["setups"]:
        d = out / f"setup{st['id']}"
        text = (d / "toolpath.nc").read_text()
        assert text.count("M30") == 1 and len(read_program(text, machine).joints) > 100
        assert (d / "surface.stl").stat().st_size > 84 and (d / "placement.txt").read_text()
        assert (d / "patch1" / "report.html").is_file()
    # Setup 2's surface is in its own placement: turned over, still on the table.
    from ofdpath.surface.read import read_file

    V1, F1, _ = read_file(out / "setup1" / "surface.stl", "s1")
    V2, F2, _ = read_file(out / "setup2" / "surface.stl", "s2")
    assert V1[:, 2].min() >= -1e-4 and V2[:, 2].min() >= -1e-4
    html = (out / "report.html").read_text()
    assert "Setup 2" in html and "setup2/toolpath.nc" in html and (out / "patches.png").is_file()
