"""End to end: plan -> program, checked against the plan by forward kinematics and rs274."""

import json
import shutil
import subprocess

import numpy as np
import pytest

from ofdpath.check.controller import linuxcnc_lock
from ofdpath.cli import main
from ofdpath.config import PlanConfig, ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.machine.controller_model import predict_time
from ofdpath.surface.intake import from_arrays, load_mesh
from ofdpath.plan.planner import plan
from ofdpath.geom import sharp_corners
from ofdpath.surface.builtin import demo_surface, sphere_cap

from helpers import flat_strip, run_cli, shared_mesh, write_mesh

RS274 = shutil.which("rs274")


def _check_program(result, tmp_path):
    from ofdpath.machine.gcode import read_program
    from ofdpath.machine.ik import fk

    r = result.analysis.config.tool.radius_mm
    moves = read_program(result.program.gcode, result.analysis.machine)
    feed = ~moves.rapid
    joints = moves.joints[feed]
    # Every planned ball centre is programmed (in order) and FK gives it back.
    tip, axis = fk(result.analysis.machine, joints)
    centres = tip + r * axis
    planned = result.program.centre
    from scipy.spatial import cKDTree

    d, _ = cKDTree(centres).query(planned)
    assert d.max() < 1e-3
    A = moves.joints[:, 3]
    assert np.all(np.abs(A) <= 120.0 + 1e-9)
    dc = np.abs(np.diff(moves.joints[:, 4]))
    assert dc.max() <= 180.0
    if RS274:
        p = tmp_path / "prog.ngc"
        p.write_text(result.program.gcode)
        with linuxcnc_lock():   # never beside a running controller (check/controller.py)
            out = subprocess.run([RS274, "-g", str(p)], stdin=subprocess.DEVNULL,
                                 capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stdout[-500:] + out.stderr[-500:]


@pytest.mark.slow
def test_demo_surface_detects_shear_and_plans_a_valid_program(tmp_path):
    V, F = demo_surface()
    res = plan(from_arrays(V, F, name="demo"), PlanConfig(verify_samples=20000))
    assert res.analysis.detection.pattern == "shear"
    assert abs(((res.analysis.detection.alpha_deg - 30.0 + 90) % 180) - 90) < 5.0
    assert res.program.strategy == "zigzag"
    _check_program(res, tmp_path)
    s = res.summary()
    json.dumps(s)
    assert s["toolpath"]["time_s"] > 0 and s["verify"]["samples"] > 0
    # The time reported is the controller model's on the program as written, eq 2.9 beside it;
    # the demo's tool stands vertical, so the controller adds only its accelerations.
    assert s["toolpath"]["time_s"] == round(predict_time(res.program.gcode).time_s, 3)
    assert s["toolpath"]["time_eq29_s"] == round(res.program.timing.time_s, 3)
    assert 1.0 <= s["toolpath"]["time_s"] / s["toolpath"]["time_eq29_s"] < 1.05
    # Where the controller's time goes adds up to it, and so does eq 2.9's.
    lost = s["toolpath"]["controller"]["time_lost_s"]
    feed, links = lost["feed_moves"], lost["links"]
    assert feed["controller_s"] + links["controller_s"] == pytest.approx(
        s["toolpath"]["time_s"], abs=2e-3)
    assert feed["eq29_s"] + links["eq29_s"] == pytest.approx(s["toolpath"]["time_eq29_s"],
                                                              abs=2e-3)
    assert lost["rotary_moves"]["controller_s"] == 0.0   # the demo's axis stands vertical
    assert 0 < links["controller_s"] < 0.05 * s["toolpath"]["time_s"]


@pytest.mark.slow
def test_molar_crown_end_to_end(tmp_path):
    mesh = load_mesh(shared_mesh("19.stl"))
    res = plan(mesh, PlanConfig(tool=ToolConfig(feed_mm_s=10.0), verify=False))
    _check_program(res, tmp_path)


@pytest.mark.slow
def test_nefertiti_fit_80_end_to_end(tmp_path):
    mesh = load_mesh(shared_mesh("nefertiti.off"), fit_mm=80)
    res = plan(mesh, PlanConfig(verify=False))
    _check_program(res, tmp_path)


def test_sharp_corners_of_square_and_circle():
    t = np.linspace(0, 1, 200, endpoint=False)
    sq = np.concatenate([np.column_stack([t, 0 * t]), np.column_stack([1 + 0 * t, t]),
                         np.column_stack([1 - t, 1 + 0 * t]), np.column_stack([0 * t, 1 - t])])
    sq = np.column_stack([sq, np.zeros(len(sq))])
    assert len(sharp_corners(sq)) == 4
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    circ = np.column_stack([np.cos(a), np.sin(a), 0 * a])
    assert len(sharp_corners(circ)) == 0


@pytest.mark.parametrize("opts", [["--tool-radius", "-1"], ["--scallop", "3"], ["--machine", "nope"],
                                  ["--feed", "nan"], ["--feed", "1e-9"], ["--feed", "1e9"],
                                  ["--seed", "-1"]])
def test_bad_plan_options_exit_2_and_write_nothing(tmp_path, capsys, opts):
    V, F = sphere_cap(radius=30, n_rings=10)
    import trimesh

    src = tmp_path / "cap.stl"
    trimesh.Trimesh(V, F, process=False).export(src)
    out = tmp_path / "out"
    rc = main(["plan", str(src), "--out", str(out), "--no-verify", *opts])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("ofdpath: error:")
    assert not out.exists()


def test_a_negative_seed_is_a_usage_error_everywhere(tmp_path, capsys):
    """numpy's generators take no negative seed: one line naming --seed, not a traceback."""
    with pytest.raises(ConfigError, match="--seed"):
        PlanConfig(seed=-1)
    assert PlanConfig(seed=2**40).seed == 2**40
    for argv in (["verify", str(tmp_path / "m.stl"), str(tmp_path / "p.nc"), "--seed", "-1"],
                 ["detect-bench", "--samples", "1", "--size", "16", "--seed", "-1"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--seed" in err[0], err


@pytest.mark.parametrize("opts", [["--strategy", "bogus"], ["--tool-radius"], ["--angle", "x"]])
def test_usage_mistakes_are_one_line(tmp_path, capsys, opts):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main(["plan", str(tmp_path / "cap.stl"), "--out", str(out), *opts])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2
    assert len(err) == 1 and err[0].startswith("ofdpath plan: error:") and "--help" in err[0]
    assert not out.exists()


def test_a_tool_side_with_a_dash_is_a_value():
    from ofdpath.cli import join_dash_values

    assert join_dash_values(["plan", "m.stl", "--tool-side", "-z", "--fit", "80"]) == \
        ["plan", "m.stl", "--tool-side=-z", "--fit", "80"]
    # Other options and a dash value of two characters elsewhere are left alone.
    assert join_dash_values(["plan", "--out", "-o", "--tool-side", "+x"]) == \
        ["plan", "--out", "-o", "--tool-side", "+x"]


def test_unreadable_machine_file_exits_2(tmp_path, capsys):
    V, F = sphere_cap(radius=30, n_rings=10)
    import trimesh

    src = tmp_path / "cap.stl"
    trimesh.Trimesh(V, F, process=False).export(src)
    bad = tmp_path / "m.toml"
    bad.write_text("this is [not toml")
    rc = main(["plan", str(src), "--out", str(tmp_path / "o"), "--machine", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "m.toml" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_slack_widens_spacing_while_the_simulation_meets_the_bar():
    """Iso-planar keeps the gap between neighbouring planes within 0.95 x the narrowest strip
    width along them; on a wavy height field nearly every sample ends within h, so plan widens
    the spacing while the simulation still meets the bar, and writes the faster program."""
    from ofdpath.check.verify import SCALLOP_OK_BAR
    from ofdpath.plan.settle import WIDEN_FACTORS
    from ofdpath.surface.builtin import height_field

    V, F = height_field(lambda x, y: 8 * np.sin(x / 9) * np.cos(y / 13), (0, 50), (0, 50), 81, 81)
    mesh = from_arrays(V, F, name="wave")
    res = plan(mesh, PlanConfig(strategy="iso-planar", verify_samples=20000))
    s = res.summary()
    assert s["toolpath"]["spacing_factor"] in WIDEN_FACTORS
    assert any(n.startswith("slack:") for n in res.notes)
    assert res.program.verify.scallop_ok_fraction >= SCALLOP_OK_BAR
    assert res.program.verify.max_gouge_mm <= 0.01
    base = plan(mesh, PlanConfig(strategy="iso-planar", verify=False))
    assert res.program.timing.time_s < base.program.timing.time_s
    assert len(np.unique(res.program.track)) < len(np.unique(base.program.track))


def test_plane_keeps_the_strip_width():
    """On a plane eq 2.1 is exact: 5 % wider planes leave more than h on over 0.5 % of the
    samples, so the widening is tried and refused."""
    from ofdpath.surface.builtin import plane

    V, F = plane(40.0, 41)
    res = plan(from_arrays(V, F, name="plane"), PlanConfig(strategy="iso-planar", verify_samples=20000))
    assert res.program.verify.scallop_ok_fraction == 1.0
    assert res.summary()["toolpath"]["spacing_factor"] == 1.0
    assert not any(n.startswith("slack:") for n in res.notes)
    # The time floor is exact on a plane: area / sqrt(8 h r) / F0; the program's cutting
    # time stays above it (its tracks are at most one strip width apart) and near it.
    t = res.analysis.config.tool
    area = float(res.analysis.mesh.face_areas.sum())
    floor = area / np.sqrt(8 * t.scallop_mm * t.radius_mm) / t.feed_mm_s
    assert abs(res.analysis.time_floor_s - floor) < 1e-9 * floor
    tp = res.summary()["toolpath"]
    assert floor <= tp["cut_time_s"] < 1.25 * floor
    assert tp["floor_ratio"] == round(floor / tp["time_s"], 4)


@pytest.mark.slow
def test_no_widening_without_clear_slack():
    # The demo zigzag sits at eq 2.1's width: about 0.4 % of samples are above h, no slack.
    V, F = demo_surface()
    res = plan(from_arrays(V, F, name="demo"), PlanConfig(strategy="zigzag", verify_samples=20000))
    assert res.summary()["toolpath"]["spacing_factor"] == 1.0
    assert not any(n.startswith("slack:") for n in res.notes)


@pytest.mark.slow
def test_a_gouging_program_is_never_written(tmp_path, monkeypatch):
    """If the simulation finds the final program cutting into the part, plan writes nothing
    and says so in one line (exit 2)."""
    import dataclasses

    import ofdpath.check.verify as verify
    from ofdpath.plan import realise

    real = verify.verify_program

    def gouging(*a, **k):
        return dataclasses.replace(real(*a, **k), max_gouge_mm=0.5, gouge_fraction=0.02,
                                   rapid_contacts=3)

    # Every simulation the planner runs (the kept program's and the settling trials', all
    # through realise.verified).
    monkeypatch.setattr(realise, "verify_program", gouging)
    V, F = sphere_cap(radius=30, n_rings=10)
    err = _plan_refused(tmp_path, "cap.stl", V, F)
    assert "cap.stl" in err[0] and "gouges 0.500 mm" in err[0] and "3 rapid moves" in err[0]
    assert "nothing written" in err[0]


def _plan_refused(tmp_path, name: str, V, F) -> list[str]:
    """``ofdpath plan`` of the mesh V, F written as ``name``: exit 2, nothing written, one
    line on stderr, which is returned."""
    src = write_mesh(tmp_path / name, V, F)
    out = tmp_path / "out"
    rc, _, err = run_cli(["plan", str(src), "--out", str(out), "--verify-samples", "5000",
                          "--quiet"])
    lines = err.strip().splitlines()
    assert rc == 2 and not out.exists()
    assert len(lines) == 1, lines
    return lines


def test_a_program_verified_on_no_sample_is_never_written(tmp_path):
    """A strip 2 mm wide has no point 2 mm (r) from its boundary: the simulation judges no
    sample, which is no proof; plan writes nothing and says why in one line (exit 2)."""
    V, F, _ = flat_strip(width=2.0)
    err = _plan_refused(tmp_path, "strip.stl", V, F)
    assert "strip.stl" in err[0] and "cannot be verified" in err[0] and "only 0 of" in err[0]


def _steep_cap():
    V, F = sphere_cap(radius=12.0, half_angle_deg=75.0, n_rings=30)
    return from_arrays(V, F, name="cap75")


@pytest.mark.slow
def test_spread_table_turn_is_used_on_a_steep_cap_and_dropped_if_it_leaves_the_range(monkeypatch):
    """Rings round a cap whose rim is 75 deg steep: min-rotation must tilt the tool there
    (cone 60 deg), and spreading C keeps both bars and is faster on the machine. Should the
    spread axes ever leave the tilt range, the program is planned with the plain ones instead
    of failing."""
    from ofdpath.geom import unit
    from ofdpath.machine import axis as orient

    cfg = PlanConfig(strategy="contour", verify_samples=20000)
    spread = plan(_steep_cap(), cfg)
    assert spread.program.axes.n_spread > 0 and spread.program.verify.passed
    with monkeypatch.context() as m:
        m.setattr(orient, "_spread_azimuth", lambda cc, normal, axis, *a, **k: (axis, 0))
        plain = plan(_steep_cap(), cfg)
    # On the machine's time (the rotary axes held in steps on both): 56.6 s against 66.2 s.
    assert spread.program.time_s <= plain.program.time_s

    def beyond(cc, normal, axis, *a, **k):
        out = axis.copy()
        out[:, 2] = -np.abs(out[:, 2]) - 0.9     # 150+ deg from +Z: past any tilt range
        return unit(out), len(out)

    monkeypatch.setattr(orient, "_spread_azimuth", beyond)
    fallback = plan(_steep_cap(), cfg)
    assert fallback.program.verify.passed
    assert fallback.program.axes.n_spread == 0
    assert np.all(np.abs(fallback.program.joints[:, 3]) <= 120.0 + 1e-9)
