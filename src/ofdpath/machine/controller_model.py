"""A model of the time LinuxCNC 2.9's trajectory planner takes to run a program (issue 17).

:func:`predict_time` reproduces, without running LinuxCNC, what
:func:`ofdpath.check.controller.controller_time` measures on the simulator: the program's
blocks become planner segments with the limits the task layer gives them, the segments are
joined and optimised as the planner does when they are queued, and the queue is then run
servo cycle by servo cycle (1 ms). The model was written from a reading of LinuxCNC's
``emccanon.cc``, ``tp.c``, ``tc.c`` and ``blendmath.c``; what it reproduces:

Blocks (the task layer).
    A block's length is its XYZ length, or its rotary length (deg) when X, Y and Z stay. Its
    velocity limit is that length over the time the slowest axis needs at its own velocity
    limit, and its acceleration limit likewise with the axes' acceleration limits. The
    requested speed is the feed capped by the velocity limit: under G94 the F word in
    mm/min (deg/min for rotary-only blocks), under G93 the block's length × F per minute
    (never below 0.1 per minute). Rapids request the velocity limit. Blocks shorter than
    1e-8 on every axis are dropped.

Joining segments (when a segment is queued).
    A rapid next to a feed move, G61.1 exact stop, and a reversal stop. A pair of XYZ-only
    lines is either tangent (the direction change is small: the kink costs 10 % of the
    acceleration or less and caps the junction speed), joined by a blend arc (a circular arc
    inserted between shortened lines; if what remains of the first line is shorter than four
    cycles it is absorbed by the arc), or parabolic, whichever promises the highest junction
    speed. A segment with any rotary motion is never tangent nor arc-blended: it is
    parabolic-blended under G64, which halves its tangential acceleration and plans it to
    stop at its end; the next segment starts while it decelerates.

Look-ahead.
    Each time a segment is queued, a backward pass over the last 50 queue entries (arcs
    count) raises the end speeds of tangent junctions to what the segment after can brake
    from (the last, unfinished segment as if it might be halved); it stops at the second
    non-tangent junction or after five segments that reach their speed limit.

Running (every servo cycle).
    The active segment follows a trapezoid towards its end speed (or a constant ramp when
    the whole segment lasts less than 10 ms); a segment that ends inside a cycle hands the
    rest of the cycle and its speed to a tangent successor; in a parabolic blend the next
    segment accelerates (at its own, halved, limit) from the moment the first one is on its
    final deceleration below the blend speed, both moving in the same cycles.

Agreement (bench/bench_time_lcnc.py): 0.2-0.6 % short of LinuxCNC on the demo, crown, nefertiti
and crown compare programs, within two servo cycles on the short programs of
tests/machine/test_controller_model.py; 100 000 segments take about 1.5 s (most of it reading
the program).

Not modelled: arcs in the program (G2/G3 are refused by :func:`read_program` anyway), spindle
synchronisation, feed override, naive-CAM merging (G64 Q), and the queue running dry (the
planner is assumed to see the whole program ahead of the executing segment).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field

import numpy as np

from ofdpath._jit import compiled
from ofdpath._types import FloatArray
from ofdpath.machine.gcode import read_program
from ofdpath.machine.machines import Machine, load_machine

__all__ = ["predict_time", "ModelTime", "block_limits", "SERVO_PERIOD_S"]

SERVO_PERIOD_S = 1.0e-3  # servo = trajectory period of the measured controller
OPTIMIZATION_DEPTH = 50  # ARC_BLEND_OPTIMIZATION_DEPTH default
GAP_CYCLES = 4  # ARC_BLEND_GAP_CYCLES default
KINK_RATIO = 0.1  # ARC_BLEND_KINK_RATIO default
RAMP_FREQ_HZ = 100.0  # ARC_BLEND_RAMP_FREQ default
MIN_DISPLACEMENT = 1.0e-8  # shorter axis travel counts as none
#: The measured window (``controller_time``: from the first sample that moves to the last, as
#: the sampler sees them) is two servo cycles longer than the planner's own count of cycles;
#: found on every short program of tests/machine/test_controller_model.py.
WINDOW_CYCLES = 2

# Terminal conditions (the planner's numbering).
STOP, EXACT, PARABOLIC, TANGENT = 1, 2, 3, 4
# Segment kinds.
LINE, ARC = 0, 1

_FUZZ_POS = 1e-12
_FUZZ_VEL = 1e-8
_FUZZ_TIME = 1e-12
_ACC_TAN = 0.5  # share of the acceleration left for speeding up along a blend arc
_ACC_NORMAL = math.sqrt(1.0 - _ACC_TAN * _ACC_TAN)


@dataclass(frozen=True)
class ModelTime:
    """A program's predicted time on LinuxCNC 2.9.

    Attributes
    ----------
    time_s : float
        From the first move to the end of the last (controller time, s).
    cycles : int
        The same in servo cycles.
    rapid_s, rotary_s, xyz_s : float
        Cycles spent (× period) where the segment moving fastest is a rapid, a feed move with
        rotary motion (parabolic-blended), or an XYZ-only feed move or blend arc.
    blocks : int
        Program blocks that became planner segments.
    segments : int
        Planner segments run (blocks + blend arcs − absorbed lines).
    arcs : int
        Blend arcs the planner inserted.
    line_time_s : dict of int to float
        Time per program line (the line of the segment moving fastest in each cycle).
    wall_s : float
        Wall time of the prediction.
    """

    time_s: float
    cycles: int
    rapid_s: float = 0.0
    rotary_s: float = 0.0
    xyz_s: float = 0.0
    blocks: int = 0
    segments: int = 0
    arcs: int = 0
    line_time_s: dict[int, float] = field(default_factory=dict)
    wall_s: float = 0.0


# --------------------------------------------------------------------------- blocks

_MODE_RE = re.compile(r"G\s*0*6\s*([14])(\s*\.\s*1)?(?![\d])", re.IGNORECASE)
_P_RE = re.compile(r"P\s*([-+]?(?:\d+\.?\d*|\.\d+))", re.IGNORECASE)
_STRIP = re.compile(r"\([^)]*\)|;.*$")


def _path_modes(text: str, lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Terminal condition (G61 exact path, G61.1 exact stop, G64 blend) and G64 P tolerance
    in force for each program line in ``lines`` (1-based, ascending)."""
    ev_line, ev_term, ev_tol = [0], [PARABOLIC], [0.0]
    for i, raw in enumerate(text.replace("\r\n", "\n").replace("\r", "\n").split("\n")):
        if "6" not in raw:
            continue
        code = _STRIP.sub("", raw)
        m = _MODE_RE.search(code)
        if not m:
            continue
        if m.group(1) == "4":
            p = _P_RE.search(code[m.end():])
            ev_term.append(PARABOLIC)
            ev_tol.append(float(p.group(1)) if p else 0.0)
        else:
            ev_term.append(STOP if m.group(2) else EXACT)
            ev_tol.append(0.0)
        ev_line.append(i + 1)
    k = np.searchsorted(np.asarray(ev_line), lines, side="right") - 1
    return np.asarray(ev_term, dtype=np.int64)[k], np.asarray(ev_tol, dtype=np.float64)[k]


def _program_start(joints: np.ndarray, rapid: np.ndarray) -> np.ndarray | None:
    # The rule of ofdpath.check.controller.program_start: just before the first rapid descent.
    for i in range(1, len(joints)):
        if rapid[i] and joints[i, 2] < joints[i - 1, 2] - 1e-9:
            return joints[i - 1].copy()
    return None


def block_limits(start: FloatArray, joints: FloatArray, rapid: np.ndarray, f_word: FloatArray,
                 inverse_time: np.ndarray, vmax: FloatArray, amax: FloatArray) -> dict:
    """Per block, what the task layer sends the planner (vectorised).

    Returns a dict of arrays: ``length`` (XYZ mm, or rotary deg when XYZ stays), ``reqvel``
    (requested speed, units/s), ``maxvel`` (axis-limited speed), ``maxacc`` (axis-limited
    acceleration), ``rotary`` (any rotary motion), ``xyz_dir`` (unit XYZ direction, zeros
    without XYZ motion) and ``sent`` (the block becomes a segment).
    """
    p = np.vstack([np.asarray(start, dtype=np.float64).reshape(1, 5),
                   np.asarray(joints, dtype=np.float64).reshape(-1, 5)])
    d = np.diff(p, axis=0)
    ad = np.abs(d)
    ad[ad < MIN_DISPLACEMENT] = 0.0
    xyz = np.sqrt((ad[:, :3] ** 2).sum(axis=1))
    abc = np.sqrt((ad[:, 3:] ** 2).sum(axis=1))
    cart = xyz > 0
    length = np.where(cart, xyz, abc)
    t_vel = (ad / np.asarray(vmax, dtype=np.float64)).max(axis=1)
    t_acc = (ad / np.asarray(amax, dtype=np.float64)).max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        maxvel = np.where(t_vel > 0, length / t_vel, 0.0)
        maxacc = np.where(t_acc > 0, length / t_acc, 0.0)
        f = np.nan_to_num(np.asarray(f_word, dtype=np.float64), nan=0.0)
        # G93: the interpreter's length (XYZ if any moves more than 1e-7, else rotary).
        big = (np.abs(d[:, :3]) > 1e-7).any(axis=1)
        l_inv = np.where(big, np.sqrt((d[:, :3] ** 2).sum(axis=1)),
                         np.sqrt((d[:, 3:] ** 2).sum(axis=1)))
        feed = np.where(inverse_time, np.maximum(0.1, l_inv * f), f) / 60.0
        reqvel = np.where(rapid, maxvel, np.minimum(feed, maxvel))
        xyz_dir = np.where(cart[:, None], d[:, :3] / np.where(cart, xyz, 1.0)[:, None], 0.0)
    sent = (reqvel > 0) & (maxacc > 0) & (length >= _FUZZ_POS)
    return dict(length=length, reqvel=reqvel, maxvel=maxvel, maxacc=maxacc,
                rotary=abc > 0, xyz_dir=xyz_dir, sent=sent)


# --------------------------------------------------------------------------- kernels
# Plain Python, compiled by numba (ofdpath._jit.compiled). Queue arrays hold one entry per
# planner segment; index 0 is the first segment of the program.


def _tan_acc(i, maxacc, kind, term, blend_prev, kra, krp):
    a = maxacc[i] * (1.0 - max(kra[i], krp[i]))
    if blend_prev[i] or term[i] == 3:
        a *= 0.5
    if kind[i] == 1:
        a *= 0.5
    return a


def _inscribed(nx, ny, nz, bx, by, bz):
    n = np.array([nx, ny, nz])
    b = np.array([bx, by, bz])
    ext = np.zeros(3)
    for i in range(3):
        pl = -n * n[i]
        pl[i] += 1.0
        pl = np.abs(pl)
        pl[i] = max(pl[i], 1e-12)
        s = math.sqrt(pl[0] * pl[0] + pl[1] * pl[1] + pl[2] * pl[2])
        ext[i] = b[i] / s if b[i] != 0 else 0.0
    dia = max(ext[0], max(ext[1], ext[2]))
    for i in range(3):
        if b[i] != 0:
            dia = min(dia, ext[i])
    return dia


def _blend_vel(i, j, tv_i, tv_j, target, finalized, maxacc, kind, term, blend_prev, kra, krp,
               tol, ux, uy, uz):
    """Parabolic blend speeds of segment i into j: (v_this, v_next, v_net)."""
    a_i = _tan_acc_jit(i, maxacc, kind, term, blend_prev, kra, krp)
    a_j = _tan_acc_jit(j, maxacc, kind, term, blend_prev, kra, krp)
    li = target[i] if finalized[i] else 0.5 * target[i]
    lj = target[j] if finalized[j] else 0.5 * target[j]
    vr_i = min(math.sqrt(a_i * li), tv_i)
    vr_j = min(math.sqrt(a_j * lj), tv_j)
    t_reach = min(target[i] / vr_i, target[j] / vr_j)
    t_blend = min(t_reach, max(vr_i / a_i, vr_j / a_j))
    v_i = min(vr_i, t_blend * a_i)
    v_j = min(vr_j, t_blend * a_j)
    dot = ux[i] * ux[j] + uy[i] * uy[j] + uz[i] * uz[j]
    dot = max(-1.0, min(1.0, dot))
    theta = math.acos(-dot) / 2.0
    if tol[i] > 0:
        c = math.cos(theta)
        if c > math.cos(math.pi / 2.0 - 1e-3):
            vt = 2.0 * math.sqrt(a_i * tol[i] / c)
            v_i = min(v_i, vt)
            v_j = min(v_j, vt)
    return v_i, v_j, math.sin(theta) * (v_i + v_j) / 2.0


def _plan(length, reqvel0, maxvel0, maxacc0, rotary0, traverse0, dirs, term0, tol0,
          acc_b, vel_b, dt, depth, kink_ratio, gap_cycles):
    """Queue every block as the planner does; returns the queue arrays and their length."""
    n_in = len(length)
    cap = 2 * n_in + 2
    kind = np.zeros(cap, np.int64)
    target = np.zeros(cap)
    nominal = np.zeros(cap)
    reqvel = np.zeros(cap)
    maxvel = np.zeros(cap)
    maxacc = np.zeros(cap)
    term = np.zeros(cap, np.int64)
    blend_prev = np.zeros(cap, np.bool_)
    kink_vel = np.zeros(cap)
    kra = np.zeros(cap)
    krp = np.zeros(cap)
    finalvel = np.zeros(cap)
    finalized = np.zeros(cap, np.bool_)
    at_max = np.zeros(cap, np.bool_)
    rotary = np.zeros(cap, np.bool_)
    traverse = np.zeros(cap, np.bool_)
    tol = np.zeros(cap)
    ux = np.zeros(cap)
    uy = np.zeros(cap)
    uz = np.zeros(cap)
    src = np.zeros(cap, np.int64)
    n = 0
    arcs = 0
    for b in range(n_in):
        t = n  # the new segment's slot
        kind[t] = 0
        target[t] = length[b]
        nominal[t] = length[b]
        reqvel[t] = reqvel0[b]
        maxvel[t] = min(maxvel0[b], length[b] / dt)
        maxacc[t] = maxacc0[b]
        term[t] = term0[b]
        blend_prev[t] = False
        kink_vel[t] = -1.0
        kra[t] = 0.0
        krp[t] = 0.0
        finalvel[t] = 0.0
        finalized[t] = False
        at_max[t] = False
        rotary[t] = rotary0[b]
        traverse[t] = traverse0[b]
        tol[t] = tol0[b]
        ux[t] = dirs[b, 0]
        uy[t] = dirs[b, 1]
        uz[t] = dirs[b, 2]
        src[t] = b
        if n > 0:
            p = n - 1
            # rapid <-> feed: stop
            if traverse[p] != traverse[t]:
                term[p] = 1
                blend_prev[t] = False
            # ---- tangent check
            go_arc = False
            if not (rotary[t] or rotary[p]) and term[p] != 1:
                sx, sy, sz = ux[p] + ux[t], uy[p] + uy[t], uz[p] + uz[t]
                if sx * sx + sy * sy + sz * sz < (math.pi * 2.0 / 180.0) ** 2:
                    term[p] = 1
                    blend_prev[t] = False
                else:
                    v_max = min(min(reqvel[p], maxvel[p]), min(reqvel[t], maxvel[t]))
                    a_inst = v_max / dt + maxacc[t]
                    m = max(abs(a_inst * (ux[t] - ux[p])) / acc_b[0],
                            max(abs(a_inst * (uy[t] - uy[p])) / acc_b[1],
                                abs(a_inst * (uz[t] - uz[p])) / acc_b[2]))
                    if m < kink_ratio:
                        term[p] = 4
                        blend_prev[t] = False
                        kink_vel[p] = v_max
                        kra[p] = max(kra[p], m)
                        krp[t] = max(krp[t], m)
                    else:
                        kink_vel[p] = v_max * kink_ratio / m
                        kra[p] = max(kra[p], kink_ratio)
                        krp[t] = max(krp[t], kink_ratio)
                        go_arc = True
            if go_arc:
                # ---- blend arc between two XYZ lines
                arc_ok = term[p] == 3 and kind[p] == 0
                arc_v = 0.0
                R = 0.0
                d_plan = 0.0
                phi = 0.0
                v_req = 0.0
                a_max = 0.0
                consume = False
                l_prev = 0.0
                theta = 0.0
                if arc_ok:
                    dot = ux[p] * ux[t] + uy[p] * uy[t] + uz[p] * uz[t]
                    dot = max(-1.0, min(1.0, dot))
                    theta = math.acos(-dot) / 2.0
                    if math.pi / 2.0 - theta < 1e-6 or theta < 1e-6:
                        arc_ok = False
                if arc_ok:
                    bx = uy[p] * uz[t] - uz[p] * uy[t]
                    by = uz[p] * ux[t] - ux[p] * uz[t]
                    bz = ux[p] * uy[t] - uy[p] * ux[t]
                    bn = math.sqrt(bx * bx + by * by + bz * bz)
                    bx, by, bz = bx / bn, by / bn, bz / bn
                    L1 = min(target[p], nominal[p] * 0.5)
                    L2 = target[t] * 0.5
                    phi = math.pi - 2.0 * theta
                    T1 = tol[p] if tol[p] != 0 else nominal[p] * 0.25
                    T2 = tol[t] if tol[t] != 0 else nominal[t] * 0.25
                    T = min(min(min(T1, T2), nominal[p] * 0.25), nominal[t] * 0.25)
                    a_max = _inscribed_jit(bx, by, bz, acc_b[0], acc_b[1], acc_b[2])
                    a_n = a_max * math.sqrt(0.75)
                    v_req = max(min(reqvel[p], maxvel[p]), min(reqvel[t], maxvel[t]))
                    v_goal = v_req
                    v_planar = _inscribed_jit(bx, by, bz, vel_b[0], vel_b[1], vel_b[2])
                    phi_e = min(phi, math.pi * 0.49)
                    vm1 = min(maxvel[p], maxvel[t] / math.cos(phi_e))
                    vm2 = min(maxvel[t], maxvel[p] / math.cos(phi_e))
                    area = vm1 * vm2 / 2.0 * math.sin(phi)
                    ex = ux[t] * vm2 - ux[p] * vm1
                    ey = uy[t] * vm2 - uy[p] * vm1
                    ez = uz[t] * vm2 - uz[p] * vm1
                    base = math.sqrt(ex * ex + ey * ey + ez * ez)
                    v_alt = 2.0 * area / base if base > 0 else 0.0
                    v_goal = min(v_goal, max(v_alt, v_planar))
                    h_tol = T / (1.0 - math.sin(theta))
                    d_tol = math.cos(theta) * h_tol
                    d_geom = min(min(L1, L2), d_tol)
                    R_geom = math.tan(theta) * d_geom
                    v_plan = min(math.sqrt(a_n * R_geom), v_goal)
                    a_par = a_max * 0.5
                    v_tri = math.sqrt(2.0 * a_par * d_geom)
                    s_blend = min(v_tri, v_plan) / a_par * v_plan
                    R_blend = min(s_blend / phi, R_geom)
                    R = max(v_plan * v_plan / a_n, R_blend)
                    d_plan = R / math.tan(theta)
                    if R < 1e-12 or R * phi < 1e-6 or v_plan <= 0:
                        arc_ok = False
                    else:
                        l_prev = target[p] - d_plan
                        consume = (l_prev / v_plan < gap_cycles * dt) and not blend_prev[p]
                        arc_len = R * phi + (l_prev if consume else 0.0)
                        arc_v = min(v_plan, arc_len / dt)
                # ---- choose the best blend (parabolic, tangent, arc)
                if term[p] != 1 and term[p] != 2:
                    tv_p = min(reqvel[p], maxvel[p])
                    tv_t = min(reqvel[t], maxvel[t])
                    _, _, v_net = _blend_vel_jit(p, t, tv_p, tv_t, target, finalized, maxacc, kind,
                                                 term, blend_prev, kra, krp, tol, ux, uy, uz)
                    perf0 = v_net / 2.0
                    perf1 = kink_vel[p]
                    perf2 = arc_v if arc_ok else 0.0
                    best = 0
                    if perf1 > perf0:
                        best = 1
                    if perf2 > (perf1 if best == 1 else perf0):
                        best = 2
                    if best == 0:
                        kink_vel[p] = -1.0
                        kra[p] = 0.0
                        krp[t] = 0.0
                        term[p] = 3
                        blend_prev[t] = True
                    elif best == 1:
                        term[p] = 4
                        blend_prev[t] = False
                    else:
                        kink_vel[p] = -1.0
                        kra[p] = 0.0
                        krp[t] = 0.0
                        # insert the arc
                        if consume:
                            a_slot = p  # the previous line is dropped; the arc takes its slot
                            a_src = src[p]
                        else:
                            target[p] = target[p] - d_plan
                            term[p] = 4
                            a_slot = n
                            a_src = src[p]
                        target[t] = target[t] - d_plan
                        blend_prev[t] = False
                        # move the new segment one slot on when the arc goes at n
                        if a_slot == n:
                            _copy_seg_jit(n, n + 1, kind, target, nominal, reqvel, maxvel, maxacc,
                                          term, blend_prev, kink_vel, kra, krp, finalvel,
                                          finalized, at_max, rotary, traverse, tol, ux, uy, uz,
                                          src)
                            t = n + 1
                        al = R * phi + (l_prev if consume else 0.0)
                        kind[a_slot] = 1
                        target[a_slot] = al
                        nominal[a_slot] = al
                        reqvel[a_slot] = v_req
                        maxvel[a_slot] = min(arc_v, al / dt)
                        maxacc[a_slot] = a_max
                        term[a_slot] = 4
                        blend_prev[a_slot] = False
                        kink_vel[a_slot] = -1.0
                        kra[a_slot] = 0.0
                        krp[a_slot] = 0.0
                        finalvel[a_slot] = 0.0
                        finalized[a_slot] = True
                        at_max[a_slot] = False
                        rotary[a_slot] = False
                        traverse[a_slot] = traverse[t]
                        tol[a_slot] = tol[t]
                        ux[a_slot] = 0.0
                        uy[a_slot] = 0.0
                        uz[a_slot] = 0.0
                        src[a_slot] = a_src
                        arcs += 1
            # finalize the previous line (its length is now fixed)
            if not finalized[p] and kind[p] == 0:
                maxvel[p] = min(maxvel[p], target[p] / dt)
                finalized[p] = True
        n = t + 1
        # ---- look-ahead: backward pass from the newest segment
        hit_non_tangent = False
        hit_peaks = 0
        for x in range(1, depth + 2):
            i = n - x
            q = i - 1
            if q < 0:
                break
            if term[q] != 4:
                if hit_non_tangent:
                    break
                hit_non_tangent = True
                continue
            if not finalized[i]:
                a_i = _tan_acc_jit(i, maxacc, kind, term, blend_prev, kra, krp)
                v0 = min(math.sqrt(a_i * target[i]), min(reqvel[i], maxvel[i]))
                fv = min(maxvel[q], v0)
                if kink_vel[q] >= 0:
                    fv = min(fv, kink_vel[q])
                finalvel[q] = fv
                finalvel[i] = 0.0
            else:
                a_i = _tan_acc_jit(i, maxacc, kind, term, blend_prev, kra, krp)
                vs = math.sqrt(finalvel[i] * finalvel[i] + 2.0 * a_i * target[i])
                lim_q = maxvel[q]
                if kink_vel[q] >= 0:
                    lim_q = min(lim_q, kink_vel[q])
                lim = min(maxvel[i], lim_q)
                if vs >= lim:
                    vs = lim
                    at_max[q] = True
                finalvel[q] = vs
                maxvel[i] = min(maxvel[i], target[i] / (dt * 1.02))
            if at_max[i]:
                hit_peaks += 1
            if hit_peaks > 4:
                break
    return (n, arcs, kind, target, reqvel, maxvel, maxacc, term, blend_prev, kink_vel, kra, krp,
            finalvel, finalized, traverse, rotary, tol, ux, uy, uz, src)


def _copy_seg(a, b, kind, target, nominal, reqvel, maxvel, maxacc, term, blend_prev, kink_vel,
              kra, krp, finalvel, finalized, at_max, rotary, traverse, tol, ux, uy, uz, src):
    kind[b] = kind[a]
    target[b] = target[a]
    nominal[b] = nominal[a]
    reqvel[b] = reqvel[a]
    maxvel[b] = maxvel[a]
    maxacc[b] = maxacc[a]
    term[b] = term[a]
    blend_prev[b] = blend_prev[a]
    kink_vel[b] = kink_vel[a]
    kra[b] = kra[a]
    krp[b] = krp[a]
    finalvel[b] = finalvel[a]
    finalized[b] = finalized[a]
    at_max[b] = at_max[a]
    rotary[b] = rotary[a]
    traverse[b] = traverse[a]
    tol[b] = tol[a]
    ux[b] = ux[a]
    uy[b] = uy[a]
    uz[b] = uz[a]
    src[b] = src[a]


def _run(n, kind, target, reqvel, maxvel, maxacc, term, blend_prev, kink_vel, kra, krp, finalvel,
         finalized, traverse, rotary, tol, ux, uy, uz, src, n_src, dt, ramp_time, max_cycles):
    """Run the queue cycle by cycle; returns (cycles, cycles per category, cycles per block)."""
    prog = np.zeros(n)
    vel = np.zeros(n)
    cyc = np.full(n, dt)
    term_vel = np.zeros(n)
    blend_vel = np.zeros(n)
    active = np.zeros(n, np.bool_)
    splitting = np.zeros(n, np.bool_)
    remove = np.zeros(n, np.bool_)
    blending = np.zeros(n, np.bool_)
    final_decel = np.zeros(n, np.bool_)
    ramp = np.zeros(n, np.bool_)
    per_cat = np.zeros(3, np.int64)
    per_src = np.zeros(n_src, np.int64)
    head = 0
    cycles = 0
    # The blend speeds of the head into the segment after it depend on neither's progress:
    # taken once per head, not every cycle.
    blend_head = -1
    bv_c = 0.0
    bv_n = 0.0
    while head < n and cycles < max_cycles:
        c = head
        nx = head + 1 if head + 1 < n else -1
        if not active[c]:
            rest = target[c] - prog[c]
            tv = min(reqvel[c], maxvel[c])
            den = vel[c] + min(finalvel[c], tv)
            seg_t = 2.0 * rest / den if den > 0 else 1e300
            if seg_t < ramp_time and not traverse[c] and term[c] == 4 and rest != 0:
                ramp[c] = True
            active[c] = True
            blending[c] = False
            final_decel[c] = False
        shown = c
        if splitting[c]:
            if not remove[c]:
                prog[c] = target[c]
                remove[c] = True
                if nx >= 0:
                    if term[c] == 4:
                        cyc[nx] = dt - cyc[c]
                        vel[nx] = term_vel[c]
                    n2 = head + 2 if head + 2 < n else -1
                    _step_jit(nx, n2, prog, vel, cyc, term_vel, splitting, remove, final_decel,
                              ramp, target, reqvel, maxvel, maxacc, term, blend_prev, kra, krp,
                              kind, finalvel, dt)
                    if not (cyc[c] > cyc[nx] and term[c] == 4):
                        shown = nx
        elif not remove[c]:
            cyc[c] = dt
            _step_jit(c, nx, prog, vel, cyc, term_vel, splitting, remove, final_decel, ramp,
                      target, reqvel, maxvel, maxacc, term, blend_prev, kra, krp, kind, finalvel,
                      dt)
            if nx >= 0:
                if blend_head != c:
                    tv_c = min(reqvel[c], maxvel[c])
                    tv_n = min(reqvel[nx], maxvel[nx])
                    bv_c, bv_n, _ = _blend_vel_jit(c, nx, tv_c, tv_n, target, finalized, maxacc,
                                                   kind, term, blend_prev, kra, krp, tol, ux, uy,
                                                   uz)
                    blend_head = c
                blend_vel[c] = bv_c
                blend_vel[nx] = bv_n
            else:
                blend_vel[c] = 0.0
            if nx >= 0:
                if term[c] == 3 and final_decel[c] and vel[c] < blend_vel[c]:
                    blending[c] = True
            if nx >= 0 and blending[c]:
                _step_jit(nx, -1, prog, vel, cyc, term_vel, splitting, remove, final_decel, ramp,
                          target, reqvel, maxvel, maxacc, term, blend_prev, kra, krp, kind,
                          finalvel, dt)
                if not (vel[c] > vel[nx]):
                    shown = nx
        cycles += 1
        s = shown
        if traverse[s]:
            per_cat[0] += 1
        elif rotary[s]:
            per_cat[1] += 1
        else:
            per_cat[2] += 1
        per_src[src[s]] += 1
        if remove[c]:
            active[c] = False
            vel[c] = 0.0
            head += 1
    return cycles, per_cat, per_src


def _final_vel(i, j, reqvel, maxvel, term, finalvel):
    if term[i] != 4:
        return 0.0
    v = min(reqvel[i], maxvel[i])
    vn = min(reqvel[j], maxvel[j]) if j >= 0 else 0.0
    return min(finalvel[i], min(v, vn))


def _step(i, j, prog, vel, cyc, term_vel, splitting, remove, final_decel, ramp, target, reqvel,
          maxvel, maxacc, term, blend_prev, kra, krp, kind, finalvel, dt):
    """One cycle update of segment i (j: the segment after it, -1 none)."""
    h = cyc[i]
    a_max = _tan_acc_jit(i, maxacc, kind, term, blend_prev, kra, krp)
    vf = _final_vel_jit(i, j, reqvel, maxvel, term, finalvel)
    dx = target[i] - prog[i]
    v = vel[i]
    done = False
    acc = 0.0
    vdes = 0.0
    if ramp[i] and term[i] == 4 and vf >= 1e-8:
        vavg = (v + vf) / 2.0
        tt = 1e-16
        if vavg > 1e-8:
            tt = max(dx / vavg, 1e-16)
        acc = max(-a_max, min(a_max, (vf - v) / tt))
        vdes = vf
        done = True
    if not done:
        vt = min(reqvel[i], maxvel[i])
        half = a_max * h * 0.5
        disc = vf * vf + a_max * (2.0 * dx - v * h) + half * half
        vnew = -half
        if disc > half * half:
            vnew += math.sqrt(disc)
        vdes = vnew
        vnew = max(-vt, min(vt, vnew))
        acc = (vnew - v) / max(h, 1e-12)
        acc = max(-a_max, min(a_max, acc))
    # position update
    v_next = v + acc * h
    if v_next < 0.0:
        v_next = 0.0
        if dx < v * h:
            prog[i] = target[i]
    else:
        prog[i] += (v_next + v) * 0.5 * h
        prog[i] = max(0.0, min(target[i], prog[i]))
    vel[i] = v_next
    final_decel[i] = abs(vdes - v_next) < 1e-8 and acc < 0.0
    # end condition
    cyc[i] = dt
    dx = target[i] - prog[i]
    if dx <= 1e-12:
        prog[i] = target[i]
        splitting[i] = True
        cyc[i] = 0.0
        term_vel[i] = vel[i]
        if term[i] == 1 or term[i] == 2:
            remove[i] = True
        return
    if term[i] == 1 or term[i] == 2:
        return
    v = vel[i]
    vf = _final_vel_jit(i, j, reqvel, maxvel, term, finalvel)
    vavg = (v + vf) / 2.0
    tt = 1e-12 / 2.0
    if vavg > 1e-8:
        tt = max(tt, dx / vavg)
    else:
        if dx > vavg * dt and dx > 1e-12:
            return
    a = (vf - v) / tt
    if a > a_max or a < -a_max:
        a = a_max if a > 0 else -a_max
        disc = (v / a) ** 2 + 2.0 / a * dx
        if disc < 0:
            return
        if disc < 1e-24:
            tt = -v / a
        elif a > 0:
            tt = -v / a + math.sqrt(disc)
        else:
            tt = -v / a - math.sqrt(disc)
        vf = v + tt * a
    if tt < 1e-12:
        prog[i] = target[i]
        splitting[i] = True
        cyc[i] = 0.0
        term_vel[i] = vf
    elif tt < dt:
        splitting[i] = True
        cyc[i] = tt
        term_vel[i] = vf


_HELPERS = {"_tan_acc_jit": "_tan_acc", "_inscribed_jit": "_inscribed",
            "_blend_vel_jit": "_blend_vel", "_copy_seg_jit": "_copy_seg",
            "_final_vel_jit": "_final_vel", "_step_jit": "_step"}
_tan_acc_jit = _tan_acc
_inscribed_jit = _inscribed
_blend_vel_jit = _blend_vel
_copy_seg_jit = _copy_seg
_final_vel_jit = _final_vel
_step_jit = _step


def _kernels():
    k = compiled(globals(), ("_plan", "_run"), helpers=_HELPERS)
    if k is None:  # pragma: no cover - numba is a dependency
        return _plan, _run
    return k


# --------------------------------------------------------------------------- the model


def predict_time(program_text: str, machine: Machine | str = "haas-vf2tr",
                 start: FloatArray | None | str = "auto", *,
                 servo_period_s: float = SERVO_PERIOD_S) -> ModelTime:
    """The time LinuxCNC 2.9 takes to run ``program_text`` on ``machine`` (the configuration
    :func:`ofdpath.check.controller.controller_time` runs: identity kinematics, the machine's
    axis limits, blending and look-ahead at their defaults).

    Parameters
    ----------
    program_text : str
        The program (what :func:`ofdpath.machine.gcode.read_program` accepts; G61, G61.1 and
        G64 P are honoured).
    machine : Machine or str
    start : (5,) joints, None or "auto"
        Where the machine stands when the program starts. "auto" (the default): just before
        the first rapid descent, as ``controller_time`` does by default; None: all zeros.
    servo_period_s : float
        The planner's cycle.
    """
    t0 = time.perf_counter()
    mach = load_machine(machine)
    if isinstance(start, str) and start != "auto":
        raise ValueError(f"start must be joints, None or 'auto', got {start!r}")
    found: list[np.ndarray] = []

    def where_from(moves) -> np.ndarray | None:
        """The machine stands at the start joints when the program begins: axes the first
        blocks do not name stay where they are (read_program starts from zeros), as behind a
        G0 to them written to 6 decimals (what controller_time runs)."""
        if isinstance(start, str):
            j = _program_start(np.asarray(moves.joints, dtype=np.float64).reshape(-1, 5),
                               moves.rapid)
        else:
            j = None if start is None else np.asarray(start, dtype=np.float64).reshape(5)
        if j is None:
            return None
        found.append(np.array([float(f"{float(v):.6f}") for v in j]))
        return found[0]

    moves = read_program(program_text, machine=mach, start=where_from)
    start_j = found[0] if found else np.zeros(5)
    joints = np.asarray(moves.joints, dtype=np.float64).reshape(-1, 5)
    rapid = np.asarray(moves.rapid, dtype=bool)
    f_word = np.asarray(moves.f_word, dtype=np.float64)
    inverse = np.asarray(moves.inverse_time, dtype=bool)
    move_line = np.asarray(moves.line, dtype=np.int64)
    if len(joints) == 0:
        return ModelTime(0.0, 0, wall_s=time.perf_counter() - t0)
    vmax = np.asarray(mach.vmax, dtype=np.float64)
    amax = np.asarray(mach.amax, dtype=np.float64)
    lim = block_limits(start_j, joints, rapid, f_word, inverse, vmax, amax)
    term, tol = _path_modes(program_text, move_line)
    keep = np.flatnonzero(lim["sent"])
    plan, run = _kernels()
    dt = float(servo_period_s)
    out = plan(np.ascontiguousarray(lim["length"][keep]),
               np.ascontiguousarray(lim["reqvel"][keep]),
               np.ascontiguousarray(lim["maxvel"][keep]),
               np.ascontiguousarray(lim["maxacc"][keep]),
               np.ascontiguousarray(lim["rotary"][keep]),
               np.ascontiguousarray(rapid[keep]),
               np.ascontiguousarray(lim["xyz_dir"][keep]),
               np.ascontiguousarray(term[keep]), np.ascontiguousarray(tol[keep]),
               np.ascontiguousarray(amax[:3]), np.ascontiguousarray(vmax[:3]),
               dt, OPTIMIZATION_DEPTH, KINK_RATIO, float(GAP_CYCLES))
    n, arcs = int(out[0]), int(out[1])
    q = [a[:n].copy() for a in out[2:]]
    est = float(np.sum(lim["length"][keep] / np.maximum(lim["reqvel"][keep], 1e-9)))
    max_cycles = int(50 * (est / dt) + 100 * n + 10000)
    cycles, per_cat, per_src = run(n, *q, len(keep), dt, 1.0 / RAMP_FREQ_HZ, max_cycles)
    cycles = int(cycles) + (WINDOW_CYCLES if cycles > 0 else 0)
    lines = move_line[keep]
    line_time: dict[int, float] = {}
    nz = np.flatnonzero(per_src)
    if len(nz):
        ul, inv = np.unique(lines[nz], return_inverse=True)
        sums = np.bincount(inv, weights=per_src[nz].astype(np.float64))
        line_time = {int(a): float(b) * dt for a, b in zip(ul, sums)}
    return ModelTime(time_s=cycles * dt, cycles=cycles, rapid_s=float(per_cat[0]) * dt,
                     rotary_s=float(per_cat[1]) * dt, xyz_s=float(per_cat[2]) * dt,
                     blocks=int(len(keep)), segments=n, arcs=arcs, line_time_s=line_time,
                     wall_s=time.perf_counter() - t0)
