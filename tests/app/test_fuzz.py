"""Property-based hostile inputs (hypothesis): mesh files, option values, machine files and
G-code. Whatever is generated, the answer is a result that holds its invariants or one
:class:`~ofdpath.errors.OfdpathError` of one line naming the input; never another exception.

The example counts are bounded so that the module runs in well under a minute;
``bench/fuzz_intake.py`` runs a longer timed campaign.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ofdpath.config import PlanConfig, ToolConfig
from ofdpath.errors import OfdpathError
from ofdpath.machine.gcode import read_program
from ofdpath.machine.machines import load_machine
from ofdpath.surface.builtin import plane
from ofdpath.surface.intake import load_mesh

FUZZ = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _grid(nx: int, ny: int, amp: float, scale: float):
    V, F = plane(30.0, max(nx, ny))
    V = V.copy()
    V[:, 2] = amp * np.sin(V[:, 0] / 5) * np.cos(V[:, 1] / 7)
    return V * scale, F


def _encode(V, F, fmt: str) -> bytes:
    if fmt == "stl":
        rec = np.zeros(len(F), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
        with np.errstate(over="ignore"):      # 1e300 is inf in float32: intake's to refuse
            rec["v"] = V[F]
        return b" " * 80 + np.uint32(len(F)).tobytes() + rec.tobytes()
    if fmt == "off":
        rows = ["OFF", f"{len(V)} {len(F)} 0"] + ["%r %r %r" % tuple(map(float, v)) for v in V]
        return ("\n".join(rows + ["3 %d %d %d" % tuple(f) for f in F]) + "\n").encode()
    if fmt == "obj":
        rows = ["v %r %r %r" % tuple(map(float, v)) for v in V]
        return ("\n".join(rows + ["f %d %d %d" % tuple(f + 1) for f in F]) + "\n").encode()
    rows = ["ply", "format ascii 1.0", f"element vertex {len(V)}", "property float x",
            "property float y", "property float z", f"element face {len(F)}",
            "property list uchar int vertex_indices", "end_header"]
    rows += ["%r %r %r" % tuple(map(float, v)) for v in V]
    return ("\n".join(rows + ["3 %d %d %d" % tuple(f) for f in F]) + "\n").encode()


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for kind, pos, val in ops:
        if not b:
            break
        i = pos % len(b)
        if kind == 0:
            b[i] = val
        elif kind == 1:
            del b[i:i + 1 + val % 64]
        elif kind == 2:
            b[i:i] = bytes([val]) * (1 + val % 8)
        else:
            del b[i:]
    return bytes(b)


def _one_line_naming(exc: OfdpathError, name: str) -> None:
    msg = str(exc)
    assert msg and "\n" not in msg.strip(), msg
    assert name in msg, (name, msg)


def _check_mesh(m) -> None:
    assert np.isfinite(m.V).all() and len(m.F) > 0
    assert m.F.min() >= 0 and m.F.max() < len(m.V)
    assert np.isfinite(m.vertex_normals).all()
    assert float(m.bbox_mm.max()) <= 2000.0
    n = m.face_normals
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)


ops_st = st.lists(st.tuples(st.integers(0, 3), st.integers(0, 1 << 30), st.integers(0, 255)),
                  max_size=6)


@FUZZ
@given(fmt=st.sampled_from(["stl", "off", "obj", "ply"]), nx=st.integers(2, 8),
       ny=st.integers(2, 8), amp=st.floats(0, 10), scale=st.sampled_from([1e-300, 1e-6, 1.0,
                                                                           1e3, 1e150, 1e300]),
       ops=ops_st, fit=st.sampled_from([None, 25.0]))
def test_mesh_files_give_a_mesh_or_one_line(fmt, nx, ny, amp, scale, ops, fit):
    V, F = _grid(nx, ny, amp, scale)
    data = _mutate(_encode(V, F, fmt), ops)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"fuzz.{fmt}"
        path.write_bytes(data)
        try:
            m = load_mesh(path, fit_mm=fit)
        except OfdpathError as exc:
            _one_line_naming(exc, "fuzz." + fmt)
        else:
            _check_mesh(m)
            if fit is not None:
                assert float(m.bbox_mm.max()) == pytest.approx(fit, rel=1e-9)


# What argparse hands the config (type=float / type=int): any float, any integer.
floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -1.0, 1e-300, 1e300, 1e9, 50.0, 0.1]))
ints = st.one_of(st.integers(-10**12, 10**12), st.sampled_from([-1, 0, 15, 16, 1024, 4096,
                                                                2_000_000_000]))


@FUZZ
@given(r=floats, h=floats, f=floats, sl=floats, fs=ints, vs=ints, seed=ints)
def test_option_values_give_a_config_or_one_line(r, h, f, sl, fs, vs, seed):
    try:
        tool = ToolConfig(radius_mm=r, scallop_mm=h, feed_mm_s=f, shank_length_mm=sl)
        cfg = PlanConfig(tool=tool, field_size=fs, verify_samples=vs, seed=seed)
    except OfdpathError as exc:
        msg = str(exc)
        assert msg.startswith("--") and "\n" not in msg, msg
    else:
        assert 0 < cfg.tool.radius_mm <= 50 and cfg.tool.scallop_mm < cfg.tool.radius_mm
        assert 0.01 <= cfg.tool.feed_mm_s <= 1e5 and cfg.tool.shank_length_mm <= 1000
        assert 16 <= cfg.field_size <= 1024 and 1000 <= cfg.verify_samples <= 5_000_000
        assert cfg.seed >= 0


@settings(max_examples=25, deadline=None, derandomize=True)
@given(opt=st.sampled_from(["--tool-radius", "--scallop", "--feed", "--field-size",
                            "--verify-samples", "--seed", "--scale", "--fit", "--units",
                            "--tool-side", "--machine", "--strategy"]),
       value=st.one_of(st.text(max_size=6), floats.map(repr), ints.map(str)))
def test_command_line_values_never_crash(tmp_path_factory, opt, value):
    """``plan`` up to the planning: any text for any option is refused in one line or
    accepted (the parser, the config and the up-front size checks; nothing is planned)."""
    from ofdpath import cli
    from ofdpath.commands.plan import config_from_args
    from ofdpath.plan.planner import check_fits

    from helpers import run_cli

    d = tmp_path_factory.mktemp("cli")
    V, F = _grid(5, 5, 2.0, 1.0)
    stl = d / "part.stl"
    stl.write_bytes(_encode(V, F, "stl"))
    argv = ["plan", str(stl), f"{opt}={value}", "--out", str(d / "out")]
    try:
        args = cli.build_parser().parse_args(cli.join_dash_values(argv))
    except SystemExit as stop:
        assert stop.code == 2
        return
    try:
        cfg = config_from_args(args)
        mesh = cli.load_mesh_from_args(args, str(stl))
        check_fits(mesh, cfg, load_machine(cfg.machine))
    except OfdpathError as exc:
        assert "\n" not in str(exc).strip() and str(exc)
        rc, out, err = run_cli(argv + ["--quiet"])
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        assert not (d / "out").exists()


toml_values = st.one_of(
    st.floats(allow_nan=False, width=32).map(repr), st.integers(-10**12, 10**12).map(str),
    st.booleans().map(lambda b: "true" if b else "false"),
    st.text(alphabet="abcxyz-", max_size=8).map(lambda t: f'"{t}"'),
    st.lists(st.floats(-1e12, 1e12, allow_nan=False), max_size=6).map(
        lambda xs: "[" + ", ".join(repr(x) for x in xs) + "]"),
    st.just('["xyzac-trt"]'), st.just('"xyzac-trt"'), st.just('"xyzbc-trt"'))
machine_keys = st.sampled_from(["name", "kind", "description", "velocity_max",
                                "acceleration_max", "rapid_velocity", "tilt_limits_deg",
                                "pivot_offset_mm", "singular_cone_deg", "spindle"])


@FUZZ
@given(entries=st.dictionaries(machine_keys, toml_values, max_size=8),
       base=st.booleans())
def test_machine_files_give_a_machine_or_one_line(entries, base):
    lines = []
    if base:
        lines += ['kind = "xyzac-trt"', "velocity_max = [275, 275, 275, 100, 150]",
                  "acceleration_max = [5000, 5000, 5000, 1000, 1000]"]
        lines = [ln for ln in lines if ln.split(" = ")[0] not in entries]
    lines += [f"{k} = {v}" for k, v in entries.items()]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzz.toml"
        path.write_text("\n".join(lines) + "\n")
        try:
            m = load_machine(str(path))
        except OfdpathError as exc:
            _one_line_naming(exc, "fuzz.toml")
        else:
            assert np.isfinite(m.vmax).all() and (m.vmax > 0).all()
            assert np.abs(m.pivot_offset_mm).max() <= 1e4


words = st.one_of(
    st.sampled_from(["G0", "G1", "G93", "G94", "G20", "G21", "G90", "M30", "M3", "G17", "G5",
                     "S1000", "T1", "(c)", ";c", "%", "N10", "Q1", "X", "G", "F0", "F-1",
                     "Xnan", "X1e5", "X" + "9" * 400]),
    st.tuples(st.sampled_from("XYZACBF"),
              st.one_of(st.floats(-1e9, 1e9, allow_nan=False), st.integers(-10**10, 10**10)))
    .map(lambda t: f"{t[0]}{t[1]}"))
programs = st.lists(st.lists(words, min_size=1, max_size=5).map(" ".join), max_size=12)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(lines=programs)
def test_gcode_gives_moves_or_one_line(lines):
    text = "\n".join(["G21 G90", *lines, "M30"]) + "\n"
    try:
        moves = read_program(text, "haas-vf2tr", name="fuzz.nc")
    except OfdpathError as exc:
        _one_line_naming(exc, "fuzz.nc")
    else:
        assert np.isfinite(moves.joints).all()
        assert (np.abs(moves.joints) < 1e8).all()
        fed = ~moves.rapid
        assert (moves.feed_mm_s[fed] > 0).all() or not fed.any()


coord = st.floats(-15, 15, allow_nan=False)
moves_st = st.lists(st.tuples(coord, coord, st.floats(-3, 12, allow_nan=False),
                              st.floats(-130, 130, allow_nan=False), st.floats(-720, 720),
                              st.sampled_from(["G0", "G1 F600", "G1 F0.001", "G1 F1e5"]))
                    .map(lambda m: f"{m[5]} X{m[0]:.4f} Y{m[1]:.4f} Z{m[2]:.4f} "
                                   f"A{m[3]:.3f} C{m[4]:.3f}"), min_size=1, max_size=15)


@settings(max_examples=10, deadline=None, derandomize=True)
@given(lines=st.one_of(programs, moves_st))
def test_verify_of_any_program_is_a_verdict_or_one_line(lines):
    from ofdpath.check.verify import verify_program
    from ofdpath.surface.intake import from_arrays

    V, F = plane(20.0, 11)
    mesh = from_arrays(V, F, name="plane")
    text = "\n".join(["G21 G90", "G0 X0 Y0 Z10 A0 C0", *lines, "M30"]) + "\n"
    try:
        res = verify_program(mesh, text, tool=ToolConfig(), machine=load_machine("haas-vf2tr"),
                             samples=1000, name="fuzz.nc")
    except OfdpathError as exc:
        _one_line_naming(exc, "fuzz.nc")
    else:
        assert 0.0 <= res.scallop_ok_fraction <= 1.0 and math.isfinite(res.max_gouge_mm)
        assert res.passed in (True, False)
