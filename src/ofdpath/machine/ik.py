"""Five-axis table-table kinematics: inverse and forward transforms, the branch choice and the
smoothing of C near the singularity (the kinematics stage, after the tool axis).

Convention (SPEC §4, LinuxCNC's ``xyzac-trt`` / ``xyzbc-trt``): the part sits on a table that
rotates by C about Z and tilts by A about X (or B about Y). For a point p in part coordinates

    m = R_tilt · Rz(C) · (p − o) + o,      R_tilt = Rx(A) or Ry(B),

with o the table rotation centre (``pivot_offset_mm``) relative to the part origin (zero by
default: the pivot is the part origin). The tool axis is +Z of the machine, so in part
coordinates it is ``t = Rz(−C) · R_tilt(−tilt) · ẑ``:

    xyzac-trt:  t = ( sin A sin C,  sin A cos C,  cos A)
    xyzbc-trt:  t = (−sin B cos C,  sin B sin C,  cos B)

Both are ``t = sin(tilt) · u(C) + cos(tilt) · ẑ`` with a horizontal unit vector u(C), so every
orientation has two solutions: (tilt, C) and (−tilt, C + 180°). Programmed X Y Z is the tool tip.

Joints are ``(N, 5)``: X Y Z in mm (machine coordinates of the tip), then tilt and C in degrees.
Angles are degrees at the interface, radians inside.

Near tilt = 0 the C angle of an axis is ill-defined: a path passing beside +Z turns C by up to
180° over a few points, and the controller's joint-linear interpolation then turns the part
under the tool. ``ik(..., axis_tol_deg=)`` lets the programmed axis deviate by a small angle
(the ball centre stays exact) and chooses the smoothest C inside that tolerance; after it,
:func:`ofdpath.machine.refine.refine_path` inserts points wherever a joint-linear move would
still take the ball centre off the chord by more than a tolerance (the kinematic, or
nonlinearity, error). Machines and their files are in :mod:`ofdpath.machine.machines`.
"""

from __future__ import annotations

import math

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.errors import MachineError
from ofdpath.machine.machines import Machine

__all__ = [
    "ik",
    "ik_checked",
    "ik_pointwise",
    "fk",
    "tool_axis",
    "machine_coords",
    "part_coords",
    "wrap_deg",
    "c_candidates",
    "branch_joints",
    "choose_branch",
    "prefix_scan",
    "compose_maps",
    "DEFAULT_AXIS_TOL_DEG",
    "LIMIT_PENALTY",
]

# Axis deviation a ball-end mill tolerates near A = 0 (deg): the ball centre stays exact, only
# the shank leans by this much more or less. Used by the pipeline; ``ik`` defaults to exact.
DEFAULT_AXIS_TOL_DEG = 1.0

# Penalty (in seconds of axis motion) for a point outside the limits in the branch choice:
# larger than any C or tilt move between neighbours, so limits are honoured first.
LIMIT_PENALTY = 1.0e6


# --------------------------------------------------------------------------- rotations

def wrap_deg(deg: np.ndarray) -> np.ndarray:
    """Angle in [-180, 180)."""
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def _rotate(machine: Machine, p: np.ndarray, tilt_deg: np.ndarray, c_deg: np.ndarray,
            inverse: bool = False) -> np.ndarray:
    """Apply ``R_tilt · Rz(C)`` (or its inverse) to vectors p (N, 3)."""
    a = np.radians(tilt_deg)
    c = np.radians(c_deg)
    ca, sa, cc, sc = np.cos(a), np.sin(a), np.cos(c), np.sin(c)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    out = np.empty_like(p, dtype=np.float64)
    if not inverse:
        qx, qy = cc * x - sc * y, sc * x + cc * y
        if machine.kind == "xyzac-trt":
            out[:, 0], out[:, 1], out[:, 2] = qx, ca * qy - sa * z, sa * qy + ca * z
        else:
            out[:, 0], out[:, 1], out[:, 2] = ca * qx + sa * z, qy, -sa * qx + ca * z
        return out
    if machine.kind == "xyzac-trt":
        qx, qy, qz = x, ca * y + sa * z, -sa * y + ca * z
    else:
        qx, qy, qz = ca * x - sa * z, y, sa * x + ca * z
    out[:, 0], out[:, 1], out[:, 2] = cc * qx + sc * qy, -sc * qx + cc * qy, qz
    return out


def _azimuth(machine: Machine, c_deg: np.ndarray) -> np.ndarray:
    """Horizontal unit vector u(C) (N, 2) with ``t = sin(tilt) u(C) + cos(tilt) ẑ``."""
    c = np.radians(c_deg)
    if machine.kind == "xyzac-trt":
        return np.stack([np.sin(c), np.cos(c)], axis=-1)
    return np.stack([-np.cos(c), np.sin(c)], axis=-1)


def _c_of(machine: Machine, h: np.ndarray) -> np.ndarray:
    """C (deg, in (-180, 180]) of the positive-tilt branch for horizontal axis parts h (N, 2)."""
    if machine.kind == "xyzac-trt":
        return np.degrees(np.arctan2(h[:, 0], h[:, 1]))
    return np.degrees(np.arctan2(h[:, 1], -h[:, 0]))


def tool_axis(machine: Machine, joints: FloatArray) -> FloatArray:
    """Unit tool axis in part coordinates, (N, 3), of joints (N, 5)."""
    j = np.asarray(joints, dtype=np.float64).reshape(-1, 5)
    a = np.radians(j[:, 3])
    u = _azimuth(machine, j[:, 4])
    return np.column_stack([np.sin(a) * u[:, 0], np.sin(a) * u[:, 1], np.cos(a)])


def machine_coords(machine: Machine, p_part: FloatArray, joints: FloatArray) -> FloatArray:
    """Machine coordinates (N, 3) of part points p_part (N, 3) at the rotary positions of joints.

    ``m = R_tilt(joints[:, 3]) · Rz(joints[:, 4]) · (p − o) + o``; joints (N, 5) or (5,)
    (broadcast); only the rotary columns are used.
    """
    p = np.asarray(p_part, dtype=np.float64).reshape(-1, 3)
    j = np.broadcast_to(np.asarray(joints, dtype=np.float64).reshape(-1, 5), (len(p), 5))
    o = machine.pivot_offset_mm
    return _rotate(machine, p - o, j[:, 3], j[:, 4]) + o


def top_z(machine: Machine, p_part: FloatArray, joints: FloatArray, chunk: int = 64) -> FloatArray:
    """The highest machine Z of the part points p_part (n, 3) at each rotary pose of joints
    (k, 5), (k,): the Z row of each pose's rotation against every point, poses in chunks."""
    p = np.asarray(p_part, dtype=np.float64).reshape(-1, 3)
    j = np.asarray(joints, dtype=np.float64).reshape(-1, 5)
    o = np.asarray(machine.pivot_offset_mm, dtype=np.float64)
    k = len(j)
    # machine_coords of e_x, e_y, e_z (about the pivot) give each pose's rotation columns.
    basis = np.tile(np.eye(3), (k, 1)) + o
    rows = (machine_coords(machine, basis, np.repeat(j, 3, axis=0))[:, 2] - o[2]).reshape(k, 3)
    q = p - o
    out = np.empty(k)
    for s in range(0, k, chunk):
        out[s:s + chunk] = (q @ rows[s:s + chunk].T).max(axis=0)
    return out + o[2]


def top_z_over_turns(machine: Machine, p_part: FloatArray, j_from: FloatArray,
                     j_to: FloatArray, *, step_deg: float = 0.5) -> FloatArray:
    """An upper bound of the highest machine Z of the part points p_part (n, 3) while the
    table turns joint-linearly from each pose of ``j_from`` (k, 5) to the same row of
    ``j_to``: the highest Z of the poses every ``step_deg`` (or less) of both rotaries, plus
    the most a point can rise between two of them, ``ρ (δa + δc)`` for a point ``ρ`` from the
    pivot (its arc over both rotations). Equal poses give :func:`top_z`."""
    p = np.asarray(p_part, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(j_from, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(j_to, dtype=np.float64).reshape(-1, 5)
    if len(a) == 0:
        return np.zeros(0)
    d = np.abs(b[:, 3:5] - a[:, 3:5])
    n = np.ceil(d.max(axis=1) / float(step_deg)).astype(np.int64)
    n = np.maximum(n, 1)
    turn = np.repeat(np.arange(len(a)), n + 1)
    t = (np.arange(len(turn)) - np.repeat(np.cumsum(n + 1) - (n + 1), n + 1)) / n[turn]
    poses = a[turn] + t[:, None] * (b - a)[turn]
    z = top_z(machine, p, poses)
    out = np.full(len(a), -np.inf)
    np.maximum.at(out, turn, z)
    rho = float(np.linalg.norm(p - np.asarray(machine.pivot_offset_mm, float), axis=1).max())
    return out + rho * np.radians(d.sum(axis=1) / n)


def part_coords(machine: Machine, m_machine: FloatArray, joints: FloatArray) -> FloatArray:
    """Inverse of :func:`machine_coords`: part coordinates (N, 3) of machine points."""
    m = np.asarray(m_machine, dtype=np.float64).reshape(-1, 3)
    j = np.broadcast_to(np.asarray(joints, dtype=np.float64).reshape(-1, 5), (len(m), 5))
    o = machine.pivot_offset_mm
    return _rotate(machine, m - o, j[:, 3], j[:, 4], inverse=True) + o


def fk(machine: Machine, joints: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Forward kinematics.

    Parameters
    ----------
    joints : (N, 5) float
        X Y Z (mm, machine coordinates of the tool tip), tilt and C (deg).

    Returns
    -------
    tip : (N, 3) float
        Tool tip in part coordinates (mm).
    axis : (N, 3) float
        Unit tool axis in part coordinates (from tip toward spindle).
    """
    j = np.asarray(joints, dtype=np.float64).reshape(-1, 5)
    return part_coords(machine, j[:, :3], j), tool_axis(machine, j)


# --------------------------------------------------------------------------- inverse

def _check_inputs(tip, axis) -> tuple[np.ndarray, np.ndarray]:
    tip = np.asarray(tip, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    if tip.ndim != 2 or tip.shape[1] != 3 or axis.shape != tip.shape:
        raise ValueError(f"tip and axis must both be (N, 3), got {tip.shape} and {axis.shape}")
    norm = np.linalg.norm(axis, axis=1, keepdims=True)
    if not (np.isfinite(norm).all() and (norm > 1e-12).all() and np.isfinite(tip).all()):
        raise ValueError("tip and axis must be finite, axis non-zero")
    return tip, axis / norm


def c_candidates(machine: Machine, axis: np.ndarray, cone_deg: float,
                hold_c: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw C of the positive branch per point (held inside the singular cone) and the mask.

    hold_c : (N,) or None. C to use at singular points; None = previous/next defined C.
    """
    h = axis[:, :2]
    sing = np.hypot(h[:, 0], h[:, 1]) <= math.sin(math.radians(cone_deg)) + 1e-15
    c = _c_of(machine, h)
    if sing.any():
        if hold_c is not None:
            c = np.where(sing, hold_c, c)
        else:
            idx = np.arange(len(c))
            defined = ~sing
            if not defined.any():
                c = np.zeros_like(c)
            else:
                prev = np.maximum.accumulate(np.where(defined, idx, -1))
                nxt = np.minimum.accumulate(np.where(defined, idx, len(c))[::-1])[::-1]
                src = np.where(prev >= 0, prev, nxt)
                c = c[src]
    return c, sing, h


def _tilt_for(machine: Machine, axis: np.ndarray, c_deg: np.ndarray) -> np.ndarray:
    """Tilt (deg) nearest to the axis for a given C: exact wherever C is the axis' own."""
    u = _azimuth(machine, c_deg)
    return np.degrees(np.arctan2(axis[:, 0] * u[:, 0] + axis[:, 1] * u[:, 1], axis[:, 2]))


def _outside(machine: Machine, xyz: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    lo, hi = machine.tilt_limits_deg
    bad = (tilt < lo - 1e-9) | (tilt > hi + 1e-9)
    if machine.travel_mm is not None:
        tr = machine.travel_mm
        bad |= ((xyz < tr[:, 0] - 1e-9) | (xyz > tr[:, 1] + 1e-9)).any(axis=1)
    return bad


def branch_joints(machine: Machine, tip: np.ndarray, axis: np.ndarray, c0: np.ndarray,
              tool_radius_mm: float):
    """Joint candidates for both branches: list of two (N, 5) arrays, and their limit masks."""
    out, bad = [], []
    for flip in (0.0, 180.0):
        c = wrap_deg(c0 + flip)
        tilt = _tilt_for(machine, axis, c)
        j = np.empty((len(tip), 5))
        j[:, 3], j[:, 4] = tilt, c
        t_prog = tool_axis(machine, j)
        # Keep the ball centre tip + r·t where the held C leaves the axis slightly off.
        tip_eff = tip + tool_radius_mm * (axis - t_prog) if tool_radius_mm else tip
        j[:, :3] = machine_coords(machine, tip_eff, j)
        out.append(j)
        bad.append(_outside(machine, j[:, :3], tilt))
    return out, bad


def prefix_scan(x: tuple[np.ndarray, ...], op) -> tuple[np.ndarray, ...]:
    """Inclusive prefix scan of an associative ``op`` over tuples of equal-length arrays.

    Pairwise reduction and expansion (O(N) work, log₂N vectorised levels).
    """
    n = len(x[0])
    if n <= 1:
        return tuple(a.copy() for a in x)
    even = tuple(a[0:n - 1:2] for a in x)
    odd = tuple(a[1::2] for a in x)
    s = prefix_scan(op(even, odd), op)  # s[i] = x_0 ⊕ ... ⊕ x_{2i+1}
    out = tuple(np.empty_like(a) for a in x)
    for o, a, si in zip(out, x, s):
        o[0] = a[0]
        o[1::2] = si
    if n > 2:
        rest = op(tuple(si[: (n - 1) // 2] for si in s), tuple(a[2::2] for a in x))
        for o, r in zip(out, rest):
            o[2::2] = r
    return out


def _minplus(a, b):
    """2×2 min-plus product a ⊗ b of component arrays (m00, m01, m10, m11)."""
    a00, a01, a10, a11 = a
    b00, b01, b10, b11 = b
    return (np.minimum(a00 + b00, a01 + b10), np.minimum(a00 + b01, a01 + b11),
            np.minimum(a10 + b00, a11 + b10), np.minimum(a10 + b01, a11 + b11))


def compose_maps(a, b):
    """Composition b ∘ a of maps {0, 1} → {0, 1} stored as (image of 0, image of 1)."""
    a0, a1 = a
    b0, b1 = b
    return np.where(a0 == 1, b1, b0), np.where(a1 == 1, b1, b0)


def choose_branch(cand: list[np.ndarray], bad: list[np.ndarray],
                   machine: Machine) -> np.ndarray:
    """Viterbi over the two branches, vectorised by parallel prefix scans.

    The cost of a step is the time the rotary axes need to move between neighbours
    (|Δtilt|/v_tilt + |wrapped ΔC|/v_C); a point outside the limits costs a large penalty.
    A min-plus prefix scan of the 2×2 step matrices gives the cost of the best path into each
    state; the back-pointers are then composed by a second scan (from the end), so the chosen
    path is exactly one optimal, consistent path.
    """
    n = len(cand[0])
    u0 = bad[0] * LIMIT_PENALTY
    u1 = bad[1] * LIMIT_PENALTY + 1e-9  # ties go to the positive tilt
    if n == 1:
        return np.array([0 if u0[0] <= u1[0] else 1])
    vt, vc = machine.vmax[3], machine.vmax[4]
    T = {}
    for s_ in range(2):
        for t in range(2):
            dt = np.abs(cand[t][1:, 3] - cand[s_][:-1, 3]) * (1.0 / vt)
            dc = np.abs(wrap_deg(cand[t][1:, 4] - cand[s_][:-1, 4])) * (1.0 / vc)
            T[s_, t] = dt + dc + (u1[1:] if t else u0[1:])
    p00, p01, p10, p11 = prefix_scan((T[0, 0], T[0, 1], T[1, 0], T[1, 1]), _minplus)
    f0 = np.empty(n)
    f1 = np.empty(n)
    f0[0], f1[0] = u0[0], u1[0]
    f0[1:] = np.minimum(u0[0] + p00, u1[0] + p10)
    f1[1:] = np.minimum(u0[0] + p01, u1[0] + p11)
    # Back-pointer of step k: best state at k given the state at k+1.
    g0 = (f1[:-1] + T[1, 0] < f0[:-1] + T[0, 0]).astype(np.int8)
    g1 = (f1[:-1] + T[1, 1] < f0[:-1] + T[0, 1]).astype(np.int8)
    # G_k = g_k ∘ g_{k+1} ∘ ... : a prefix scan over the reversed steps.
    r0, r1 = prefix_scan((g0[::-1].copy(), g1[::-1].copy()), compose_maps)
    last = 0 if f0[-1] <= f1[-1] else 1
    state = np.empty(n, dtype=np.int64)
    state[-1] = last
    state[:-1] = (r1 if last else r0)[::-1]
    return state


def _unwrap_c(c: np.ndarray, start: float | None = None) -> np.ndarray:
    """Continuous C: neighbours differ by at most 180°; values keep their exact fraction."""
    if len(c) == 0:
        return c
    first = c[0] if start is None else start + wrap_deg(c[0] - start)
    cont = first + np.concatenate([[0.0], np.cumsum(wrap_deg(np.diff(c)))])
    turns = np.round((cont - c) / 360.0)
    return c + 360.0 * turns


def ik_checked(machine: Machine, tip: FloatArray, axis: FloatArray, *,
               tool_radius_mm: float = 0.0, singular_cone_deg: float | None = None,
               c_start_deg: float | None = None, axis_tol_deg: float | None = None,
               link: IntArray | None = None,
               exact: BoolArray | None = None) -> tuple[FloatArray, BoolArray]:
    """Inverse kinematics of a continuous path, with a reachability mask.

    Chooses per point the tilt branch ((tilt, C) or (−tilt, C + 180°)) minimising the total
    rotary motion along the path while staying inside the tilt (and travel) limits, unwraps C
    so that neighbours never differ by more than 180°, and holds C (previous defined value,
    or the next one at the start of the path) where the axis is within
    ``singular_cone_deg`` of +Z, instead of spinning the table.

    Parameters
    ----------
    machine : Machine
    tip : (N, 3) float
        Tool tip in part coordinates (mm).
    axis : (N, 3) float
        Tool axis in part coordinates (normalised here).
    tool_radius_mm : float
        Ball radius r. Inside the singular cone the programmed axis differs from the requested
        one by at most the cone angle; with r given the tip is shifted by r·(t − t_prog) so the
        ball centre tip + r·t stays exact. 0 keeps the tip exact instead.
    singular_cone_deg : float, optional
        Overrides ``machine.singular_cone_deg``.
    c_start_deg : float, optional
        Start C at the turn nearest this value (e.g. the end of a previous path).
    axis_tol_deg : float, optional
        Let the programmed axis deviate from the requested one by up to this angle to keep C
        from swinging near the singularity (see :func:`_smooth_c`): C is the smoothest path
        (least sum of squared C steps per mm) whose axis stays within the tolerance; where
        the axis is within the tolerance of +Z, C is free and moves linearly between the
        values its neighbours need. Use with ``tool_radius_mm`` so the ball centre stays
        exact. None (default): C exact outside the singular cone, held inside it.
    link : (N,) int, optional
        Link code per point (0 cut, 1 fed link, 2 retract before the point): C is smoothed
        within each run between retracts only. Used with ``axis_tol_deg``.
    exact : (N,) bool, optional
        Points whose axis ``axis_tol_deg`` must not bend (e.g. where the tool leaves or
        reaches the part along its axis, whose line was checked clear).

    Returns
    -------
    joints : (N, 5) float
        X Y Z (mm, machine), tilt, C (deg, continuous).
    reachable : (N,) bool
        False where the point violates the tilt or travel limits on the chosen branch (then on
        both branches).

    Notes
    -----
    Outside the cone ``fk(ik(tip, axis)) == (tip, axis)`` to round-off. The branch choice is
    an exact 2-state dynamic programme, evaluated by log₂N vectorised scan steps.
    """
    tip, axis = _check_inputs(tip, axis)
    n = len(tip)
    if n == 0:
        return np.zeros((0, 5)), np.zeros(0, dtype=bool)
    cone = machine.singular_cone_deg if singular_cone_deg is None else float(singular_cone_deg)
    c0, _, _ = c_candidates(machine, axis, cone, None)
    cand, bad = branch_joints(machine, tip, axis, c0, float(tool_radius_mm))
    state = choose_branch(cand, bad, machine)
    pick = state[:, None] == 1
    joints = np.where(pick, cand[1], cand[0])
    joints[:, 4] = _unwrap_c(joints[:, 4], c_start_deg)
    reachable = ~np.where(state == 1, bad[1], bad[0])
    if axis_tol_deg is not None and float(axis_tol_deg) > 0 and n > 1:
        lo, hi = machine.tilt_limits_deg
        c_new = _smooth_c(tip, axis, joints[:, 4], float(axis_tol_deg), link,
                          tilt_max_deg=min(abs(lo), abs(hi)), exact=exact)
        j = np.empty_like(joints)
        j[:, 3], j[:, 4] = _tilt_for(machine, axis, c_new), c_new
        t_prog = tool_axis(machine, j)
        tip_eff = tip + float(tool_radius_mm) * (axis - t_prog) if tool_radius_mm else tip
        j[:, :3] = machine_coords(machine, tip_eff, j)
        joints = j
        reachable = ~_outside(machine, j[:, :3], j[:, 3])
    return joints, reachable


def _smooth_c(tip: np.ndarray, axis: np.ndarray, c_des: np.ndarray, tol_deg: float,
              link: np.ndarray | None, tilt_max_deg: float = 180.0,
              exact: np.ndarray | None = None) -> np.ndarray:
    """A smooth C path keeping the axis within ``tol_deg`` of the requested one.

    With C off by ΔC from the axis' own azimuth C* and the best tilt for that C, the
    programmed axis is off by ε with sin ε = |h| |sin ΔC| (|h| the horizontal length of the
    unit axis). So C may move in [C* − w, C* + w], w = asin(sin tol / |h|), and is free where
    |h| <= sin tol. Start from C* on the constrained points, linear in arc length across the
    free runs (no spinning near A = 0); then alternate a moving average over arc length and a
    clip into the intervals, from wide windows to narrow ones: the path tightens toward the
    taut string in the tube, i.e. the table turns as evenly as the tolerance allows. Runs
    between retracts (``link == 2``) are independent. O(N) per pass, a fixed number of passes.

    Beyond 90° from +Z a C off the azimuth raises the tilt (tan(tilt) = |h| cos ΔC / z with
    z < 0), so there the interval is narrowed to keep |tilt| <= ``tilt_max_deg``. Points
    marked ``exact`` keep C = C* (no interval), unless their axis is vertical.
    """
    n = len(c_des)
    hn = np.hypot(axis[:, 0], axis[:, 1])
    sin_tol = math.sin(math.radians(tol_deg))
    free = hn <= sin_tol
    pinned = np.zeros(n, bool) if exact is None else np.asarray(exact, bool).reshape(-1) & (hn > 1e-9)
    free &= ~pinned
    if free.all():
        return np.full(n, c_des[0])
    idx = np.arange(n)
    defined = ~free
    # C* of the constrained points, continuous over them only (free points carry no azimuth).
    prev = np.maximum.accumulate(np.where(defined, idx, -1))
    nxt = np.minimum.accumulate(np.where(defined, idx, n)[::-1])[::-1]
    src = np.where(prev >= 0, prev, nxt)
    cd = c_des[src]
    cd = cd[0] + np.concatenate([[0.0], np.cumsum(wrap_deg(np.diff(cd)))])
    w = np.degrees(np.arcsin(np.clip(sin_tol / np.maximum(hn, 1e-300), 0.0, 1.0)))
    w[pinned] = 0.0
    below = axis[:, 2] < 0
    if below.any():
        lim = math.radians(tilt_max_deg) - 1e-7
        if lim <= math.pi / 2:
            w_lim = np.zeros(int(below.sum()))
        else:
            ratio = -axis[below, 2] * math.tan(math.pi - lim) / np.maximum(hn[below], 1e-300)
            w_lim = np.degrees(np.arccos(np.clip(ratio, -1.0, 1.0)))
        w[below] = np.minimum(w[below], w_lim)
        free &= ~below
    lo = np.where(free, -np.inf, cd - w * (1 - 1e-9))
    hi = np.where(free, np.inf, cd + w * (1 - 1e-9))
    step = np.zeros(n)
    step[1:] = np.linalg.norm(np.diff(tip, axis=0), axis=1)
    piece = np.zeros(n, np.int64)
    if link is not None:
        piece = np.cumsum(np.asarray(link).reshape(-1) == 2)
        step[1:][piece[1:] != piece[:-1]] = 0.0
    s = np.cumsum(step)
    gap = float(s[-1]) + 1e3
    key = s + piece * gap  # arc length with the pieces far apart: windows never straddle
    c = np.interp(key, key[defined], cd[defined])  # linear across free runs
    c = np.clip(c, lo, hi)
    span = float(np.ptp(s)) if n > 1 else 0.0
    width = min(64.0, max(span, 1.0))
    csum_pad = np.zeros(n + 1)
    while width >= 0.5:
        lo_i = np.searchsorted(key, key - width / 2, side="left")
        hi_i = np.searchsorted(key, key + width / 2, side="right")
        cnt = hi_i - lo_i
        for _ in range(3):
            csum_pad[1:] = np.cumsum(c)
            c = np.clip((csum_pad[hi_i] - csum_pad[lo_i]) / cnt, lo, hi)
        width /= 2.0
    return c


def ik(machine: Machine, tip: FloatArray, axis: FloatArray, *, tool_radius_mm: float = 0.0,
       singular_cone_deg: float | None = None, c_start_deg: float | None = None,
       axis_tol_deg: float | None = None, link: IntArray | None = None,
       exact: BoolArray | None = None) -> FloatArray:
    """Inverse kinematics of a continuous path; see :func:`ik_checked`.

    Returns
    -------
    joints : (N, 5) float

    Raises
    ------
    MachineError
        If some orientation is outside the tilt limits (or a tip outside the travel) on both
        branches; the message names the first point.
    """
    joints, ok = ik_checked(machine, tip, axis, tool_radius_mm=tool_radius_mm,
                            singular_cone_deg=singular_cone_deg, c_start_deg=c_start_deg,
                            axis_tol_deg=axis_tol_deg, link=link, exact=exact)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        lo, hi = machine.tilt_limits_deg
        raise MachineError(
            f"machine {machine.name!r}: {int((~ok).sum())} of {len(ok)} points unreachable, first "
            f"at index {i} ({machine.tilt_name}={joints[i, 3]:.3f} deg, limits [{lo:g}, {hi:g}]; "
            f"tip {np.round(joints[i, :3], 3).tolist()} mm)")
    return joints


def ik_pointwise(machine: Machine, tip: FloatArray, axis: FloatArray, *,
                 ref: FloatArray | None = None, tool_radius_mm: float = 0.0,
                 singular_cone_deg: float | None = None) -> FloatArray:
    """Inverse kinematics of independent points.

    Each point takes the branch nearest the reference joints (rotary time
    |Δtilt|/v_tilt + |ΔC|/v_C, limits first) and the turn of C nearest the reference C;
    inside the singular cone C is the reference C. Without ``ref`` the reference is
    tilt = C = 0 (positive tilt preferred, C in [-180, 180)).

    Parameters
    ----------
    tip, axis : (m, 3) float
        Part coordinates.
    ref : (m, 5) float, optional

    Returns
    -------
    joints : (m, 5) float
    """
    tip, axis = _check_inputs(tip, axis)
    m = len(tip)
    if ref is None:
        ref_arr = np.zeros((m, 5))
    else:
        ref_arr = np.asarray(ref, dtype=np.float64).reshape(-1, 5)
        if len(ref_arr) != m:
            raise ValueError(f"ref must be ({m}, 5), got {np.shape(ref)}")
    cone = machine.singular_cone_deg if singular_cone_deg is None else float(singular_cone_deg)
    c0, _, _ = c_candidates(machine, axis, cone, wrap_deg(ref_arr[:, 4]))
    cand, bad = branch_joints(machine, tip, axis, c0, float(tool_radius_mm))
    vt, vc = machine.vmax[3], machine.vmax[4]
    cost = [np.abs(j[:, 3] - ref_arr[:, 3]) / vt + np.abs(wrap_deg(j[:, 4] - ref_arr[:, 4])) / vc
            + b * LIMIT_PENALTY for j, b in zip(cand, bad)]
    pick = (cost[1] < cost[0] - 1e-12)[:, None]
    joints = np.where(pick, cand[1], cand[0])
    joints[:, 4] = ref_arr[:, 4] + wrap_deg(joints[:, 4] - ref_arr[:, 4])
    return joints
