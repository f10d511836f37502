"""Kinematics: machine files, FK(IK) round trips, branch choice, C unwrapping, singular cone."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from ofdpath.machine.ik import (
    LIMIT_PENALTY, branch_joints, c_candidates, choose_branch, compose_maps, fk, ik, ik_checked,
    ik_pointwise, machine_coords, part_coords, prefix_scan, tool_axis, top_z, top_z_over_turns,
    wrap_deg,
)
from ofdpath.machine.machines import Machine, builtin_machines, load_machine
from ofdpath.machine.refine import refine_path
from ofdpath.machine.taut import taut_string, taut_vertices
from ofdpath.errors import MachineError


def _machine(kind="xyzac-trt", offset=(0.0, 0.0, 0.0), tilt=(-120.0, 120.0), cone=0.01):
    return Machine(name=f"test-{kind}", kind=kind, pivot_offset_mm=offset,
                     tilt_limits_deg=tilt, singular_cone_deg=cone)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rot(kind, tilt, c):
    """Reference rotation matrix R_tilt · Rz(C) (degrees), built independently."""
    a, g = np.radians(tilt), np.radians(c)
    rz = np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])
    if kind == "xyzac-trt":
        rt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    else:
        rt = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return rt @ rz


# --------------------------------------------------------------------------- machine files

def test_builtin_machines_load():
    names = builtin_machines()
    assert {"haas-vf2tr", "xyzbc-trt"} <= set(names)
    m = load_machine("haas-vf2tr")
    assert m.kind == "xyzac-trt" and m.axis_names == ("X", "Y", "Z", "A", "C")
    np.testing.assert_array_equal(m.vmax, [275, 275, 275, 100, 150])
    np.testing.assert_array_equal(m.amax, [5000, 5000, 5000, 1000, 1000])
    assert m.tilt_limits_deg == (-120.0, 120.0)
    np.testing.assert_array_equal(m.pivot_offset_mm, 0.0)
    b = load_machine("xyzbc-trt")
    assert b.axis_names == ("X", "Y", "Z", "B", "C") and b.tilt_name == "B"


def test_load_machine_from_path(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text('kind = "xyzbc-trt"\nvelocity_max = [1, 2, 3, 4, 5]\n'
                 'acceleration_max = [10, 20, 30, 40, 50]\npivot_offset_mm = [1, 2, 3]\n'
                 'tilt_limits_deg = [-30, 110]\n'
                 '[travel_mm]\nx = [-1, 1]\ny = [-2, 2]\nz = [-3, 3]\n')
    m = load_machine(str(p))
    assert m.name == "mine" and m.kind == "xyzbc-trt"
    np.testing.assert_array_equal(m.rapid, [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(m.pivot_offset_mm, [1, 2, 3])
    assert m.tilt_limits_deg == (-30.0, 110.0)
    np.testing.assert_array_equal(m.travel_mm, [[-1, 1], [-2, 2], [-3, 3]])


@pytest.mark.parametrize("text, needle", [
    ("kind = \n", "invalid TOML"),
    ('kind = "xyzac-trt"\n', "missing key"),
    ('kind = "xyzzy"\nvelocity_max = [1,1,1,1,1]\nacceleration_max = [1,1,1,1,1]\n', "kind"),
    ('kind = "xyzac-trt"\nvelocity_max = [1,1,0,1,1]\nacceleration_max = [1,1,1,1,1]\n',
     "positive"),
    ('kind = "xyzac-trt"\nvelocity_max = [1,1,1,1]\nacceleration_max = [1,1,1,1,1]\n', "5"),
    ('kind = "xyzac-trt"\nvelocity_max = [1,1,1,1,1]\nacceleration_max = [1,1,1,1,1]\n'
     'tilt_limits_deg = [10, -10]\n', "tilt_limits_deg"),
    ('kind = "xyzac-trt"\nvelocity_max = [1,1,1,1,1]\nacceleration_max = [1,1,1,1,1]\n'
     'speeed = 3\n', "unknown key"),
])
def test_bad_machine_files(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(MachineError) as exc:
        load_machine(str(p))
    msg = str(exc.value)
    assert str(p) in msg and needle in msg and "\n" not in msg


def test_unknown_and_unreadable_machine(tmp_path):
    with pytest.raises(MachineError, match="unknown machine 'nope'"):
        load_machine("nope")
    with pytest.raises(MachineError, match="cannot read"):
        load_machine(str(tmp_path / "missing.toml"))
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00kind")
    with pytest.raises(MachineError, match="bin.toml"):
        load_machine(str(p))


# --------------------------------------------------------------------------- conventions

@pytest.mark.parametrize("kind", ["xyzac-trt", "xyzbc-trt"])
def test_convention_matches_rotation_matrices(kind):
    """m = R_tilt Rz(C) (p - o) + o, and the tool axis is R^T ẑ (SPEC §4)."""
    rng = np.random.default_rng(1)
    off = rng.normal(size=3) * 20
    m = _machine(kind, offset=off)
    j = np.column_stack([rng.normal(size=(20, 3)) * 50, rng.uniform(-120, 120, 20),
                         rng.uniform(-720, 720, 20)])
    p = rng.normal(size=(20, 3)) * 30
    got = machine_coords(m, p, j)
    for i in range(20):
        R = _rot(kind, j[i, 3], j[i, 4])
        np.testing.assert_allclose(got[i], R @ (p[i] - off) + off, atol=1e-12)
        np.testing.assert_allclose(tool_axis(m, j[i:i + 1])[0], R.T @ [0, 0, 1], atol=1e-15)
    if kind == "xyzac-trt":
        a, c = np.radians(j[:, 3]), np.radians(j[:, 4])
        np.testing.assert_allclose(
            tool_axis(m, j), np.column_stack([np.sin(a) * np.sin(c), np.sin(a) * np.cos(c),
                                                np.cos(a)]), atol=1e-15)
    np.testing.assert_allclose(part_coords(m, got, j), p, atol=1e-12)


# --------------------------------------------------------------------------- round trips

def _random_axes(rng, n, min_polar_deg=0.5, max_polar_deg=119.0):
    polar = np.radians(rng.uniform(min_polar_deg, max_polar_deg, n))
    az = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az), np.cos(polar)])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["xyzac-trt", "xyzbc-trt"]),
       offset=st.tuples(*[st.floats(-200, 200)] * 3), n=st.integers(1, 40))
def test_fk_ik_round_trip_random_poses(seed, kind, offset, n):
    rng = np.random.default_rng(seed)
    m = _machine(kind, offset=offset)
    tip = rng.normal(size=(n, 3)) * 100
    axis = _random_axes(rng, n)
    for joints in (ik(m, tip, axis), ik_pointwise(m, tip, axis),
                   ik_pointwise(m, tip, axis, ref=rng.uniform(-400, 400, (n, 5)))):
        t2, a2 = fk(m, joints)
        np.testing.assert_allclose(t2, tip, atol=1e-9)
        np.testing.assert_allclose(a2, axis, atol=1e-9)
        lo, hi = m.tilt_limits_deg
        assert ((joints[:, 3] >= lo) & (joints[:, 3] <= hi)).all()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["xyzac-trt", "xyzbc-trt"]),
       offset=st.tuples(*[st.floats(-100, 100)] * 3))
def test_ik_fk_round_trip_joints(seed, kind, offset):
    """IK(FK(joints)) gives back the same pose (maybe on the other branch / another turn)."""
    rng = np.random.default_rng(seed)
    m = _machine(kind, offset=offset)
    j = np.column_stack([rng.normal(size=(30, 3)) * 80, rng.uniform(1, 119, 30) *
                         rng.choice([-1, 1], 30), rng.uniform(-1000, 1000, 30)])
    tip, axis = fk(m, j)
    j2 = ik_pointwise(m, tip, axis, ref=j)
    np.testing.assert_allclose(j2, j, atol=1e-8)  # nearest the reference = the same joints


def test_smooth_path_is_continuous():
    m = _machine()
    s = np.linspace(0, 8 * np.pi, 5000)
    axis = _unit(np.column_stack([0.6 * np.sin(s), 0.6 * np.cos(3 * s), np.ones_like(s)]))
    tip = np.column_stack([s, np.sin(s), np.cos(s)]) * 10
    j = ik(m, tip, axis)
    t2, a2 = fk(m, j)
    np.testing.assert_allclose(t2, tip, atol=1e-9)
    np.testing.assert_allclose(a2, axis, atol=1e-9)
    # Axis steps are ~0.01 rad: joints must move by comparable amounts, no jumps.
    assert np.abs(np.diff(j[:, 3])).max() < 2.0
    assert np.abs(np.diff(j[:, 4])).max() < 10.0


def test_c_unwraps_across_180():
    """An axis circling around +Z at constant tilt: C grows monotonically past ±180 deg."""
    m = _machine()
    az = np.linspace(0, 6 * np.pi, 721)
    axis = np.column_stack([np.sin(0.5) * np.cos(az), np.sin(0.5) * np.sin(az),
                            np.full_like(az, np.cos(0.5))])
    j = ik(m, np.zeros((len(az), 3)), axis)
    dc = np.diff(j[:, 4])
    assert np.abs(dc).max() <= 180.0
    assert (np.sign(dc) == np.sign(dc[0])).all()
    assert abs(abs(j[-1, 4] - j[0, 4]) - 1080.0) < 1e-6
    np.testing.assert_allclose(np.abs(j[:, 3]), np.degrees(0.5), atol=1e-9)


def test_branch_flips_through_vertical_instead_of_spinning():
    """A path tilting from +Y through vertical to -Y: A changes sign, C stays put."""
    m = _machine()
    ang = np.radians(np.linspace(30, -30, 601))
    axis = np.column_stack([np.zeros_like(ang), np.sin(ang), np.cos(ang)])
    j = ik(m, np.zeros((len(ang), 3)), axis)
    assert np.ptp(j[:, 4]) < 1e-9  # C steady
    np.testing.assert_allclose(np.abs(j[:, 3]), np.abs(np.degrees(ang)), atol=1e-9)
    assert np.abs(np.diff(j[:, 3])).max() < 0.2
    _, a2 = fk(m, j)
    np.testing.assert_allclose(a2, axis, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_no_c_step_over_180(seed):
    rng = np.random.default_rng(seed)
    m = _machine()
    axis = _random_axes(rng, 200, min_polar_deg=0.0, max_polar_deg=90.0)
    j = ik(m, rng.normal(size=(200, 3)), axis)
    assert np.abs(np.diff(j[:, 4])).max() <= 180.0 + 1e-9


def test_singular_cone_holds_c():
    """Inside the cone around +Z the C angle is held; noise there does not spin the table."""
    m = _machine(cone=0.5)
    rng = np.random.default_rng(3)
    n = 300
    axis = np.tile([0.0, 0.0, 1.0], (n, 1))
    axis[:100] = _unit([np.sin(0.3), 0.0, np.cos(0.3)])  # defined, C = 90 for xyzac
    axis[100:200, :2] = rng.normal(size=(100, 2)) * 1e-3  # noisy, within the cone
    axis = _unit(axis)
    axis[200:] = _unit([0.0, np.sin(0.3), np.cos(0.3)])  # defined, C = 0
    r = 2.0
    tip = rng.normal(size=(n, 3))
    j = ik(m, tip, axis, tool_radius_mm=r)
    np.testing.assert_allclose(j[100:200, 4], j[99, 4], atol=1e-12)  # held
    t2, a2 = fk(m, j)
    err = np.degrees(np.arccos(np.clip((a2 * axis).sum(1), -1, 1)))
    assert err.max() <= 0.5 + 1e-9
    np.testing.assert_allclose(t2 + r * a2, tip + r * axis, atol=1e-9)  # ball centre exact
    assert np.abs(np.diff(j[:, 4])).max() <= 90.0 + 1e-9
    # A path that starts inside the cone takes the next defined C.
    j2 = ik(m, tip[100:], axis[100:])
    np.testing.assert_allclose(j2[:100, 4], j2[100, 4], atol=1e-12)


def test_all_vertical_path():
    m = _machine()
    j = ik(m, np.zeros((5, 3)), np.tile([0, 0, 1.0], (5, 1)))
    np.testing.assert_array_equal(j[:, 3:], 0.0)


def test_unreachable_detected():
    m = _machine(tilt=(-120.0, 120.0))
    axis = _unit([[0, 0.5, 1], [0, 1, -0.9], [0, 0.5, 1]])  # middle one: 138 deg from +Z
    j, ok = ik_checked(m, np.zeros((3, 3)), axis)
    assert ok.tolist() == [True, False, True]
    with pytest.raises(MachineError, match="index 1"):
        ik(m, np.zeros((3, 3)), axis)


def test_asymmetric_limits_choose_feasible_branch():
    """Tilt limits [-30, 120]: a 60 deg tilt must use the positive branch everywhere."""
    m = _machine(tilt=(-30.0, 120.0))
    s = np.linspace(0, 1, 200)
    ang = np.radians(60.0)
    az = np.pi * s  # azimuth sweeps 180 deg
    axis = np.column_stack([np.sin(ang) * np.cos(az), np.sin(ang) * np.sin(az),
                            np.full_like(s, np.cos(ang))])
    j, ok = ik_checked(m, np.zeros((200, 3)), axis)
    assert ok.all() and (j[:, 3] > 0).all()
    _, a2 = fk(m, j)
    np.testing.assert_allclose(a2, axis, atol=1e-9)


def test_travel_limits_flagged():
    m = Machine(name="small", travel_mm=[[-10, 10], [-10, 10], [-10, 10]])
    tip = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0]])
    _, ok = ik_checked(m, tip, np.tile([0, 0, 1.0], (2, 1)))
    assert ok.tolist() == [True, False]


def _viterbi_reference(cand, bad, machine):
    """Plain sequential 2-state Viterbi with the same costs (the test oracle)."""
    n = len(cand[0])
    u = [b * LIMIT_PENALTY + (1e-9 if s else 0.0) for s, b in enumerate(bad)]
    vt, vc = machine.vmax[3], machine.vmax[4]
    cost = np.array([u[0][0], u[1][0]])
    back = np.zeros((n, 2), int)
    for i in range(1, n):
        new = np.empty(2)
        for t in range(2):
            opts = [cost[s] + abs(cand[t][i, 3] - cand[s][i - 1, 3]) / vt
                    + abs(wrap_deg(cand[t][i, 4] - cand[s][i - 1, 4])) / vc + u[t][i]
                    for s in range(2)]
            back[i, t] = int(np.argmin(opts))
            new[t] = min(opts)
        cost = new
    return cost.min()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 70),
       lo=st.sampled_from([-120.0, -40.0, -5.0]))
def test_branch_choice_is_optimal(seed, n, lo):
    """The scan-based choice reaches the optimal cost of a sequential Viterbi."""
    rng = np.random.default_rng(seed)
    m = _machine(tilt=(lo, 120.0))
    axis = _random_axes(rng, n, 0.0, 100.0)
    c0, _, _ = c_candidates(m, axis, m.singular_cone_deg, None)
    cand, bad = branch_joints(m, np.zeros((n, 3)), axis, c0, 0.0)
    state = choose_branch(cand, bad, m)
    u = [b * LIMIT_PENALTY + (1e-9 if s else 0.0) for s, b in enumerate(bad)]
    pick = [cand[s][i] for i, s in enumerate(state)]
    total = sum(u[s][i] for i, s in enumerate(state))
    for i in range(1, n):
        total += (abs(pick[i][3] - pick[i - 1][3]) / m.vmax[3]
                  + abs(wrap_deg(pick[i][4] - pick[i - 1][4])) / m.vmax[4])
    assert total == pytest.approx(_viterbi_reference(cand, bad, m), rel=1e-9, abs=1e-9)


def test_scan_matches_sequential():
    rng = np.random.default_rng(0)
    for n in list(range(1, 12)) + [37, 64, 100]:
        x = rng.integers(0, 2, size=(2, n)).astype(np.int8)
        got = prefix_scan((x[0], x[1]), compose_maps)
        acc = (x[0][:1], x[1][:1])
        ref = [acc]
        for i in range(1, n):
            acc = compose_maps(acc, (x[0][i:i + 1], x[1][i:i + 1]))
            ref.append(acc)
        np.testing.assert_array_equal(got[0], [r[0][0] for r in ref])
        np.testing.assert_array_equal(got[1], [r[1][0] for r in ref])


def test_pointwise_follows_reference():
    m = _machine()
    axis = _unit([[0.0, 0.5, 1.0]] * 3)  # C = 0, A = +26.6 or A = -26.6, C = 180
    ref = np.array([[0, 0, 0, -20.0, 175.0], [0, 0, 0, 20.0, 715.0], [0, 0, 0, 0.0, -360.0]])
    j = ik_pointwise(m, np.zeros((3, 3)), axis, ref=ref)
    np.testing.assert_allclose(j[:, 3], [-26.565051177, 26.565051177, 26.565051177], atol=1e-8)
    np.testing.assert_allclose(j[:, 4], [180.0, 720.0, -360.0], atol=1e-9)
    # Vertical axis: C is the reference C.
    jv = ik_pointwise(m, np.zeros((1, 3)), [[0, 0, 1.0]], ref=[[0, 0, 0, 5, 400.0]])
    np.testing.assert_allclose(jv[0, 3:], [0.0, 400.0], atol=1e-12)


def test_c_start():
    m = _machine()
    j = ik(m, np.zeros((2, 3)), _unit([[0.0, 0.5, 1.0]] * 2), c_start_deg=725.0)
    np.testing.assert_allclose(j[:, 4], 720.0, atol=1e-9)


def test_bad_shapes():
    m = _machine()
    with pytest.raises(ValueError):
        ik(m, np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError):
        ik(m, np.zeros((1, 3)), np.zeros((1, 3)))


def test_machine_validation():
    with pytest.raises(MachineError, match="kind"):
        Machine(name="x", kind="xyz")
    with pytest.raises(MachineError, match="amax"):
        Machine(name="x", amax=(1, 1, 1, 1, -1))
    m = Machine(name="x")
    assert not m.vmax.flags.writeable
    assert list(itertools.islice(m.axis_names, 5)) == ["X", "Y", "Z", "A", "C"]


# --------------------------------------------------------------------------- axis tolerance near A = 0

def _near_pole_path(n=600, miss=0.004, noise=0.0, seed=0):
    """A path whose axis passes ``miss`` rad beside +Z: its azimuth turns 180 deg on the way."""
    rng = np.random.default_rng(seed)
    x = np.linspace(-20, 20, n)
    axis = np.column_stack([np.full(n, miss), 0.004 * x, np.ones(n)])
    axis[:, :2] += rng.normal(size=(n, 2)) * noise
    tip = np.column_stack([x, np.full(n, 35.0), 2.0 * np.sin(x / 7)])
    return tip, _unit(axis)


@pytest.mark.parametrize("kind", ["xyzac-trt", "xyzbc-trt"])
@pytest.mark.parametrize("noise", [0.0, 2e-3])
def test_axis_tol_keeps_c_steady_near_pole_and_ball_centre_exact(kind, noise):
    m = _machine(kind)
    tip, axis = _near_pole_path(noise=noise)
    r, tol = 2.0, 1.0
    exact = ik(m, tip, axis, tool_radius_mm=r)
    j = ik(m, tip, axis, tool_radius_mm=r, axis_tol_deg=tol)
    t2, a2 = fk(m, j)
    err = np.degrees(np.arccos(np.clip((a2 * axis).sum(1), -1, 1)))
    assert err.max() <= tol + 1e-6
    np.testing.assert_allclose(t2 + r * a2, tip + r * axis, atol=1e-9)
    # No C flip: inside the tolerance cone C does not move at all, and nowhere does it jump.
    inside = np.degrees(np.arccos(axis[:, 2])) <= tol
    assert inside.any()
    dc = np.abs(np.diff(j[:, 4]))
    both_in = inside[1:] & inside[:-1]
    assert dc[both_in].max() < 1.0  # moves evenly, never a swing
    assert dc.max() < 0.5 * np.abs(np.diff(exact[:, 4])).max() + 1.0
    assert dc.max() < 5.0


def test_axis_tol_respects_retracts():
    """Runs between retracts are smoothed independently: C may differ across a link 2."""
    m = _machine()
    n = 200
    ang = np.radians(20.0)
    axis = np.tile([0.0, np.sin(ang), np.cos(ang)], (n, 1))  # C = 0
    axis[100:] = [np.sin(ang), 0.0, np.cos(ang)]  # C = 90
    link = np.zeros(n, np.int8)
    link[0] = link[100] = 2
    j = ik(m, np.zeros((n, 3)), axis, axis_tol_deg=1.0, link=link)
    _, a2 = fk(m, j)
    err = np.degrees(np.arccos(np.clip((a2 * axis).sum(1), -1, 1)))
    assert err.max() <= 1.0 + 1e-6
    assert np.ptp(j[:100, 4]) < 1e-6 and np.ptp(j[100:, 4]) < 1e-6


# --------------------------------------------------------------------------- kinematic error

def _dense_deviation(m, joints, centres, link, r, k=200):
    """Ball-centre distance from the chords, by dense FK of the joint-linear moves."""
    seg = np.flatnonzero(np.asarray(link)[1:] != 2)
    s = np.linspace(0, 1, k + 1)[1:-1]
    j0, j1 = joints[seg], joints[seg + 1]
    J = (j0[:, None] + s[None, :, None] * (j1 - j0)[:, None]).reshape(-1, 5)
    tip, ax = fk(m, J)
    c = (tip + r * ax).reshape(len(seg), len(s), 3)
    a, b = centres[seg], centres[seg + 1]
    ab = b - a
    t = np.clip(np.einsum("kij,kj->ki", c - a[:, None], ab) / (ab * ab).sum(1)[:, None], 0, 1)
    return np.linalg.norm(c - (a[:, None] + t[..., None] * ab[:, None]), axis=2).max()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), tol=st.sampled_from([0.002, 0.005, 0.02]),
       kind=st.sampled_from(["xyzac-trt", "xyzbc-trt"]))
def test_refine_path_bounds_joint_linear_deviation(seed, tol, kind):
    rng = np.random.default_rng(seed)
    m = _machine(kind, offset=tuple(rng.uniform(-50, 50, 3)))
    n, r = 120, 2.0
    s = np.linspace(0, 1, n)
    # Coarse steps with large rotary moves far from the pivot: a strong nonlinearity.
    centres = np.column_stack([80 * s - 40, 30 * np.sin(3 * s + rng.uniform(0, 6)), 10 * s + 20])
    tilt = np.radians(rng.uniform(5, 60)) * np.sin(4 * s + rng.uniform(0, 6))
    az = rng.uniform(0, 2 * np.pi) + 2.5 * s
    axis = np.column_stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    link = np.zeros(n, np.int8)
    link[0] = 2
    link[n // 2] = 2  # a retract is never refined
    j = ik(m, centres - r * axis, axis, tool_radius_mm=r)
    before = _dense_deviation(m, j, centres, link, r)
    ref = refine_path(m, j, link, tool_radius_mm=r, centres=centres, tol_mm=tol)
    c2 = ref.take(centres)
    l2 = ref.take_link(link)
    after = _dense_deviation(m, ref.joints, c2, l2, r)
    assert after <= tol
    if before > tol:
        assert ref.n_inserted > 0
    # Originals unchanged and in order; inserted points lie on their segment, link 0.
    orig = ~ref.inserted
    np.testing.assert_array_equal(ref.index[orig], np.arange(n))
    np.testing.assert_allclose(ref.joints[orig], j, atol=1e-12)
    assert (l2[ref.inserted] == 0).all() and (l2[orig] == link).all()
    assert (np.diff(ref.index) >= 0).all() and ((ref.frac > 0) & (ref.frac <= 1)).all()
    assert not np.isin(ref.index[ref.inserted], [0, n // 2]).any()
    # Each round measures only the segments a split made: the deviation it reports is that
    # of every fed segment of the result measured afresh, and the splits (n ~ sqrt(dev /
    # tol), the error quadratic in the step) need a second round at most to mop up.
    assert ref.rounds <= 3
    again = refine_path(m, ref.joints, l2, tool_radius_mm=r, centres=c2, tol_mm=tol)
    assert again.n_inserted == 0 and again.rounds == 1
    assert again.max_dev_mm == pytest.approx(ref.max_dev_mm, rel=1e-6, abs=1e-12)
    assert ref.max_dev_mm <= 0.8 * tol
    # Moves marked unsplit (a cutter turned in place, clear of the part) are left whole.
    keep = np.zeros(n, bool)
    keep[1::3] = True
    ref_u = refine_path(m, j, link, tool_radius_mm=r, centres=centres, tol_mm=tol, unsplit=keep)
    assert not np.isin(ref_u.index[ref_u.inserted], np.flatnonzero(keep)).any()
    assert ref_u.n_inserted <= ref.n_inserted
    # Ball centres of all points on the intended chords.
    tip, ax = fk(m, ref.joints)
    np.testing.assert_allclose(tip + r * ax, c2, atol=1e-9)


def test_refine_path_leaves_linear_moves_alone():
    m = _machine()
    n = 50
    j = np.column_stack([np.linspace(0, 40, n), np.zeros((n, 4))])
    ref = refine_path(m, j, np.zeros(n, int), tool_radius_mm=2.0)
    assert ref.n_inserted == 0 and ref.max_dev_mm < 1e-12
    np.testing.assert_array_equal(ref.joints, j)
    with pytest.raises(ValueError):
        refine_path(m, j, np.zeros(3, int), tool_radius_mm=2.0)


def test_axis_tol_never_pushes_tilt_past_its_limit():
    """Beyond 90 deg from +Z a C off the azimuth raises the tilt: the limit must still hold."""
    m = _machine()
    n = 300
    rng = np.random.default_rng(5)
    polar = np.radians(np.clip(119.5 + rng.normal(0, 0.4, n), 100, 119.999))
    az = np.linspace(0, np.pi, n) + rng.normal(0, 0.05, n)
    axis = np.column_stack([np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az), np.cos(polar)])
    j, ok = ik_checked(m, np.zeros((n, 3)), axis, axis_tol_deg=1.0)
    assert ok.all()
    assert np.abs(j[:, 3]).max() <= 120.0
    _, a2 = fk(m, j)
    assert np.degrees(np.arccos(np.clip((a2 * axis).sum(1), -1, 1))).max() <= 1.0 + 1e-6


def test_axis_tol_leaves_exact_points_exact():
    """The axis tolerance bends a wavering path's axes; points marked exact keep theirs
    (retract ends whose line was checked clear), and the ball centre stays exact everywhere."""
    m = _machine()
    n = 400
    s = np.linspace(0.0, 40.0, n)
    az = np.radians(4.0 * np.sin(s))            # azimuth wavering by +-4 deg at a 20 deg tilt
    t = np.radians(20.0)
    axis = np.column_stack([np.sin(t) * np.cos(az), np.sin(t) * np.sin(az), np.full(n, np.cos(t))])
    tip = np.column_stack([s, np.zeros(n), np.zeros(n)])
    r = 2.0
    pin = np.zeros(n, bool)
    pin[[0, 57, 200, n - 1]] = True
    free = ik(m, tip, axis, tool_radius_mm=r, axis_tol_deg=1.0)
    j = ik(m, tip, axis, tool_radius_mm=r, axis_tol_deg=1.0, exact=pin)
    for joints in (free, j):
        t2, a2 = fk(m, joints)
        np.testing.assert_allclose(t2 + r * a2, tip + r * axis, atol=1e-9)
    err_free = np.degrees(np.arccos(np.clip((fk(m, free)[1] * axis).sum(1), -1, 1)))
    err = np.degrees(np.arccos(np.clip((fk(m, j)[1] * axis).sum(1), -1, 1)))
    assert err_free[pin].max() > 0.2            # unpinned, the tolerance is used there
    assert err[pin].max() < 1e-6
    assert err.max() <= 1.0 + 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_taut_string_is_the_shortest_path_through_the_tube(seed):

    rng = np.random.default_rng(seed)
    n = 30
    s = np.concatenate([[0.0], np.cumsum(rng.uniform(0.1, 1.0, n - 1))])
    c = np.cumsum(rng.normal(0.0, 1.0, n))
    w = rng.uniform(0.0, 1.5, n)
    lo, hi = c - w, c + w
    y = taut_string(s, np.zeros(n, int), lo, hi, c, c)
    assert np.all(y >= lo - 1e-9) and np.all(y <= hi + 1e-9)
    assert y[0] == pytest.approx(c[0]) and y[-1] == pytest.approx(c[-1])

    def length(v):
        return float(np.sum(np.hypot(np.diff(s), np.diff(v))))

    bounds = [(c[0], c[0])] + list(zip(lo[1:-1], hi[1:-1])) + [(c[-1], c[-1])]
    ref = minimize(length, np.clip(c, lo, hi), bounds=bounds, method="L-BFGS-B",
                   options=dict(maxiter=20000, ftol=1e-15, gtol=1e-12))
    assert length(y) <= ref.fun + 1e-7
    # The least steepest slope too: no path through the tube turns slower everywhere.
    assert np.abs(np.diff(y) / np.diff(s)).max() <= np.abs(np.diff(ref.x) / np.diff(s)).max() + 1e-6


def test_taut_string_keeps_a_feasible_rate_runs_apart_and_compiled_equals_python():
    # A staircase wanted path (90 deg steps every 10 mm) in a +-50 deg tube, two runs. The
    # string's steepest slope is the least any path through the tube can keep: the largest
    # rise between two gates over their distance, max (lo_j - hi_i) / (s_j - s_i).
    s = np.linspace(0.0, 99.9, 1000)
    c = 90.0 * np.floor(s / 10.0)
    piece = (s > 50.0).astype(int)
    lo, hi = c - 50.0, c + 50.0
    y = taut_string(s, piece, lo, hi, c, c)
    rate = np.diff(y) / np.diff(s)
    for run in (0, 1):
        k = np.flatnonzero(piece == run)
        g_lo, g_hi = lo[k].copy(), hi[k].copy()
        g_lo[[0, -1]] = g_hi[[0, -1]] = c[k[[0, -1]]]
        ds = s[k][None, :] - s[k][:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            need = np.where(ds > 0, (g_lo[None, :] - g_hi[:, None]) / ds, -np.inf)
        inner = rate[k[:-1]]
        assert np.abs(inner).max() == pytest.approx(need.max(), rel=1e-6)
        assert y[k[0]] == pytest.approx(c[k[0]]) and y[k[-1]] == pytest.approx(c[k[-1]])
    # Free points (infinite bounds) are passed straight.
    lo[300:700], hi[300:700] = -np.inf, np.inf
    y2 = taut_string(s, np.zeros_like(piece), lo, hi, c, c)
    assert np.allclose(np.diff(y2[300:700], 2), 0.0, atol=1e-9)
    # The compiled kernel and its Python source give the same string.
    x = s + 1e-9 * np.arange(len(s))
    g_lo, g_hi = c - 50.0, c + 50.0
    g_lo[0] = g_hi[0] = c[0]
    g_lo[-1] = g_hi[-1] = c[-1]
    (cx, cy), (px, py) = (taut_vertices(x, g_lo, g_hi, compiled=flag) for flag in (True, False))
    assert np.allclose(cx, px) and np.allclose(cy, py)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["xyzac-trt", "xyzbc-trt"]),
       offset=st.tuples(*[st.floats(-100, 100)] * 3), k=st.integers(1, 150))
def test_top_z_is_the_highest_point_in_each_pose(seed, kind, offset, k):
    rng = np.random.default_rng(seed)
    m = _machine(kind, offset=offset)
    p = rng.normal(size=(300, 3)) * 40
    joints = np.column_stack([rng.normal(size=(k, 3)), rng.uniform(-120, 120, k),
                              rng.uniform(-720, 720, k)])
    want = np.array([machine_coords(m, p, joints[i])[:, 2].max() for i in range(k)])
    np.testing.assert_allclose(top_z(m, p, joints, chunk=7), want, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["xyzac-trt", "xyzbc-trt"]),
       offset=st.tuples(*[st.floats(-100, 100)] * 3), k=st.integers(1, 12))
def test_top_z_over_turns_bounds_every_pose_of_the_turn(seed, kind, offset, k):
    """The retract height over a table turn: at least the part's top in every pose of the
    joint-linear turn (checked every 0.01 deg), at most 2 rho sin of a step above the
    highest sampled pose; a turn that does not turn gives top_z."""
    rng = np.random.default_rng(seed)
    m = _machine(kind, offset=offset)
    p = rng.normal(size=(200, 3)) * 40
    a = np.column_stack([rng.normal(size=(k, 3)), rng.uniform(-120, 120, k),
                         rng.uniform(-360, 360, k)])
    b = a.copy()
    b[:, 3:] += rng.uniform(-40, 40, (k, 2))
    got = top_z_over_turns(m, p, a, b, step_deg=2.0)
    for i in range(k):
        n = int(np.ceil(np.abs(b[i, 3:] - a[i, 3:]).max() / 0.01)) + 1
        t = np.linspace(0.0, 1.0, n)[:, None]
        dense = top_z(m, p, a[i] + t * (b[i] - a[i])).max()
        assert got[i] >= dense - 1e-9
        rho = np.linalg.norm(p - np.asarray(m.pivot_offset_mm), axis=1).max()
        assert got[i] <= dense + rho * np.radians(4.0) + 1e-9
    np.testing.assert_allclose(top_z_over_turns(m, p, a, a), top_z(m, p, a), atol=1e-12)
