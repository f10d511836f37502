"""Cut verification: analytic scallops, gouges, reach, rapids, limits and the FK use."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ofdpath.check.verify import (VerifyResult, ball_centres, boundary_distance, judged_samples,
                                  reachable_samples,
                                  residual_heights, subdivide_moves, surface_samples,
                                  verify_moves, verify_program, wall_thickness)
from ofdpath.cli import main
from ofdpath.config import ToolConfig
from ofdpath.machine.gcode import read_program, write_program
from ofdpath.machine.machines import load_machine
from ofdpath.machine.ik import machine_coords, tool_axis
from ofdpath.surface.builtin import cylinder_patch, height_field, plane, sphere_cap
from ofdpath.surface.intake import from_arrays
from ofdpath.surface.proximity import MeshDistance
from ofdpath.surface.read import write_stl

from helpers import flat_strip

R = 2.0
H = 0.1
TOOL = ToolConfig(radius_mm=R, scallop_mm=H)


@pytest.fixture(scope="module")
def machine():
    return load_machine("haas-vf2tr")


@pytest.fixture(scope="module")
def flat():
    V, F = plane(20.0, 21)
    return V, F, np.tile([0.0, 0.0, 1.0], (len(V), 1))


def zigzag(s: float, *, half: float = 12.0, step: float = 1.0, z: float = 0.0):
    """Vertical zigzag over z = 0, passes along x spaced s in y; joints = tip positions."""
    ys = np.arange(-half, half + 1e-9, s)
    xs = np.arange(-half, half + 1e-9, step)
    rows = []
    for k, y in enumerate(ys):
        x = xs if k % 2 == 0 else xs[::-1]
        rows.append(np.column_stack([x, np.full_like(x, y), np.full_like(x, z),
                                     np.zeros((len(x), 2))]))
    J = np.concatenate(rows)
    rapid = np.zeros(len(J), bool)
    rapid[0] = True
    return J, rapid, ys


def rx_rz(a_deg, c_deg, p):
    """SPEC §4 machine coordinates m = Rx(A) Rz(C) p, written out independently of kinematics."""
    a, c = np.radians(a_deg), np.radians(c_deg)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    qx, qy = np.cos(c) * x - np.sin(c) * y, np.sin(c) * x + np.cos(c) * y
    return np.column_stack([qx, np.cos(a) * qy - np.sin(a) * z, np.sin(a) * qy + np.cos(a) * z])


# --------------------------------------------------------------------------- flat zigzag


@pytest.mark.parametrize("s", [1.0, 1.26])
def test_flat_zigzag_scallop_is_analytic(flat, machine, s):
    V, F, N = flat
    J, rapid, ys = zigzag(s)
    res = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=40000)
    exact = R - math.sqrt(R * R - (s / 2) ** 2)
    assert res.max_scallop_mm == pytest.approx(exact, rel=0.05)
    assert res.max_scallop_mm <= exact + 1e-9
    # Every sample: the lower envelope of the two nearest passes.
    c = res.counted
    d = np.abs(res.points[c, 1][:, None] - ys[None, :]).min(axis=1)
    np.testing.assert_allclose(res.residual[c], R - np.sqrt(R * R - d * d), atol=1e-9)
    assert res.reachable_fraction == 1.0
    assert res.uncut_fraction == 0.0
    assert res.max_gouge_mm < 1e-9 and res.gouge_fraction == 0.0
    assert res.rapid_contacts == 0 and res.a_limit_violations == 0
    assert res.scallop_ok_fraction == (1.0 if exact <= H else pytest.approx(
        np.mean(R - np.sqrt(R * R - d * d) <= H)))


def test_too_deep_program_reports_the_gouge(flat, machine):
    V, F, N = flat
    J, rapid, _ = zigzag(1.0, z=-0.05)
    res = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=20000)
    assert res.max_gouge_mm == pytest.approx(0.05, abs=0.005)
    assert res.gouge_fraction > 0.3
    assert len(res.gouge_centres) > 0
    np.testing.assert_allclose(res.gouge_depth_mm, 0.05, atol=1e-9)
    assert not res.passed


def test_half_covered_plane_is_half_uncut(flat, machine):
    V, F, N = flat
    J, rapid, _ = zigzag(1.0)
    keep = J[:, 1] <= 0.0
    res = verify_moves(V, F, N, J[keep], rapid[keep], tool=TOOL, machine=machine,
                       samples=20000)
    c = res.counted
    far = res.points[c, 1] > 2.0 * R + 0.1
    assert np.isinf(res.residual[c][far]).all()
    near = res.points[c, 1] < -0.1
    assert np.isfinite(res.residual[c][near]).all()
    assert 0.3 < res.uncut_fraction < 0.6


def test_tilted_axis_gives_the_same_scallop(flat, machine):
    """A = 30 deg and C turning along the pass: the ball is a sphere, same centres, same cut."""
    V, F, N = flat
    s = 1.2
    J, rapid, _ = zigzag(s, step=0.5)
    ref = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=20000)
    centre = J[:, :3] + [0.0, 0.0, R]
    a = np.full(len(J), 30.0)
    c = 20.0 + 0.5 * J[:, 0] + 3.0 * J[:, 1]
    t = np.column_stack([np.sin(np.radians(a)) * np.sin(np.radians(c)),
                         np.sin(np.radians(a)) * np.cos(np.radians(c)), np.cos(np.radians(a))])
    m = rx_rz(a, c, centre - R * t)
    Jt = np.column_stack([m, a, c])
    res = verify_moves(V, F, N, Jt, rapid, tool=TOOL, machine=machine, samples=20000)
    assert res.max_scallop_mm == pytest.approx(ref.max_scallop_mm, rel=0.02)
    both = res.counted & ref.counted
    assert np.abs(res.residual[both] - ref.residual[both]).max() < 0.005
    assert res.max_gouge_mm < 0.003
    assert res.a_limit_violations == 0


def test_tilted_axis_on_a_bc_table_machine(flat):
    """The same check on the B-C table machine, joints built with its own coordinates."""
    bc = load_machine("xyzbc-trt")
    V, F, N = flat
    J, rapid, _ = zigzag(1.2, step=0.5)
    ref = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=bc, samples=10000)
    Jt = J.copy()
    Jt[:, 3] = -25.0
    Jt[:, 4] = 40.0 - 0.8 * J[:, 0]
    t = tool_axis(bc, Jt)
    assert np.allclose(t[:, 2], math.cos(math.radians(25.0)))
    Jt[:, :3] = machine_coords(bc, J[:, :3] + [0.0, 0.0, R] - R * t, Jt)
    res = verify_moves(V, F, N, Jt, rapid, tool=TOOL, machine=bc, samples=10000)
    both = res.counted & ref.counted
    assert np.abs(res.residual[both] - ref.residual[both]).max() < 0.005


def test_convex_cap_is_reachable_everywhere():
    mesh = from_arrays(*sphere_cap(radius=15.0, half_angle_deg=50.0), name="cap")
    P, Nrm, _ = surface_samples(mesh.V, mesh.F, mesh.vertex_normals, 5000)
    assert reachable_samples(MeshDistance(mesh.V, mesh.F), P, Nrm, radius_mm=R, scallop_mm=H).all()


# --------------------------------------------------------------------------- reach


def test_concave_cylinder_tighter_than_the_ball_is_unreachable(machine):
    V, F = cylinder_patch(radius=1.5, length=20.0, half_angle_deg=70.0, n_around=41,
                          n_along=41, concave=True)

    mesh = from_arrays(V, F, name="groove")
    P, Nrm, _ = surface_samples(mesh.V, mesh.F, mesh.vertex_normals, 5000)
    ok = reachable_samples(MeshDistance(mesh.V, mesh.F), P, Nrm, radius_mm=R, scallop_mm=H)
    assert ok.mean() < 0.05
    # The same pipe with a radius larger than the ball is reachable.
    V2, F2 = cylinder_patch(radius=6.0, length=20.0, half_angle_deg=40.0, concave=True)
    mesh2 = from_arrays(V2, F2, name="pipe")
    P2, N2, _ = surface_samples(mesh2.V, mesh2.F, mesh2.vertex_normals, 5000)
    assert reachable_samples(MeshDistance(mesh2.V, mesh2.F), P2, N2, radius_mm=R, scallop_mm=H).all()


def test_narrow_groove_is_unreachable():
    V, F = height_field(lambda x, y: -3.0 * np.exp(-(x / 0.5) ** 2), (-10, 10), (-10, 10),
                        161, 41)

    mesh = from_arrays(V, F, name="groove")
    P, Nrm, _ = surface_samples(mesh.V, mesh.F, mesh.vertex_normals, 20000)
    ok = reachable_samples(MeshDistance(mesh.V, mesh.F), P, Nrm, radius_mm=R, scallop_mm=H)
    bottom = np.abs(P[:, 0]) < 0.3
    flat = np.abs(P[:, 0]) > 5.0
    assert not ok[bottom].any()
    assert ok[flat].all()


# --------------------------------------------------------------------------- rapids, limits


def test_rapid_through_the_part_is_counted(flat, machine):
    V, F, N = flat
    J, rapid, _ = zigzag(1.0)
    above = np.array([[-5.0, 3.0, 20.0, 0, 0], [5.0, 3.0, 20.0, 0, 0]])
    through = np.array([[-5.0, 3.0, -1.0, 0, 0], [5.0, 3.0, -1.0, 0, 0], [5.0, 3.0, 20.0, 0, 0]])
    J2 = np.concatenate([J, above, through])
    r2 = np.concatenate([rapid, [True, True, True, True, True]])
    res = verify_moves(V, F, N, J2, r2, tool=TOOL, machine=machine, samples=2000)
    # rapids: end of the zigzag -> above (clear), above -> above (clear),
    # above -> plunge into the part, the pass through it, the retract out of it.
    assert res.rapid_contacts == 3
    res_clear = verify_moves(V, F, N, np.concatenate([J, above]),
                             np.concatenate([rapid, [True, True]]), tool=TOOL, machine=machine,
                             samples=2000)
    assert res_clear.rapid_contacts == 0


def test_shank_contact_on_a_rapid_counts(flat, machine):
    """The ball clears the plane by 0.5 mm, but the axis points 10 deg below horizontal."""
    V, F, N = flat
    a, c = 100.0, 0.0
    t = np.array([0.0, math.sin(math.radians(a)), math.cos(math.radians(a))])
    centre = np.array([[-3.0, 0.0, R + 0.5], [3.0, 0.0, R + 0.5]])
    J = np.column_stack([rx_rz(np.full(2, a), np.full(2, c), centre - R * t), [a, a], [c, c]])
    long = ToolConfig(radius_mm=R, scallop_mm=H, shank_length_mm=30.0, shank_diameter_mm=4.0)
    res = verify_moves(V, F, N, J, np.array([True, True]), tool=long, machine=machine,
                       samples=1000)
    assert res.rapid_contacts == 2  # arriving at the first point, and the pass
    # A short shank (its end 2.5 mm up the axis, 0.43 mm lower) stays clear.
    short = ToolConfig(radius_mm=R, scallop_mm=H, shank_length_mm=2.5, shank_diameter_mm=4.0)
    res = verify_moves(V, F, N, J, np.array([True, True]), tool=short, machine=machine,
                       samples=1000)
    assert res.rapid_contacts == 0


def test_tilt_beyond_the_limit_is_counted(flat, machine):
    V, F, N = flat
    J, rapid, _ = zigzag(1.0)
    J = J.copy()
    J[10:13, 3] = 130.0
    J[20, 3] = -125.0
    res = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=2000)
    assert res.a_limit_violations == 4


# --------------------------------------------------------------------------- building blocks


def test_ray_capsule_entry_matches_brute_force():
    rng = np.random.default_rng(3)
    m, k = 150, 25
    P = rng.uniform(-3, 3, (m, 3))
    Nrm = rng.normal(size=(m, 3))
    Nrm /= np.linalg.norm(Nrm, axis=1)[:, None]
    A = rng.uniform(-3, 3, (k, 3))
    B = A + rng.uniform(-0.5, 0.5, (k, 3))
    r, tmin, tmax = 0.8, -1.0, 1.5
    got = residual_heights(P, Nrm, A, B, radius_mm=r, t_min_mm=tmin, t_max_mm=tmax)
    t = np.linspace(tmin, tmax, 1501)
    Q = P[:, None, :] + t[None, :, None] * Nrm[:, None, :]          # (m, T, 3)
    d = B - A
    w = Q[:, :, None, :] - A[None, None, :, :]                     # (m, T, k, 3)
    s = np.clip((w * d).sum(-1) / (d * d).sum(-1), 0, 1)
    dist = np.linalg.norm(w - s[..., None] * d, axis=-1).min(axis=2)  # (m, T)
    inside = dist <= r
    want = np.where(inside.any(1), t[np.argmax(inside, axis=1)], np.inf)
    fin = np.isfinite(want)
    assert 0.2 < fin.mean() < 0.9
    assert (np.isfinite(got) == fin).mean() > 0.99  # grazing rays may differ by a grid step
    both = fin & np.isfinite(got)
    assert np.abs(got[both] - want[both]).max() <= (t[1] - t[0]) + 1e-9
    # A window floor per sample gives what each sample's own floor gives alone.
    lows = rng.uniform(-1.0, 0.0, m)
    per = residual_heights(P, Nrm, A, B, radius_mm=r, t_min_mm=lows, t_max_mm=tmax)
    one = np.array([residual_heights(P[i:i + 1], Nrm[i:i + 1], A, B, radius_mm=r,
                                     t_min_mm=float(lows[i]), t_max_mm=tmax)[0]
                    for i in range(m)])
    np.testing.assert_array_equal(per, one)
    assert not np.array_equal(per, got)


def test_samples_are_area_uniform_and_on_the_surface():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 0], [0, 3, 0]], float)
    F = np.array([[0, 1, 2], [0, 3, 4]], np.int64)  # areas 0.5 and 4.5 (overlapping)
    N = np.tile([0.0, 0.0, 1.0], (5, 1))
    P, Nrm, face = surface_samples(V, F, N, 10000, seed=1)
    assert abs(len(P) - 10000) <= 2
    assert abs(np.mean(face == 0) - 0.1) < 0.002
    assert np.all(P[:, 2] == 0) and np.all(P[:, :2] >= -1e-12)
    assert np.all(P[face == 0, :2].sum(1) <= 1 + 1e-12)
    np.testing.assert_allclose(Nrm, np.tile([0, 0, 1.0], (len(P), 1)))


def test_boundary_band_is_excluded(flat, machine):
    V, F, _ = flat
    P = np.random.default_rng(0).uniform(-10, 10, (5000, 3)) * [1, 1, 0]
    d = boundary_distance(V, F, P, upper_mm=R)
    want = np.minimum(10 - np.abs(P[:, :2]).max(axis=1), R)
    # Densified at spacing R / 40: never below the true distance, above by at most the
    # half-spacing's Pythagorean excess.
    assert np.all(d >= want - 1e-12)
    assert np.all(d <= np.sqrt(want**2 + (R / 80) ** 2) + 1e-12)
    assert np.all((d >= R) == (want >= R))


def test_no_counted_sample_is_no_pass(machine):
    """A strip narrower than 2r has no sample r from its boundary: the fractions read 100 %
    on nothing, which must not pass."""
    V, F, N = flat_strip(width=2.0)
    J, rapid, _ = zigzag(1.0, half=15.0)
    res = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=5000)
    assert res.counted_samples == 0 and res.judged_samples == 0
    assert res.scallop_ok_fraction == 1.0 and res.max_gouge_mm < 1e-9   # the empty verdict
    assert not res.passed
    assert "only 0 of" in res.evidence_problem and "boundary" in res.evidence_problem
    # A ball as wide as the part: the same on the 20 mm plane.
    V, F, N = plane(20.0, 21)[0], plane(20.0, 21)[1], np.tile([0.0, 0.0, 1.0], (441, 1))
    big = ToolConfig(radius_mm=40.0, scallop_mm=H)
    res = verify_moves(V, F, N, J, rapid, tool=big, machine=machine, samples=5000)
    assert res.counted_samples == 0 and not res.passed


def test_too_few_judged_samples_is_no_pass(flat, machine):
    """Below 200 judged samples, or 1 % of those drawn, there is no verdict."""
    V, F, N = flat
    J, rapid, _ = zigzag(1.0)
    # 64 % of a 20 mm plane lies 2 mm inside its edges: 1000 samples give ~640.
    assert verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=1000).passed
    few = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=250)
    assert 0 < few.judged_samples < 200 and not few.passed
    assert few.evidence_problem is not None
    # A strip whose counted band is below 1 % of the samples drawn.
    V, F, N = flat_strip(width=4.04)
    J, rapid, _ = zigzag(1.0, half=15.0)
    res = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=40000)
    assert 200 <= res.judged_samples < 400 and not res.passed
    assert "fewer than the 400" in res.evidence_problem


def test_subdivision_follows_the_joint_space_path(machine):
    """Sub-points keep the ball-centre chord within the tolerance of the curved path."""
    j0 = np.array([[10.0, -20.0, 30.0, 0.0, 0.0], [5.0, 5.0, 5.0, 10.0, -40.0]])
    j1 = np.array([[12.0, -18.0, 29.0, 35.0, 90.0], [5.0, 5.0, 5.0, 12.0, -38.0]])
    tol = 0.002
    move, J = subdivide_moves(machine, j0, j1, radius_mm=R, tol_mm=tol, max_piece_mm=0.5)
    c, _ = ball_centres(machine, J, R)
    same = move[1:] == move[:-1]
    mid_j = 0.5 * (J[:-1] + J[1:])[same]
    mid_c, _ = ball_centres(machine, mid_j, R)
    chord = 0.5 * (c[:-1] + c[1:])[same]
    assert np.linalg.norm(mid_c - chord, axis=1).max() <= tol
    assert np.linalg.norm(c[1:] - c[:-1], axis=1)[same].max() <= 0.5 + 1e-9


def test_json_has_exactly_the_spec_keys(flat, machine):
    V, F, N = flat
    J, rapid, _ = zigzag(1.0)
    res = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=1000)
    js = res.to_json()
    assert list(js) == ["max_scallop_mm", "scallop_ok_fraction", "reachable_fraction",
                        "uncut_fraction", "max_gouge_mm", "gouge_fraction", "rapid_contacts",
                        "a_limit_violations", "samples", "time_s"]
    json.dumps(js)
    assert isinstance(js["samples"], int) and js["samples"] == len(res.points)
    assert isinstance(res, VerifyResult) and res.passed


# --------------------------------------------------------------------------- end to end


def flat_program(machine, s: float = 1.0, dz: float = 0.0):
    """A G-code zigzag over the 20 x 20 plane written by gcode.write_program."""
    J, _, ys = zigzag(s, z=dz)
    link = np.zeros(len(J), np.int8)
    link[0] = 2
    link[1:][np.diff(J[:, 1]) != 0] = 1  # step over to the next pass along the surface
    return write_program(J, 20.0, link, machine=machine, safe_z_mm=20.0), ys


def test_end_to_end_through_gcode(flat, machine):
    V, F, _ = flat
    mesh = from_arrays(V, F, name="plane")
    text, _ = flat_program(machine, 1.2)
    assert len(read_program(text, machine)) > 100
    res = verify_program(mesh, text, tool=TOOL, machine=machine, samples=20000)
    exact = R - math.sqrt(R * R - 0.36)
    assert res.max_scallop_mm == pytest.approx(exact, rel=0.05)
    assert res.max_gouge_mm < 1e-3
    assert res.rapid_contacts == 0 and res.a_limit_violations == 0
    assert res.passed


def _stl(tmp_path, V, F):
    path = tmp_path / "surface.stl"
    write_stl(from_arrays(V, F, name="plane"), path)
    return path


def test_cli_writes_json_and_png(tmp_path, flat, machine, capsys):
    V, F, _ = flat
    stl = _stl(tmp_path, V, F)
    text, _ = flat_program(machine, 1.2, dz=-0.05)
    nc = tmp_path / "toolpath.nc"
    nc.write_text(text)
    out = tmp_path / "out"
    rc = main(["verify", str(stl), str(nc), "--out", str(out), "--json", "--samples", "20000"])
    assert rc == 3      # a 0.05 mm gouge: FAIL, and the files written all the same
    js = json.loads(capsys.readouterr().out)
    assert js == json.loads((out / "verify.json").read_text()) | {"time_s": js["time_s"]}
    assert js["max_gouge_mm"] == pytest.approx(0.05, abs=0.005)
    assert (out / "scallop.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["verify", str(stl), str(nc), "--samples", "5000"]) == 3
    assert "FAIL" in capsys.readouterr().out
    ok, _ = flat_program(machine, 1.2)
    nc.write_text(ok)
    assert main(["verify", str(stl), str(nc), "--samples", "5000"]) == 0
    assert "PASS" in capsys.readouterr().out


def test_cli_bad_input_exits_2_with_one_line(tmp_path, flat, capsys):
    V, F, _ = flat
    stl = _stl(tmp_path, V, F)
    assert main(["verify", str(stl), str(tmp_path / "missing.nc")]) == 2
    err = capsys.readouterr().err.strip()
    assert "missing.nc" in err and len(err.splitlines()) == 1
    bad = tmp_path / "bad.nc"
    bad.write_text("G21 G90\nG1 X1 Y2 Z3 A0 C0 F100\nG2 X5 Y5 I1 J1\nM30\n")
    assert main(["verify", str(stl), str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "bad.nc" in err and len(err.splitlines()) == 1
    assert main(["verify", str(stl), str(bad), "--samples", "0"]) == 2
    assert "--samples" in capsys.readouterr().err


def test_cli_named_pipes_are_refused_not_read(tmp_path, flat, machine, capsys):
    """A FIFO as the program, the mesh or the machine file would block the read forever."""
    import os
    import signal

    V, F, _ = flat
    stl = _stl(tmp_path, V, F)
    text, _ = flat_program(machine, 1.2)
    nc = tmp_path / "toolpath.nc"
    nc.write_text(text)
    fifos = {name: tmp_path / name for name in ("fifo.nc", "fifo.stl", "fifo.toml")}
    for f in fifos.values():
        os.mkfifo(f)

    def hung(*_):
        raise TimeoutError("the command blocked on a named pipe")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(120)
    try:
        for argv, name in ((["verify", str(stl), str(fifos["fifo.nc"])], "fifo.nc"),
                           (["verify", str(fifos["fifo.stl"]), str(nc)], "fifo.stl"),
                           (["verify", str(stl), str(nc), "--machine", str(fifos["fifo.toml"])],
                            "fifo.toml")):
            assert main(argv + ["--samples", "5000"]) == 2, name
            captured = capsys.readouterr()
            err = captured.err.strip().splitlines()
            assert len(err) == 1 and name in err[0] and "not a regular file" in err[0], err
            assert captured.out == ""
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_cli_verify_without_evidence_fails_and_says_why(tmp_path, flat, machine, capsys):
    V, F, _ = flat
    stl = _stl(tmp_path, V, F)
    text, _ = flat_program(machine, 1.2)
    nc = tmp_path / "toolpath.nc"
    nc.write_text(text)
    assert main(["verify", str(stl), str(nc), "--samples", "5000", "--tool-radius", "40"]) == 3
    out = capsys.readouterr().out
    assert "verdict: FAIL" in out
    why = [ln for ln in out.splitlines() if "no verdict" in ln]
    assert len(why) == 1 and "only 0 of" in why[0]
    assert main(["verify", str(stl), str(nc), "--samples", "5000", "--tool-radius", "40",
                 "--json"]) == 3
    captured = capsys.readouterr()
    assert json.loads(captured.out)["samples"] > 0
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "toolpath.nc" in err[0] and "no verdict" in err[0]


def test_boundary_distance_face_filter_changes_nothing():
    V, F = cylinder_patch(radius=5.0, length=12.0, half_angle_deg=80.0, n_around=31, n_along=25)
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    P, _, face = surface_samples(V, F, N, 20000, seed=2)
    full = boundary_distance(V, F, P, upper_mm=R)
    fast = boundary_distance(V, F, P, upper_mm=R, face=face)
    np.testing.assert_array_equal(full, fast)
    assert 0.1 < np.mean(full < R) < 0.9


def _sheet(z0: float, up: bool):
    V, F = plane(20.0, 21)
    V = V + [0.0, 0.0, z0]
    if not up:
        F = F[:, ::-1]
    return V, F, np.tile([0.0, 0.0, 1.0 if up else -1.0], (len(V), 1))


def _two_sheets(gap: float):
    """A wall ``gap`` thick: the machined face at z = 0 and its far side at z = -gap (facing
    down), as the two sides of a thin ear or fin."""
    Vt, Ft, Nt = _sheet(0.0, True)
    Vb, Fb, Nb = _sheet(-gap, False)
    return np.vstack([Vt, Vb]), np.vstack([Ft, Fb + len(Vt)]), np.vstack([Nt, Nb])


def test_ball_behind_a_thin_wall_is_no_gouge(machine):
    """Cutting the top of a 0.6 mm wall: the ball lies within r/2 above the far side's
    samples but outside the part; no gouge. The same program 0.05 mm deep gouges 0.05 mm."""
    V, F, N = _two_sheets(0.6)
    J, rapid, _ = zigzag(1.0)
    res = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=40000)
    assert res.max_gouge_mm < 1e-6 and res.gouge_fraction == 0.0
    top = res.counted & (res.points[:, 2] > -0.3)
    exact = R - math.sqrt(R * R - 0.25)
    assert res.residual[top].max() == pytest.approx(exact, rel=0.05)
    J, rapid, _ = zigzag(1.0, z=-0.05)
    deep = verify_moves(V, F, N, J, rapid, tool=TOOL, machine=machine, samples=40000)
    assert deep.max_gouge_mm == pytest.approx(0.05, abs=0.005)
    bottom = deep.counted & (deep.points[:, 2] < -0.3)
    assert np.all(~np.isfinite(deep.residual[bottom]) | (deep.residual[bottom] >= -1e-9))
    t = wall_thickness(V, F, deep.points[:50], deep.normals[:50], upper_mm=2.0)
    assert np.allclose(t, 0.6, atol=1e-6)


def test_judged_samples_are_computed_once_per_mesh_and_equal_a_fresh_computation():
    """The program-independent part of a verification (samples, boundary band, reach) is kept
    per mesh: a second call hands back the very arrays, read-only, equal to computing them
    again; another seed, ball or normal field gets its own."""
    V, F = sphere_cap(30.0, 35.0, n_rings=24)
    mesh = from_arrays(V, F, name="cap")
    N = mesh.vertex_normals
    tree = MeshDistance(mesh.V, mesh.F)
    first = judged_samples(mesh.V, mesh.F, N, 5000, seed=3, radius_mm=R, scallop_mm=H, tree=tree)
    again = judged_samples(mesh.V, mesh.F, N, 5000, seed=3, radius_mm=R, scallop_mm=H)
    assert all(a is b for a, b in zip(first, again))
    assert not any(a.flags.writeable for a in first)
    P, Nrm, face = surface_samples(mesh.V, mesh.F, N, 5000, seed=3)
    counted = boundary_distance(mesh.V, mesh.F, P, upper_mm=R, face=face) >= R
    reach = reachable_samples(tree, P, Nrm, radius_mm=R, scallop_mm=H)
    for got, want in zip(first, (P, Nrm, counted, reach)):
        np.testing.assert_array_equal(got, want)
    other = judged_samples(mesh.V, mesh.F, N, 5000, seed=4, radius_mm=R, scallop_mm=H)
    assert not np.array_equal(other[0], first[0])
    bigger = judged_samples(mesh.V, mesh.F, N, 5000, seed=3, radius_mm=2 * R, scallop_mm=H)
    assert bigger[2].sum() < first[2].sum()        # a wider boundary band counts fewer
    flipped = judged_samples(mesh.V, mesh.F, -N, 5000, seed=3, radius_mm=R, scallop_mm=H)
    np.testing.assert_array_equal(flipped[1], -first[1])
