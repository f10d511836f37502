"""Inputs a hostile user gives: each is one line on stderr naming the input, exit code 2 and
nothing written, or a correct result. None ends in an internal error, a traceback, a warning
on stderr or a MemoryError."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from ofdpath.surface.builtin import plane
from ofdpath.surface.read import read_file

from helpers import run_cli, write_mesh

MACHINE = (Path(__file__).resolve().parents[2] / "src" / "ofdpath" / "machine" / "builtin"
           / "haas-vf2tr.toml")


def wave() -> tuple[np.ndarray, np.ndarray]:
    """A 30 x 30 mm wavy patch (400 vertices, 722 faces)."""
    V, F = plane(30.0, 20)
    V = V.copy()
    V[:, 2] = 2 * np.sin(V[:, 0] / 5) * np.cos(V[:, 1] / 7)
    return V, F


def write_off(path: Path, V, F, head: str = "") -> Path:
    lines = ["OFF", head, f"{len(V)} {len(F)} 0"] if head else ["OFF", f"{len(V)} {len(F)} 0"]
    lines += ["%r %r %r" % tuple(map(float, v)) for v in V]
    lines += ["3 %d %d %d" % tuple(map(int, f)) for f in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def refused(argv: list[str], *words: str, out: Path | None = None) -> str:
    """Run ``argv`` with every warning an error; exit 2, one line naming ``words``."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc, stdout, stderr = run_cli(argv)
    lines = stderr.strip().splitlines()
    assert rc == 2, (rc, stderr)
    assert len(lines) == 1 and lines[0].startswith("ofdpath: error: "), stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    if out is not None:
        assert not out.exists()
        assert not [q for q in out.parent.iterdir() if q.name.startswith(f".{out.name}.")]
    return lines[0]


def clean(argv: list[str]) -> str:
    """Run ``argv`` with every warning an error; exit 0 and nothing on stderr."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc, stdout, stderr = run_cli(argv)
    assert rc == 0 and stderr == "", (rc, stderr)
    return stdout


# --------------------------------------------------------------------------- sizes


@pytest.mark.parametrize("power", [100, 160, 300])
def test_huge_coordinates_are_refused_or_fitted(tmp_path, power):
    V, F = wave()
    off = write_off(tmp_path / f"big{power}.off", V * 10.0 ** power, F)
    refused(["inspect", str(off)], off.name, "2000 mm")
    # With --fit the same file is a 30 mm part, as the unscaled one is.
    rc, js, err = run_cli(["inspect", str(off), "--fit", "30", "--json"])
    assert rc == 0 and err == ""
    small = json.loads(run_cli(["inspect", str(write_off(tmp_path / "w.off", V, F)),
                                "--json"])[1])
    np.testing.assert_allclose(json.loads(js)["bbox_mm"], small["bbox_mm"], rtol=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert run_cli(["inspect", str(off), "--fit", "30"])[0] == 0


def test_tiny_coordinates_are_refused_or_fitted(tmp_path):
    V, F = wave()
    off = write_off(tmp_path / "tiny.off", V * 1e-300, F)
    refused(["inspect", str(off)], off.name, "smaller than")
    stl = write_mesh(tmp_path / "w.stl", V, F)
    refused(["inspect", str(stl), "--scale", "1e-300"], "w.stl", "--scale 1e-300")
    rc, js, err = run_cli(["inspect", str(off), "--fit", "30", "--json"])
    assert rc == 0 and err == "" and max(json.loads(js)["bbox_mm"]) == pytest.approx(30.0)


@pytest.mark.parametrize("extra,shown", [(["--units", "m"], "--units m --scale 1"),
                                         (["--scale", "1e9"], "--scale 1e+09"),
                                         (["--units", "inch", "--scale", "1e4"], "--units inch")])
def test_a_part_no_table_holds_is_refused_up_front(tmp_path, extra, shown):
    V, F = wave()
    stl = write_mesh(tmp_path / "w.stl", V, F)
    out = tmp_path / "out"
    refused(["plan", str(stl), "--out", str(out), "--quiet", *extra], "w.stl", "2000 mm",
            shown, out=out)


def test_a_billion_millimetre_part_is_refused(tmp_path):
    V, F = wave()
    rec = np.zeros(len(F), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = (V * 1e9 / 30)[F]
    stl = tmp_path / "huge.stl"
    stl.write_bytes(b" " * 80 + np.uint32(len(F)).tobytes() + rec.tobytes())
    out = tmp_path / "out"
    refused(["plan", str(stl), "--out", str(out), "--quiet"], "huge.stl", "1e+09 mm", out=out)


def test_a_part_longer_than_the_travel_is_refused(tmp_path):
    text = MACHINE.read_text().replace("# [travel_mm]", "[travel_mm]")
    for ax in "xyz":
        text = text.replace(f"# {ax} = ", f"{ax} = ")
    toml = tmp_path / "travel.toml"
    toml.write_text(text)
    V, F = wave()
    stl = write_mesh(tmp_path / "long.stl", V * 40.0, F)       # 1200 mm
    out = tmp_path / "out"
    refused(["plan", str(stl), "--machine", str(toml), "--out", str(out), "--quiet"],
            "long.stl", "1200.0 mm", "travel", "760 mm", out=out)


def test_a_ball_wider_than_the_part_is_refused(tmp_path):
    V, F = wave()
    stl = write_mesh(tmp_path / "w.stl", V, F)
    out = tmp_path / "out"
    refused(["plan", str(stl), "--tool-radius", "20", "--out", str(out), "--quiet"],
            "--tool-radius", "w.stl", "40 mm ball", out=out)


@pytest.mark.parametrize("extra,words", [
    # A strip too narrow for the part: too many CC points.
    (["--scallop", "1e-5"], ["--scallop 1e-05", "CC points", "2e+06"]),
    (["--max-step", "1e-4"], ["--max-step 0.0001", "CC points"]),
    (["--verify-samples", "2000000000"], ["--verify-samples", "5000000"]),
    (["--field-size", "4096"], ["--field-size", "1024"]),
    (["--tool-radius", "1e9"], ["--tool-radius", "50 mm"]),
    (["--shank-length", "1e9"], ["--shank-length", "1000 mm"]),
    (["--feed", "1e300"], ["--feed", "100000"]),
    (["--feed", "1e-9"], ["--feed", "0.01"]),
])
def test_huge_and_tiny_options_and_too_narrow_strips_are_refused(tmp_path, extra, words):
    V, F = wave()
    stl = write_mesh(tmp_path / "w.stl", V, F)
    out = tmp_path / "out"
    refused(["plan", str(stl), "--out", str(out), "--quiet", *extra], *words, out=out)


def test_verify_samples_bound(tmp_path):
    V, F = wave()
    stl = write_mesh(tmp_path / "w.stl", V, F)
    nc = tmp_path / "p.nc"
    nc.write_text("G21 G90\nG0 X0 Y0 Z10 A0 C0\nG1 X1 F100\nM30\n")
    refused(["verify", str(stl), str(nc), "--samples", "2000000000"], "--samples", "5000000")


# --------------------------------------------------------------------------- machine files


@pytest.mark.parametrize("line,new,words", [
    ('kind = "xyzac-trt"', 'kind = ["xyzac-trt"]', ["kind must be a string"]),
    ("pivot_offset_mm = [0.0, 0.0, 0.0]", "pivot_offset_mm = [1e9, 0, 0]",
     ["pivot_offset_mm", "10000 mm"]),
    ("tilt_limits_deg = [-120.0, 120.0]", 'tilt_limits_deg = "wide"',
     ["tilt_limits_deg must be a list of 2 numbers"]),
    ("singular_cone_deg = 0.01", "singular_cone_deg = true", ["singular_cone_deg must be a number"]),
    ("velocity_max = [275.0, 275.0, 275.0, 100.0, 150.0]", "velocity_max = [275, 275, 275]",
     ["velocity_max must be a list of 5 numbers"]),
    ('name = "haas-vf2tr"', "name = 3", ["name must be a string"]),
])
def test_machine_file_values_of_the_wrong_type(tmp_path, line, new, words):
    text = MACHINE.read_text()
    assert line in text
    toml = tmp_path / "m.toml"
    toml.write_text(text.replace(line, new))
    V, F = wave()
    stl = write_mesh(tmp_path / "w.stl", V, F)
    out = tmp_path / "out"
    refused(["plan", str(stl), "--machine", str(toml), "--out", str(out), "--quiet"],
            "m.toml", *words, out=out)


# --------------------------------------------------------------------------- files


def test_truncated_off_and_ply_are_refused(tmp_path):
    import trimesh

    V, F = wave()
    lines = write_off(tmp_path / "w.off", V, F).read_text().splitlines()
    cut = tmp_path / "cut.off"
    cut.write_text("\n".join(lines[:-100]) + "\n")
    refused(["inspect", str(cut)], "cut.off", "truncated OFF", "722 faces")
    ply = trimesh.Trimesh(V, F, process=False).export(file_type="ply", encoding="ascii")
    ply = ply if isinstance(ply, bytes) else ply.encode()
    rows = ply.splitlines()
    (tmp_path / "cut.ply").write_bytes(b"\n".join(rows[:-100]) + b"\n")
    refused(["inspect", str(tmp_path / "cut.ply")], "cut.ply", "truncated PLY", "722 face")
    binary = trimesh.Trimesh(V, F, process=False).export(file_type="ply")
    (tmp_path / "cutb.ply").write_bytes(binary[:-500])
    refused(["inspect", str(tmp_path / "cutb.ply")], "cutb.ply")
    # Whole files (and an OFF with its counts on the OFF line) read as before.
    whole = tmp_path / "same.off"
    whole.write_text("OFF " + "\n".join(lines[1:]) + "\n")
    assert len(read_file(whole, "same.off")[1]) == len(F)
    (tmp_path / "w.ply").write_bytes(ply)
    assert len(read_file(tmp_path / "w.ply", "w.ply")[1]) == len(F)


@pytest.mark.parametrize("ext", ["obj", "off", "stl"])
def test_non_utf8_text_meshes_are_read_as_latin1(tmp_path, ext):
    import trimesh

    V, F = wave()
    m = trimesh.Trimesh(V, F, process=False)
    text = m.export(file_type="stl_ascii" if ext == "stl" else ext)
    text = text.decode() if isinstance(text, bytes) else text
    plain = tmp_path / f"plain.{ext}"
    plain.write_text(text)
    if ext == "stl":
        latin = text.replace("solid", "solid pièce usinée", 1)
    else:
        latin = "# pièce usinée\n" + text if ext == "obj" else \
            text.replace("OFF\n", "OFF\n# pièce usinée\n", 1)
    odd = tmp_path / f"latin.{ext}"
    odd.write_bytes(latin.encode("latin-1"))
    with pytest.raises(UnicodeDecodeError):
        odd.read_bytes().decode("utf-8")
    Va, Fa, _ = read_file(plain, plain.name)
    Vb, Fb, _ = read_file(odd, odd.name)
    np.testing.assert_array_equal(Va, Vb)
    np.testing.assert_array_equal(Fa, Fb)
    clean(["inspect", str(odd)])
    # UTF-16 is no ASCII text: refused by name.
    wide = tmp_path / f"wide.{ext}"
    wide.write_bytes(text.encode("utf-16"))
    refused(["inspect", str(wide)], wide.name, "UTF-16")


def test_gcode_numbers_out_of_range_name_the_file_and_line(tmp_path):
    V, F = wave()
    stl = write_mesh(tmp_path / "w.stl", V, F)
    for word, name in ((f"X{'9' * 400}", "long.nc"), ("X1" + "0" * 20, "far.nc")):
        nc = tmp_path / name
        nc.write_text(f"G21 G90\nG0 X0 Y0 Z10 A0 C0\nG1 {word} F100\nM30\n")
        refused(["verify", str(stl), str(nc), "--samples", "5000"], name, "line 3",
                "out of range")


def test_verify_of_a_program_too_long_to_simulate_names_the_line(tmp_path):
    from ofdpath.check.verify import MAX_SIM_POSITIONS, check_positions, subdivide_moves
    from ofdpath.config import ToolConfig
    from ofdpath.machine.gcode import read_program
    from ofdpath.machine.machines import load_machine

    # 10 000 moves of 800 mm: a 2 mm ball is simulated every 0.5 mm, 1601 positions a move.
    V, F = wave()
    stl = write_mesh(tmp_path / "w.stl", V, F)
    nc = tmp_path / "far.nc"
    body = "\n".join("G1 X800 F6000" if k % 2 == 0 else "G1 X0" for k in range(10_000))
    nc.write_text(f"G21 G90\nG0 X0 Y0 Z10 A0 C0\n{body}\nM30\n")
    # The first rapid is its end point (2 positions); move k (line k + 2) passes the limit.
    k = (MAX_SIM_POSITIONS - 2) // 1601 + 1
    refused(["verify", str(stl), str(nc), "--samples", "5000"], "far.nc", f"line {k + 2}",
            f"{MAX_SIM_POSITIONS:,} cutter positions")
    machine = load_machine("haas-vf2tr")
    moves = read_program(nc.read_text(), machine)
    tool = ToolConfig()
    assert check_positions(machine, moves.joints, moves.rapid, tool=tool, tol_mm=0.002,
                           limit=10**9) == 2 + 1601 * 10_000
    move, _ = subdivide_moves(machine, moves.joints[:10], moves.joints[1:11], radius_mm=2.0,
                              tol_mm=0.002, max_piece_mm=0.5)
    assert len(move) == 1601 * 10        # what the count says, made


# --------------------------------------------------------------------------- output paths


def test_save_field_to_a_directory_is_refused_before_planning(tmp_path):
    V, F = wave()
    stl = write_mesh(tmp_path / "w.stl", V, F)
    (tmp_path / "d.npz").mkdir()
    out = tmp_path / "out"
    refused(["plan", str(stl), "--save-field", str(tmp_path / "d.npz"), "--out", str(out),
             "--quiet"], "--save-field", "d.npz", "directory", out=out)
    refused(["plan", str(stl), "--save-field", "/proc/field.npz", "--out", str(out), "--quiet"],
            "--save-field", "/proc", out=out)


@pytest.mark.parametrize("command", ["plan", "batch"])
def test_outputs_under_proc_are_refused(tmp_path, command):
    V, F = wave()
    stl = write_mesh(tmp_path / "w.stl", V, F)
    refused([command, str(stl), "--out", "/proc/ofdpath-out", "--quiet"], "--out",
            "/proc/ofdpath-out")
    refused([command, str(stl), "--out", "/proc/self/ofdpath-out", "--quiet"], "--out")
    assert not Path("/proc/ofdpath-out").exists()


def test_a_batch_part_named_like_the_batch_files(tmp_path):
    # A part named batch.json.stl (here one that intake refuses, so nothing is planned) gets
    # its own name; batch.json stays the batch's file.
    bad = tmp_path / "batch.json.stl"
    bad.write_bytes(b"solid x\nendsolid x\n")
    out = tmp_path / "run"
    rc, stdout, stderr = run_cli(["batch", str(bad), "--out", str(out), "--quiet"])
    assert rc == 2, stderr
    doc = json.loads((out / "batch.json").read_text())
    assert [r["part"] for r in doc["parts"]] == ["batch.json-2"]
    assert doc["parts"][0]["status"] == "bad-input" and "batch.json.stl" in doc["parts"][0]["message"]
    assert (out / "batch.csv").is_file() and not (out / "batch.json-2").exists()
    # A directory squatting on batch.json is refused before any part is planned.
    (out / "batch.json").unlink()
    (out / "batch.json").mkdir()
    refused(["batch", str(bad), "--out", str(out), "--quiet"], "batch.json", "not a file")


def test_numba_without_a_disk_cache(monkeypatch):
    """A read-only install with an unwritable HOME: numba has no cache locator and refuses
    cache=True; the kernel is compiled without the disk cache instead."""
    import numba

    from ofdpath import _jit

    real = numba.njit

    def njit(*args, cache=False, **kw):
        if cache:
            raise RuntimeError("cannot cache function 'k': no locator available for file 'x'")
        return real(*args, **kw)

    monkeypatch.setattr(numba, "njit", njit)

    def k(a):
        return a * 2 + 1

    g = {"__name__": "ofdpath.tests.nocache", "k": k}
    (fn,) = _jit.compiled(g, ["k"])
    assert fn(3) == 7 and hasattr(fn, "py_func")
    _jit._DONE.pop(("ofdpath.tests.nocache", ("k",)), None)


def test_obj_vertices_with_too_few_coordinates(tmp_path):
    # Found by bench/fuzz_intake.py: a damaged 'v' line made trimesh return (n, 1) or (n, 2)
    # vertices, an IndexError (or numpy's 2-D cross product warning) in intake.
    V, F = wave()
    rows = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    rows[24] = "v 37500.68"
    rows += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F.tolist()]
    obj = tmp_path / "short.obj"
    obj.write_text("\n".join(rows) + "\n")
    refused(["inspect", str(obj)], "short.obj")
    two = tmp_path / "flat.obj"
    two.write_text("v 0 0\nv 1 0\nv 0 1\nv 1 1\nf 1 2 3\nf 2 4 3\n")
    refused(["inspect", str(two)], "flat.obj")


def test_a_signalling_nan_in_a_binary_stl(tmp_path):
    V, F = wave()
    rec = np.zeros(len(F), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = V[F]
    raw = rec.view(np.uint8).reshape(len(F), -1).copy()
    raw[5, 12:16] = np.frombuffer(np.uint32(0x7F800001).tobytes(), np.uint8)   # sNaN in x
    stl = tmp_path / "snan.stl"
    stl.write_bytes(b" " * 80 + np.uint32(len(F)).tobytes() + raw.tobytes())
    refused(["inspect", str(stl)], "snan.stl", "NaN")
