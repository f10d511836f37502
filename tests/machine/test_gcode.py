"""G-code writer and reader; every written program is checked with LinuxCNC's rs274."""

from __future__ import annotations

import pathlib
import re
import shutil
import subprocess
import tempfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ofdpath.check.controller import linuxcnc_lock
from ofdpath.machine import gcode as G
from ofdpath.machine.machines import load_machine
from ofdpath.errors import ProgramError

RS274 = shutil.which("rs274") or ("/usr/bin/rs274" if shutil.os.path.exists("/usr/bin/rs274")
                                  else None)
needs_rs274 = pytest.mark.skipif(
    RS274 is None, reason="rs274 (LinuxCNC standalone interpreter, Debian package "
                          "linuxcnc-uspace) is not installed")

HAAS = load_machine("haas-vf2tr")
BC = load_machine("xyzbc-trt")
_CANON = re.compile(r"(STRAIGHT_FEED|STRAIGHT_TRAVERSE)\(([^)]*)\)")


def run_rs274(text: str, tmp_path, name="prog.ngc"):
    """Run rs274 on a program; return (exit code, canonical moves (M, 6), feed flags, stderr)."""
    p = tmp_path / name
    p.write_text(text)
    with linuxcnc_lock():   # rs274 beside a running controller kills the controller's task
        res = subprocess.run([RS274, "-g", str(p)], stdin=subprocess.DEVNULL,
                             capture_output=True, text=True, timeout=120, cwd=tmp_path)
    moves, feed = [], []
    for kind, args in _CANON.findall(res.stdout):
        moves.append([float(v) for v in args.split(",")])
        feed.append(kind == "STRAIGHT_FEED")
    return res.returncode, np.array(moves).reshape(-1, 6), np.array(feed, bool), res.stderr


def canon_to_joints(canon: np.ndarray, machine) -> np.ndarray:
    """rs274 prints X Y Z A B C: pick our five axes."""
    tilt = 3 if machine.tilt_name == "A" else 4
    return canon[:, [0, 1, 2, tilt, 5]]


def random_path(rng, n, n_retracts=3, scale=80.0):
    j = np.column_stack([rng.normal(size=(n, 3)) * scale, rng.uniform(-110, 110, n),
                         np.cumsum(rng.uniform(-170, 170, n))])
    link = rng.choice([0, 0, 0, 1], n).astype(np.int8)
    link[0] = 2
    link[rng.choice(n, min(n_retracts, n), replace=False)] = 2
    feed = rng.uniform(0.5, 60.0, n)
    safe = float(np.abs(j[:, 2]).max() + 20)
    return j, feed, link, safe


def assert_program_shape(text):
    body = re.sub(r"\([^)]*\)", "", text)
    assert not re.search(r"\d[eE][-+]?\d", body)  # no exponents
    assert not re.search(r"[A-Z]-0(?![.\d]*[1-9])", body)  # no negative zero
    assert all(len(line) < 255 for line in text.splitlines())
    check_rs274(text)


def check_rs274(text, machine=None):
    """When rs274 is installed, every program a test writes must pass it."""
    if RS274 is None:
        return
    with tempfile.TemporaryDirectory() as d:
        rc, canon, is_feed, err = run_rs274(text, pathlib.Path(d))
    assert rc == 0, err
    if machine is not None:
        mv = G.read_program(text, machine)
        np.testing.assert_allclose(canon_to_joints(canon, machine), mv.joints, atol=1e-4)


# --------------------------------------------------------------------------- writer

def test_layout_and_header():
    j = np.array([[1, 2, 3, 10, 20], [1.5, 2, 3, 10, 20.0]])
    text = G.write_program(j, 10.0, np.array([2, 0]), machine=HAAS, safe_z_mm=50.0,
                           comments=["a (b)"], tool_number=3, spindle_rpm=9000)
    lines = text.splitlines()
    assert lines[0] == "(a [b])"
    assert lines[1] == "G21 G90 G94 G17 G40 G49"
    assert lines[2] == "T3 M6" and lines[3] == "S9000 M3"
    assert lines[-3:] == ["G0 Z50", "M5", "M30"]
    body = lines[lines.index("G0 X1 Y2 A10 C20") - 1:]
    assert body[:4] == ["G0 Z50", "G0 X1 Y2 A10 C20", "G0 Z5", "G1 Z3 F600"]
    assert body[4] == "G1 X1.5"  # modal: only what changes
    text_full = G.write_program(j, 10.0, np.array([2, 0]), machine=HAAS, safe_z_mm=50.0,
                                modal=False)
    assert "G1 X1.5 Y2 Z3 A10 C20 F600" in text_full
    assert_program_shape(text)
    assert_program_shape(text_full)


def test_bc_machine_words():
    j = np.array([[1, 2, 3, 10, 20], [1.5, 2, 3, 11, 20.0]])
    text = G.write_program(j, 10.0, np.array([2, 0]), machine=BC, safe_z_mm=50.0)
    assert "G0 X1 Y2 B10 C20" in text and " A" not in text
    assert_program_shape(text)
    mv = G.read_program(text, BC)
    np.testing.assert_allclose(mv.joints[~mv.rapid], j)
    mv2 = G.read_program(text)  # letters from the program
    assert mv2.axis_names[3] == "B"


def test_no_exponents_and_no_negative_zero():
    j = np.array([[1e-9, -1e-9, 123456.78912, 1e-12, -4e-5],
                  [-0.00004, 9.99999e7 / 10, -3e-5, -119.99999, 1e7]])
    text = G.write_program(j, np.array([1e-3, 1e5]), np.array([2, 0]), machine=HAAS,
                           safe_z_mm=2e5)
    assert_program_shape(text)
    assert "G0 X0 Y0 A0 C0\n" in text   # X Y and the table's turn: one rapid at safe Z
    assert "Z123456.7891" in text and "C10000000" in text and "F0.06\n" in text


def test_fixed_format_matches_python():
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.normal(size=500) * 10.0 ** rng.integers(-6, 7, 500),
                        [0.0, -0.0, 0.5, -0.5, 1e-5, -4.9e-5, 5e-5, 99999.99995]])
    got = [G.format_fixed(x, 4) for x in v]
    for x, s in zip(v, got):
        ref = f"{x:.4f}"
        if "." in ref:
            ref = ref.rstrip("0").rstrip(".")
        if ref == "-0":
            ref = "0"
        assert float(s) == pytest.approx(float(ref), abs=1.1e-4), (x, s, ref)
        assert "e" not in s and s != "-0"


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 60), modal=st.booleans(),
       inverse=st.booleans(), bc=st.booleans(), approach=st.sampled_from([0.0, 2.0]))
def test_read_write_round_trip(seed, n, modal, inverse, bc, approach):
    rng = np.random.default_rng(seed)
    m = BC if bc else HAAS
    j, feed, link, safe = random_path(rng, n)
    text = G.write_program(j, feed, link, machine=m, safe_z_mm=safe, modal=modal,
                           feed_mode=("inverse-time" if inverse else "units-per-minute"), approach_mm=approach)
    assert_program_shape(text)
    mv = G.read_program(text, m)
    cut = ~mv.rapid
    assert cut.sum() == n
    np.testing.assert_allclose(mv.joints[cut], j, atol=0.51e-4)
    fed = link != 2
    if not inverse:
        np.testing.assert_allclose(mv.feed_mm_s[cut][fed], feed[fed], rtol=1e-6, atol=1e-5)
    else:
        assert mv.inverse_time[cut].all()
    check_rs274(text, m)
    # Rotations and XY rapids only at safe Z; rapid descents stop at the target + approach.
    prev = np.vstack([np.zeros(5), mv.joints[:-1]])
    r = mv.rapid
    sideways = np.abs(mv.joints[:, [0, 1, 3, 4]] - prev[:, [0, 1, 3, 4]]).max(1) > 1e-9
    assert (mv.joints[r & sideways, 2] >= safe - 1e-4).all()
    assert (prev[r & sideways, 2] >= safe - 1e-4).all()
    nxt = np.flatnonzero(r[:-1] & ~r[1:])  # last rapid before each plunge
    assert (mv.joints[nxt, 2] >= mv.joints[nxt + 1, 2] - 1e-4).all()


def test_default_plunge_feed_and_explicit():
    j = np.array([[0, 0, 0, 0, 0.0], [1, 0, 0, 0, 0.0]])
    text = G.write_program(j, np.array([5.0, 10.0]), np.array([2, 0]), machine=HAAS,
                           safe_z_mm=10, plunge_feed_mm_s=2.0)
    assert "G1 Z0 F120" in text and "G1 X1 F600" in text
    assert_program_shape(text)


@pytest.mark.parametrize("kwargs, needle", [
    (dict(link=np.array([0, 0])), "link[0]"),
    (dict(safe_z_mm=1.0), "safe_z_mm"),
    (dict(feed_mm_s=np.array([1.0, 0.0])), "feed"),
])
def test_write_rejects_bad_arguments(kwargs, needle):
    args = dict(joints=np.array([[0, 0, 0, 0, 0.0], [1, 0, 0, 0, 0.0]]),
                feed_mm_s=np.array([1.0, 1.0]), link=np.array([2, 0]), machine=HAAS,
                safe_z_mm=10.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=re.escape(needle)):
        G.write_program(**args)


# --------------------------------------------------------------------------- reader

def test_reader_variants():
    text = """%
(header) ; comment
n10 g21 g90 g94
N20 G0 Z 50 (retract)
N30 G0 A10 C20 ;rotate
g1 x1 y2 z3 f600
X2
G64 P0.01
G20
G1 X1 F60
G21
G93 G1 X0 F2
M30
%
"""
    mv = G.read_program(text, HAAS)
    np.testing.assert_allclose(mv.joints[-1], [0, 2, 3, 10, 20])
    np.testing.assert_allclose(mv.joints[-2], [25.4, 2, 3, 10, 20])
    assert mv.rapid.tolist() == [True, True, False, False, False, False]
    np.testing.assert_allclose(mv.feed_mm_s[2:5], [10, 10, 25.4])
    assert mv.line.tolist() == [4, 5, 6, 7, 10, 12]
    assert mv.inverse_time.tolist() == [False] * 5 + [True]
    np.testing.assert_allclose(mv.feed_mm_s[-1], 25.4 * 2 / 60)  # 25.4 mm in 1/2 min


def test_start_joints_read_as_behind_a_rapid_to_them():
    # What the machine holds before the program: the axes the first moves leave out keep it,
    # exactly as if the program were read behind a G0 to those joints (and read once).
    text = "G21 G90 G94\nG0 Z50\nG0 X1 Y2 A10\nG93 G1 X3 C5 F2\nG94 G1 Y4 F600\n"
    j0 = np.array([7.25, -3.5, 60.0, 1.5, -12.0])
    behind = G.read_program("G0 X7.25 Y-3.5 Z60 A1.5 C-12\n" + text, HAAS)
    for start in (j0, lambda moves: j0):
        mv = G.read_program(text, HAAS, start=start)
        np.testing.assert_array_equal(mv.joints, behind.joints[1:])
        np.testing.assert_array_equal(mv.feed_mm_s, behind.feed_mm_s[1:])
        assert mv.line.tolist() == (behind.line[1:] - 1).tolist()
        assert mv.rapid.tolist() == behind.rapid[1:].tolist()
    assert mv.joints[0].tolist() == [7.25, -3.5, 50.0, 1.5, -12.0]
    seen = []
    zero = G.read_program(text, HAAS, start=lambda moves: seen.append(moves) or None)
    np.testing.assert_array_equal(zero.joints, G.read_program(text, HAAS).joints)
    assert zero.joints[0].tolist() == [0, 0, 50, 0, 0] and len(seen) == 1


@pytest.mark.parametrize("line, needle", [
    ("G2 X1 Y1 I1", "line 2: unsupported G2"),
    ("G91", "unsupported G91"),
    ("G1 X1 Q3", "Q word"),
    ("G1 X1..2 F10", "malformed"),
    ("G1 X1 (open", "parenthesis"),
    ("G1 B1 F10", "B word"),
    ("G1 X1 X2 F10", "repeated"),
    ("G93\nG1 X1", "line 3: G93 feed move without F"),
    ("G1 X1", "no feed rate"),
    ("M98 P1", "unsupported M98"),
    ("O100", "unsupported word O100"),
    ("O100 sub", "malformed"),
])
def test_reader_errors_name_the_line(line, needle):
    with pytest.raises(ProgramError) as exc:
        G.read_program("G21 G90\n" + line + "\nM30\n", HAAS, name="p.ngc")
    assert needle in str(exc.value) and str(exc.value).startswith("p.ngc: line")


_PIECES = ["G0", "G1", "G01", " X1.5", " X-0.25", " Y.5", " Z12", " Z-3.", " A-1.0001", " C7",
           " F100", " F0.5", " X1..2", " X-", " Y1-2", " B3", " Q2", " X1 X2", "  ", " (c)", ";x",
           " F-3", " G93", " G94", " G20", " G21", " N5", " C1234567890123456.5", "\r", " x2",
           "G93 G1", "G94 G0", "G94 G1", "G93 G01", "G93  G1", "G93 G"]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(st.sampled_from(_PIECES), min_size=0, max_size=6), min_size=1,
                max_size=12))
def test_fast_reader_agrees_with_general_reader(pieces):
    """The numpy fast path and the per-line parser read every line the same way."""
    text = "G21 G90\n" + "\n".join("".join(p) for p in pieces) + "\nM30\n"

    def outcome(disable):
        orig = G.fast_records
        if disable:
            G.fast_records = lambda data, starts, ends, letters: (
                np.zeros(0, dtype=np.int64), np.zeros((0, G.RECORD_COLUMNS)))
        try:
            return G.read_program(text, HAAS)
        except ProgramError as exc:
            return str(exc)
        finally:
            G.fast_records = orig

    a, b = outcome(False), outcome(True)
    if isinstance(a, str) or isinstance(b, str):
        assert a == b
    else:
        np.testing.assert_array_equal(a.joints, b.joints)
        np.testing.assert_array_equal(a.rapid, b.rapid)
        np.testing.assert_array_equal(a.feed_mm_s, b.feed_mm_s)
        np.testing.assert_array_equal(a.line, b.line)


def test_fast_reader_takes_the_writers_lines():
    rng = np.random.default_rng(3)
    j, feed, link, safe = random_path(rng, 300)
    for inverse in (False, True):
        text = G.write_program(j, feed, link, machine=HAAS, safe_z_mm=safe,
                               feed_mode=("inverse-time" if inverse else "units-per-minute"), comments=["c"])
        data = np.frombuffer(text.encode(), np.uint8)
        nl = np.flatnonzero(data == 10)
        starts = np.concatenate([[0], nl + 1])
        ends = np.concatenate([nl, [len(data)]])
        idx, rec = G.fast_records(data, starts, ends, HAAS.axis_names)
        lines = text.split("\n")
        motion = [i for i, s in enumerate(lines)
                  if s.startswith(("G0 ", "G1 ", "G93 G0 ", "G93 G1 ", "G94 G0 ", "G94 G1 "))]
        # The writer switches the feed mode on the move's own line (inverse time).
        assert inverse is any(s.startswith(("G93 G", "G94 G")) for s in lines)
        assert idx.tolist() == motion
        ref = np.array([G.parse_line(lines[i], i + 1, {c: k for k, c in
                                         enumerate(HAAS.axis_names)}, "B", HAAS.axis_names,
                                         None) for i in motion])
        np.testing.assert_array_equal(rec, ref)


def test_axis_words_without_motion_mode():
    with pytest.raises(ProgramError, match="no motion mode"):
        G.read_program("X1\n", HAAS)


# --------------------------------------------------------------------------- rs274

@needs_rs274
@pytest.mark.parametrize("machine", [HAAS, BC], ids=["xyzac", "xyzbc"])
@pytest.mark.parametrize("inverse", [False, True], ids=["G94", "G93"])
def test_rs274_accepts_and_agrees(tmp_path, machine, inverse):
    rng = np.random.default_rng(7)
    j, feed, link, safe = random_path(rng, 400, n_retracts=6)
    j[5] = j[4]  # a repeated point
    link[5] = 0
    text = G.write_program(j, feed, link, machine=machine, safe_z_mm=safe,
                           feed_mode=("inverse-time" if inverse else "units-per-minute"), comments=["rs274 check"])
    rc, canon, is_feed, err = run_rs274(text, tmp_path)
    assert rc == 0, err
    mv = G.read_program(text, machine)
    assert len(canon) == len(mv) + 0  # one canonical move per motion line
    got = canon_to_joints(canon, machine)
    np.testing.assert_allclose(got, mv.joints, atol=1e-4)
    assert (is_feed == ~mv.rapid).all()
    np.testing.assert_allclose(got[is_feed], j, atol=1.6e-4)  # both rounded to 1e-4


@needs_rs274
def test_rs274_accepts_extremes(tmp_path):
    j = np.array([[1e-9, -1e-9, 1234.56789, 1e-12, -4e-5],
                  [-0.00004, 99999.9, -3e-5, -119.99999, 1e6],
                  [-0.00004, 99999.9, -3e-5, -119.99999, 1e6]])
    for inverse in (False, True):
        text = G.write_program(j, np.array([1e-3, 1e3, 1.0]), np.array([2, 0, 0]),
                               machine=HAAS, safe_z_mm=2000.0, feed_mode=("inverse-time" if inverse else "units-per-minute"))
        rc, canon, is_feed, err = run_rs274(text, tmp_path)
        assert rc == 0, err
        np.testing.assert_allclose(canon_to_joints(canon, HAAS)[is_feed], j, atol=1e-4)


@needs_rs274
def test_rs274_rejects_what_we_reject(tmp_path):
    """Sanity check of the harness: rs274 fails on a G93 move without F."""
    rc, _, _, err = run_rs274("G21 G90\nG93\nG1 X1\nM30\n", tmp_path, "bad.ngc")
    assert rc != 0 and "F word missing" in err


# --------------------------------------------------------------------------- feed modes

def _durations_read_back(mv):
    """Each fed move's duration at its F word, as the controller reads it: 1/F minutes in
    G93; in G94 the X Y Z travel (or, with X Y Z still, the rotary travel) over F."""
    prev = np.vstack([mv.joints[:1], mv.joints[:-1]])
    d = mv.joints - prev
    xyz = np.linalg.norm(d[:, :3], axis=1)
    length = np.where(xyz > 0, xyz, np.linalg.norm(d[:, 3:], axis=1))
    return np.where(mv.inverse_time, 60.0 / mv.f_word, 60.0 * length / mv.f_word)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 80),
       mode=st.sampled_from(["mixed", "inverse-time", "units-per-minute"]))
def test_feed_words_give_the_planned_durations(seed, n, mode):
    rng = np.random.default_rng(seed)
    j, feed, link, safe = random_path(rng, n)
    hold = rng.random(n) < 0.5       # half the moves leave the rotaries where they are
    for i in range(1, n):
        if hold[i] and link[i] != 2:
            j[i, 3:] = j[i - 1, 3:]
    duration = rng.uniform(0.01, 3.0, n)
    text = G.write_program(j, feed, link, machine=HAAS, safe_z_mm=safe, feed_mode=mode,
                           duration_s=duration)
    assert_program_shape(text)
    mv = G.read_program(text, HAAS)
    cut = np.flatnonzero(~mv.rapid)
    fed = link != 2
    turns = fed & ~hold
    turns[0] = False
    got_inverse = mv.inverse_time[cut]
    if mode == "mixed":
        np.testing.assert_array_equal(got_inverse, turns)
    else:
        assert got_inverse.all() == (mode == "inverse-time") and got_inverse.any() == got_inverse.all()
    # Every fed move that goes anywhere takes its planned time at the rate its F word gives,
    # to the printed precision of F and of the coordinates.
    moving = fed & (np.abs(np.diff(np.vstack([j[:1], j]), axis=0)).max(axis=1) > 1e-3)
    got = _durations_read_back(mv)[cut]
    np.testing.assert_allclose(got[moving], duration[moving], rtol=2e-3)
    # A block that changes the mode names it, and carries F.
    lines = text.splitlines()
    prev_mode = "G94"
    for ln in lines[4:]:
        if ln == "G94":       # the tail's return to G94
            prev_mode = "G94"
        elif ln.startswith(("G93", "G94")):
            assert ln[:3] != prev_mode and " F" in ln, ln
            prev_mode = ln[:3]
        elif ln.startswith("G1"):
            assert prev_mode == "G94" or " F" in ln, ln   # every G93 line carries F
    assert prev_mode == "G94"


def test_blend_tolerance_in_the_header():
    j = np.array([[1, 2, 3, 10, 20], [1.5, 2, 3, 10, 20.0]])
    text = G.write_program(j, 10.0, np.array([2, 0]), machine=HAAS, safe_z_mm=50.0,
                           blend_tol_mm=0.005)
    assert text.splitlines()[:2] == ["G21 G90 G94 G17 G40 G49", "G64 P0.005"]
    with pytest.raises(ValueError, match="blend_tol_mm"):
        G.write_program(j, 10.0, np.array([2, 0]), machine=HAAS, safe_z_mm=50.0,
                        blend_tol_mm=-1.0)
    with pytest.raises(ValueError, match="feed_mode"):
        G.write_program(j, 10.0, np.array([2, 0]), machine=HAAS, safe_z_mm=50.0,
                        feed_mode="G95")


@needs_rs274
def test_rs274_accepts_mixed_programs(tmp_path):
    rng = np.random.default_rng(11)
    j, feed, link, safe = random_path(rng, 300, n_retracts=6)
    j[1::3, 3:] = j[0:-1:3, 3:][: len(j[1::3])]
    text = G.write_program(j, feed, link, machine=HAAS, safe_z_mm=safe, feed_mode="mixed",
                           duration_s=rng.uniform(0.01, 2.0, len(j)), blend_tol_mm=0.01)
    assert "G93 G1" in text and "G94 G1" in text
    rc, canon, is_feed, err = run_rs274(text, tmp_path)
    assert rc == 0, err
    mv = G.read_program(text, HAAS)
    np.testing.assert_allclose(canon_to_joints(canon, HAAS), mv.joints, atol=1e-4)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 60))
def test_low_retracts_only_where_the_table_stands_still(seed, n):
    rng = np.random.default_rng(seed)
    j, feed, link, safe = random_path(rng, n, n_retracts=n // 3 + 1)
    same = rng.random(n) < 0.5
    for i in range(1, n):
        if same[i]:
            j[i, 3:] = j[i - 1, 3:]
    clear = rng.uniform(-200.0, 2 * safe, n)
    z = G.retract_heights(j, link, safe, clear, 2.0)
    still = np.concatenate([[False], (np.abs(np.diff(j[:, 3:], axis=0)) < 1e-9).all(axis=1)])
    ret = link == 2
    assert (z[ret & ~still] == safe).all() and z[0] == safe
    low = ret & still
    assert (z[low] <= safe).all()
    prev = np.concatenate([[safe], j[:-1, 2]])
    assert (z[low] >= np.maximum(prev[low], j[low, 2] + 2.0) - 1e-12).all()
    assert (z[low] >= np.minimum(clear[low], safe) - 1e-12).all()
    text = G.write_program(j, feed, link, machine=HAAS, safe_z_mm=safe, clear_z_mm=clear)
    mv = G.read_program(text, HAAS)
    # Every rapid that turns the table does so at safe Z.
    prev_j = np.vstack([np.zeros(5), mv.joints[:-1]])
    turns = mv.rapid & (np.abs(mv.joints[:, 3:] - prev_j[:, 3:]) > 1e-6).any(axis=1)
    np.testing.assert_allclose(mv.joints[turns, 2], safe, atol=1e-4)
    np.testing.assert_allclose(mv.joints[~mv.rapid], j, atol=0.51e-4)
    # Heights that hold over the turns (the planner's, top_z_over_turns) are used there too.
    z2 = G.retract_heights(j, link, safe, clear, 2.0, clear_over_turns=True)
    assert z2[0] == safe
    every = ret.copy()
    every[0] = False
    assert (z2[~every] == z[~every]).all() and (z2[low] == z[low]).all()
    assert (z2[every] >= np.minimum(clear[every], safe) - 1e-12).all() and (z2 <= safe).all()
    assert (z2[every] >= np.maximum(prev[every], j[every, 2] + 2.0) - 1e-12).all()


def test_join_programs_runs_both_in_one_program():
    m = load_machine("haas-vf2tr")
    rng = np.random.default_rng(3)
    texts = []
    for k in range(2):
        n = 12
        joints = np.column_stack([rng.uniform(-5, 5, (n, 3)) + [0, 0, 20],
                                  np.linspace(0, 30 * (k + 1), n), np.zeros(n)])
        link = np.zeros(n, np.int8)
        link[0] = 2
        texts.append(G.write_program(joints, np.full(n, 20.0), link, machine=m, safe_z_mm=60.0,
                                     comments=[f"program {k}"]))
    joined = G.join_programs(texts, ["first", "second"])
    parts = [G.read_program(t, m) for t in texts]
    both = G.read_program(joined, m)
    assert joined.count("M30") == 1 and joined.count("M5") == 1
    assert "(second)" in joined and "(program 1)" not in joined
    # Every move of both programs, in order: the second one's own rapid to safe Z and its
    # table turn there are the safe move between them.
    n0 = len(parts[0].joints)
    assert len(both.joints) == n0 + len(parts[1].joints)
    assert np.allclose(both.joints[:n0], parts[0].joints)
    # (the second one's first rapids name Z only: X Y A C stay where the first one left them)
    assert np.allclose(both.joints[n0 + 2:], parts[1].joints[2:])
    assert np.array_equal(both.rapid[n0:], parts[1].rapid)
    assert (both.joints[n0 - 1:n0 + 2, 2] == 60.0).all()


@needs_rs274
def test_exact_stop_runs_between_g61_and_the_headers_g64(tmp_path):
    rng = np.random.default_rng(5)
    j, feed, link, safe = random_path(rng, 200, n_retracts=5)
    fed = np.flatnonzero(link != 2)
    stop = np.zeros(len(j), bool)
    stop[fed[10:12]] = True          # a run of two moves
    stop[fed[40]] = True             # a run of one
    stop[fed[-1]] = True             # the program's last move
    plain = G.write_program(j, feed, link, machine=HAAS, safe_z_mm=safe, blend_tol_mm=0.005)
    text = G.write_program(j, feed, link, machine=HAAS, safe_z_mm=safe, blend_tol_mm=0.005,
                           exact_stop=stop)
    lines = text.splitlines()
    # The same lines, with a G61 before every run and the header's G64 after it.
    assert [ln for ln in lines if ln != "G61"][:2] == plain.splitlines()[:2]
    body = [ln for ln in lines[2:] if ln not in ("G61", "G64 P0.005")]
    assert body == plain.splitlines()[2:]
    assert lines.count("G61") == 3 and lines.count("G64 P0.005") == 1 + 3
    # The fed lines between a G61 and the next G64 are those of the stopping moves.
    plain_fed = [ln for ln in plain.splitlines() if ln.startswith(("G1", "G93 G1", "G94 G1"))]
    mode, flagged = None, []
    for ln in lines:
        if ln == "G61":
            mode = "stop"
        elif ln.startswith("G64"):
            mode = None
        elif ln.startswith(("G1", "G93 G1", "G94 G1")) and mode == "stop":
            flagged.append(ln)
    # (each point's one fed line: its cut, or the plunge of a retract point)
    assert len(plain_fed) == len(j)
    assert flagged == [plain_fed[k] for k in np.flatnonzero(stop)]
    rc, canon, _, err = run_rs274(text, tmp_path)
    assert rc == 0, err
    np.testing.assert_allclose(canon_to_joints(canon, HAAS), G.read_program(text, HAAS).joints,
                               atol=1e-4)
    bad = np.zeros(len(j), bool)
    bad[np.flatnonzero(link == 2)[1]] = True
    with pytest.raises(ValueError, match="exact_stop"):
        G.write_program(j, feed, link, machine=HAAS, safe_z_mm=safe, exact_stop=bad)
