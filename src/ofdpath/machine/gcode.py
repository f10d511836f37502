"""G-code for table-table 5-axis machines (SPEC §4): writing and reading programs.

The writer emits one move per line, metric, absolute, fixed-point numbers (never exponents,
never ``-0``), feeds in mm/min (G94) or inverse time (G93). The text is assembled as a byte
matrix with numpy (one row per line, empty cells dropped), so a million-point program is
formatted without a Python loop per point.

Program layout::

    (comments)
    G21 G90 G94 G17 G40 G49
    T1 M6
    S12000 M3
    G0 Z<safe>
    for every point i with link[i] == 2 (retract, rapid, plunge):
        G0 Z<safe>             retract (machine Z above which any table rotation is free;
                               where the table does not turn, the part's top in its pose
                               plus a clearance may be given instead: retract_heights)
        G0 X.. Y.. A.. C..     move over the target and turn the table, at safe Z only
        G0 Z<z_i + approach>   approach point above the target along machine Z
        G1 Z<z_i> F..          plunge
    otherwise (link 0: cut along the track, 1: short fed link):
        G1 X.. Y.. Z.. A.. C.. F..   (words only where the printed value changes)
    G0 Z<safe>
    M5
    M30

Every point of the input is reached by exactly one G1 line, and every other move is a G0, so
``read_program(text).joints[~rapid]`` gives back the input joints (to the printed precision).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.config import FEED_MODES
from ofdpath.errors import ProgramError
from ofdpath.machine.ik import part_coords
from ofdpath.machine.machines import Machine, load_machine

__all__ = ["write_program", "join_programs", "retract_heights", "read_program", "Moves", "LINEAR_DECIMALS", "ANGLE_DECIMALS",
           "format_fixed", "fast_records", "parse_line", "RECORD_COLUMNS"]

LINEAR_DECIMALS = 4  # 0.1 µm


def join_programs(texts: list[str], labels: list[str] | None = None) -> str:
    """Programs of :func:`write_program` (one setup, the same safe Z) run one after another as
    one program: the first one's header, every program's moves from its first rapid to its
    last retract to safe Z (each ends in G94 at safe Z, and each starts with a rapid to safe Z
    and a table turn there: the safe move between them), then ``M5 M30`` once. ``labels``
    become comments before each part's moves."""
    if not texts:
        raise ValueError("no program to join")
    out: list[str] = []
    for k, text in enumerate(texts):
        lines = text.rstrip("\n").split("\n")
        first = next(i for i, ln in enumerate(lines) if ln.startswith("G0 "))
        last = max(i for i, ln in enumerate(lines) if ln == "M5")
        if k == 0:
            out += lines[:first]
        if labels is not None:
            clean = str(labels[k]).replace("(", "[").replace(")", "]").replace("\n", " ")
            out.append(f"({clean[:240]})")
        out += lines[first:last]
    out += ["M5", "M30"]
    return "\n".join(out) + "\n"
ANGLE_DECIMALS = 4  # 0.0001 deg
FEED_DECIMALS = 3  # mm/min
INVERSE_TIME_DECIMALS = 5  # 1/min
_MAX_ABS = 1.0e8  # keeps every number (and line) short
_MAX_INVERSE_TIME = 1.0e6  # 1/min: moves shorter than 60 µs are programmed at 60 µs


# --------------------------------------------------------------------------- formatting

# Zero-padded 4-digit groups "0000".."9999" as bytes, for table look-ups instead of divisions.
_GROUPS = np.frombuffer("".join(f"{i:04d}" for i in range(10000)).encode("ascii"),
                        dtype=np.uint8).reshape(10000, 4)


def _fixed_field(values: np.ndarray, decimals: int) -> np.ndarray:
    """Fixed-point text of values (n,) as a (n, w) uint8 matrix; 0 bytes are dropped later.

    Leading zeros of the integer part, trailing zeros of the fraction and a bare '.' become 0
    bytes; zero is printed without a sign. ``decimals`` ≤ 8.
    """
    scale = 10 ** decimals
    k = np.rint(np.asarray(values, dtype=np.float64) * scale).astype(np.int64)
    neg = k < 0
    k = np.abs(k)
    ip, fp = np.divmod(k, scale)
    top = int(ip.max(initial=0))
    ngroups = max(1, (len(str(top)) + 3) // 4)
    groups = []
    rest = ip
    for _ in range(ngroups):
        rest, g = np.divmod(rest, 10000)
        groups.append(_GROUPS[g])
    digits = np.hstack(groups[::-1])
    lead = np.logical_and.accumulate(digits == ord("0"), axis=1)
    lead[:, -1] = False
    digits[lead] = 0
    parts = [np.where(neg, ord("-"), 0).astype(np.uint8)[:, None], digits]
    if decimals:
        if decimals <= 4:
            frac = _GROUPS[fp * 10 ** (4 - decimals)][:, :decimals].copy()
        else:
            hi, lo = np.divmod(fp * 10 ** (8 - decimals), 10000)
            frac = np.hstack([_GROUPS[hi], _GROUPS[lo]])[:, :decimals].copy()
        trail = np.logical_and.accumulate((frac == ord("0"))[:, ::-1], axis=1)[:, ::-1]
        frac[trail] = 0
        dot = np.where(fp == 0, 0, ord(".")).astype(np.uint8)[:, None]
        parts += [dot, frac]
    return np.hstack(parts)


def _word(letter: str, values: np.ndarray, decimals: int, show: np.ndarray | None = None
          ) -> np.ndarray:
    """`` X12.5`` words (with a leading space) as a byte matrix; rows with show False empty."""
    f = _fixed_field(values, decimals)
    head = np.zeros((len(f), 2), dtype=np.uint8)
    head[:, 0], head[:, 1] = ord(" "), ord(letter)
    m = np.hstack([head, f])
    if show is not None:
        m[~show] = 0
    return m


def _literal(text: str, n: int) -> np.ndarray:
    return np.tile(np.frombuffer(text.encode("ascii"), dtype=np.uint8), (n, 1))


def _lines(parts: Sequence[np.ndarray]) -> np.ndarray:
    """Concatenate per-line pieces (n, w_i) and add the newline column."""
    n = len(parts[0])
    return np.hstack(list(parts) + [np.full((n, 1), ord("\n"), dtype=np.uint8)])


def _rounded(values: np.ndarray, decimals: int) -> np.ndarray:
    return np.rint(np.asarray(values, dtype=np.float64) * 10 ** decimals).astype(np.int64)


def _check_range(name: str, values: np.ndarray) -> None:
    if not np.isfinite(values).all():
        raise ValueError(f"{name}: values must be finite")
    if values.size and np.abs(values).max() >= _MAX_ABS:
        raise ValueError(f"{name}: |value| must stay below {_MAX_ABS:g}")


def retract_heights(joints: FloatArray, link: np.ndarray, safe_z_mm: float,
                    clear_z_mm: FloatArray | None, approach_mm: float = 2.0, *,
                    clear_over_turns: bool = False) -> FloatArray:
    """The Z every retract block rises to, (N,) (used at the link-2 points).

    Safe Z where the table turns (the printed rotary words change) and for the first point;
    elsewhere ``clear_z_mm`` of the point (the part's top in its pose plus a clearance) when
    given, but never below the point left or the approach point, nor above safe Z.
    ``clear_over_turns``: ``clear_z_mm`` holds over the turn too (the part's top in every pose
    the table passes through, :func:`ofdpath.machine.ik.top_z_over_turns`), and is used at the
    retracts that turn the table as well.
    """
    j = np.asarray(joints, dtype=np.float64)
    n = len(j)
    safe = float(safe_z_mm)
    z = np.full(n, safe)
    if clear_z_mm is None or n < 2:
        return z
    lk = np.asarray(link).reshape(-1)
    rot = np.column_stack([_rounded(j[:, a], ANGLE_DECIMALS) for a in (3, 4)])
    still = np.concatenate([[False], (rot[1:] == rot[:-1]).all(axis=1)])
    if clear_over_turns:
        still[1:] = True
    use = (lk == 2) & still
    clear = np.asarray(clear_z_mm, dtype=np.float64).reshape(-1)
    if clear.shape != (n,) or not np.isfinite(clear[use]).all():
        raise ValueError("clear_z_mm must be (N,) and finite at the retract points")
    prev_z = np.concatenate([[safe], j[:-1, 2]])
    low = np.maximum(clear, np.maximum(prev_z, j[:, 2] + float(approach_mm)))
    z[use] = np.minimum(low[use], safe)
    return z


def write_program(
    joints: FloatArray,
    feed_mm_s: FloatArray | float,
    link: np.ndarray,
    *,
    machine: Machine | str,
    safe_z_mm: float,
    approach_mm: float = 2.0,
    plunge_feed_mm_s: float | None = None,
    tool_number: int = 1,
    spindle_rpm: float = 12000.0,
    feed_mode: str = "mixed",
    duration_s: FloatArray | None = None,
    length_mm: FloatArray | None = None,
    blend_tol_mm: float | None = None,
    clear_z_mm: FloatArray | None = None,
    clear_over_turns: bool = False,
    exact_stop: np.ndarray | None = None,
    modal: bool = True,
    comments: Sequence[str] = (),
) -> str:
    """G-code program for machine joints.

    Parameters
    ----------
    joints : (N, 5) float
        X Y Z (mm, machine coordinates of the tool tip), tilt and C (deg) per point.
    feed_mm_s : (N,) float or float
        Feed INTO point i (mm/s); used for link 0 and 1 and, unless ``plunge_feed_mm_s`` is
        given, for the plunge onto a point with link 2.
    link : (N,) int
        How the tool arrives at point i: 0 cut, 1 short fed link, 2 retract + rapid + plunge.
        ``link[0]`` must be 2.
    machine : Machine or str
        Gives the rotary word letters (A/B and C).
    safe_z_mm : float
        Machine Z above which any table rotation is collision-free.
    approach_mm : float
        Rapid down to this height above the target, then plunge (0: plunge from safe Z).
    plunge_feed_mm_s : float, optional
    tool_number, spindle_rpm
        ``T<n> M6`` and ``S<rpm> M3``.
    feed_mode : {"mixed", "inverse-time", "units-per-minute"}
        How the F words are read (SPEC §4): ``mixed`` writes G93 (F = 1 / minutes of the move)
        for the fed moves that turn A/B or C and G94 (mm/min) for those where the rotaries
        stand still and for the plunges; ``inverse-time`` G93 for every fed move,
        ``units-per-minute`` G94 throughout. A block that changes the mode names it
        (``G93 G1 ...``); the first block after a change always carries F (the controller
        forgets F there).
    duration_s : (N,) float, optional
        Planned time of the fed move into point i. With it every fed move's F is written so
        that the controller takes that time at the programmed rate: 60 / duration in G93, and
        in G94 the controller's length of the block (its X Y Z travel, or its rotary travel in
        degrees when X Y Z stand still) over the duration. Without it G94 lines carry
        ``feed_mm_s`` and G93 lines length / feed.
    length_mm : (N,) float, optional
        Without ``duration_s``: path length of the move into point i for inverse time
        (default: the distance of the tip in part coordinates); the move takes length / feed.
    blend_tol_mm : float, optional
        ``G64 P<tol>`` in the header: the controller may round corners by at most this much
        (LinuxCNC's blending tolerance); without it the controller's default G64.
    clear_z_mm : (N,) float, optional
        Where the table does not turn, a retract before point i rises only to this Z (see
        :func:`retract_heights`); safe Z everywhere without it. ``clear_over_turns``: where
        it turns too (the heights hold over the turn).
    exact_stop : (N,) bool, optional
        Fed moves into point i that the controller plans to stop exactly at their end
        (``G61`` before each run of them, the header's ``G64`` after it): LinuxCNC 2.9
        plans a block that turns a rotary axis to stop at its end anyway, and under G64
        halves its acceleration for the blend with its neighbours; a turn in place between
        two short lifts (a flat or bull-nose cutter's held axis) is faster stopping exactly
        at its full acceleration (on the demo surface's bullnose:5:1 program, 91.20 against
        94.53 s, on LinuxCNC 2.9 as on its model). A run must not hold a retract.
    modal : bool
        Cutting lines carry only the words whose printed value changes (all five after a
        retract block are set by it); False writes every word on every line.
    comments : sequence of str
        Header comments; parentheses are replaced.

    Returns
    -------
    str
        The program text (ASCII, '\\n' line ends).
    """
    machine = load_machine(machine)
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim != 2 or j.shape[1] != 5 or len(j) == 0:
        raise ValueError(f"joints must be (N, 5) with N >= 1, got {j.shape}")
    n = len(j)
    lk = np.asarray(link).astype(np.int64).reshape(-1)
    if lk.shape != (n,) or not np.isin(lk, (0, 1, 2)).all():
        raise ValueError("link must be (N,) with values 0, 1, 2")
    if lk[0] != 2:
        raise ValueError("link[0] must be 2 (the first point is reached by a rapid and a plunge)")
    feed = np.broadcast_to(np.asarray(feed_mm_s, dtype=np.float64), (n,)).copy()
    _check_range("joints", j)
    safe = float(safe_z_mm)
    appr = float(approach_mm)
    if not math.isfinite(safe) or abs(safe) >= _MAX_ABS:
        raise ValueError(f"safe_z_mm must be finite, got {safe_z_mm!r}")
    if not (math.isfinite(appr) and appr >= 0):
        raise ValueError(f"approach_mm must be >= 0, got {approach_mm!r}")
    top = j[:, 2] + np.where(lk == 2, appr, 0.0)
    if (top > safe + 1e-9).any():
        i = int(np.argmax(top > safe + 1e-9))
        raise ValueError(f"safe_z_mm={safe:g} is below point {i} (Z {j[i, 2]:.4f} + approach)")
    fed = lk != 2
    stop = np.zeros(n, bool) if exact_stop is None else np.asarray(exact_stop, bool).reshape(-1)
    if stop.shape != (n,):
        raise ValueError("exact_stop must be (N,) bool")
    if (stop & ~fed).any():
        raise ValueError(f"exact_stop: point {int(np.flatnonzero(stop & ~fed)[0])} is reached "
                         "by a retract, not a fed move")
    if plunge_feed_mm_s is None:
        plunge = feed.copy()
    else:
        plunge = np.full(n, float(plunge_feed_mm_s))
    need = np.where(fed, feed, plunge)
    if not (np.isfinite(need) & (need > 0)).all():
        i = int(np.flatnonzero(~(np.isfinite(need) & (need > 0)))[0])
        raise ValueError(f"feed into point {i} must be a positive number, got {need[i]!r}")
    if feed_mode not in FEED_MODES:
        raise ValueError(f"feed_mode must be one of {', '.join(FEED_MODES)}, got {feed_mode!r}")
    tilt, cw = machine.axis_names[3], machine.axis_names[4]
    dec = (LINEAR_DECIMALS,) * 3 + (ANGLE_DECIMALS,) * 2
    letters = ("X", "Y", "Z", tilt, cw)
    ret = np.flatnonzero(lk == 2)
    cut = np.flatnonzero(fed)

    # The mode of every point's one G1 line (the plunge of a link-2 point, else its cut line).
    printed = np.column_stack([_rounded(j[:, a], dec[a]) for a in range(5)])
    prev_printed = np.vstack([printed[:1], printed[:-1]])
    turns = fed & (printed[:, 3:] != prev_printed[:, 3:]).any(axis=1)
    if feed_mode == "inverse-time":
        g93 = np.ones(n, bool)
    elif feed_mode == "mixed":
        g93 = turns
    else:
        g93 = np.zeros(n, bool)
    switch = g93 != np.concatenate([[False], g93[:-1]])   # the header says G94

    # Feed words: mm/min (FEED_DECIMALS) or inverse minutes (INVERSE_TIME_DECIMALS).
    z_retract = retract_heights(j, lk, safe, clear_z_mm, appr, clear_over_turns=clear_over_turns)
    plunge_len = np.where(appr > 0, appr, np.maximum(z_retract - j[:, 2], 0.0))
    if duration_s is not None:
        dur = np.asarray(duration_s, dtype=np.float64).reshape(-1)
        if dur.shape != (n,) or not (np.isfinite(dur[cut]) & (dur[cut] > 0)).all():
            raise ValueError("duration_s must be (N,) positive and finite on the fed moves")
        minutes = dur / 60.0
        step = np.diff(np.vstack([printed[:1], printed]), axis=0).astype(np.float64)
        step[:, :3] *= 10.0 ** -LINEAR_DECIMALS
        step[:, 3:] *= 10.0 ** -ANGLE_DECIMALS
        xyz = np.linalg.norm(step[:, :3], axis=1)
        ctrl_len = np.where(xyz > 0, xyz, np.linalg.norm(step[:, 3:], axis=1))
        with np.errstate(divide="ignore", invalid="ignore"):
            f94 = np.where(ctrl_len > 0, ctrl_len / minutes, feed * 60.0)
    else:
        if length_mm is None:
            tip = part_coords(machine, j[:, :3], j)
            seg = np.zeros(n)
            seg[1:] = np.linalg.norm(np.diff(tip, axis=0), axis=1)
        else:
            seg = np.asarray(length_mm, dtype=np.float64).reshape(-1)
            if seg.shape != (n,) or not (np.isfinite(seg) & (seg >= 0)).all():
                raise ValueError("length_mm must be (N,) finite and >= 0")
        minutes = seg / feed / 60.0
        f94 = feed * 60.0
    f93 = 1.0 / np.maximum(minutes, 1.0 / _MAX_INVERSE_TIME)
    f93_plunge = 1.0 / np.maximum(plunge_len / plunge / 60.0, 1.0 / _MAX_INVERSE_TIME)
    f_cut = np.where(g93, f93, f94)
    f_plunge = np.where(g93, f93_plunge, plunge * 60.0)
    _check_range("feed", f_cut[cut])
    _check_range("plunge feed", f_plunge[ret])
    f_pt = np.where(fed, f_cut, f_plunge)       # the F in force after point i's G1 line
    # G94 F words below the printed resolution would read as F0.
    low = ~g93 & (_rounded(f_pt, FEED_DECIMALS) <= 0)
    if low.any():
        i = int(np.flatnonzero(low)[0])
        raise ValueError(f"feed into point {i} prints as F0 (below 0.001 mm/min)")
    mode_word = np.zeros((n, 4), dtype=np.uint8)
    mode_word[switch & g93] = np.frombuffer(b"G93 ", dtype=np.uint8)
    mode_word[switch & ~g93] = np.frombuffer(b"G94 ", dtype=np.uint8)

    def f_word(idx: np.ndarray, values: np.ndarray, show: np.ndarray | None) -> np.ndarray:
        """F words of the lines of points ``idx``, G93 and G94 decimals row by row."""
        a = _word("F", values, INVERSE_TIME_DECIMALS, show)
        b = _word("F", values, FEED_DECIMALS, show)
        out = np.zeros((len(idx), max(a.shape[1], b.shape[1])), dtype=np.uint8)
        inv = g93[idx]
        out[inv, :a.shape[1]] = a[inv]
        out[~inv, :b.shape[1]] = b[~inv]
        return out

    rows: list[np.ndarray] = []
    keys: list[np.ndarray] = []
    # Retract blocks: five lines per link-2 point, keys 5i..5i+4.
    if len(ret):
        r = len(ret)
        jr = j[ret]
        rows.append(_lines([_literal("G0", r), _word("Z", z_retract[ret], LINEAR_DECIMALS)]))
        # At safe Z the tool clears the part in any table pose and over any X Y: the table
        # turns while X Y move, one rapid (at a lower retract Z the table stands still).
        rows.append(_lines([_literal("G0", r), _word("X", jr[:, 0], LINEAR_DECIMALS),
                            _word("Y", jr[:, 1], LINEAR_DECIMALS),
                            _word(tilt, jr[:, 3], ANGLE_DECIMALS),
                            _word(cw, jr[:, 4], ANGLE_DECIMALS)]))
        rows.append(_lines([_literal("G0", r), _word("Z", jr[:, 2] + appr, LINEAR_DECIMALS)]))
        rows.append(_lines([mode_word[ret], _literal("G1", r),
                            _word("Z", jr[:, 2], LINEAR_DECIMALS),
                            f_word(ret, f_plunge[ret], None)]))
        for s in (0, 1, 3, 4):
            keys.append(5 * ret + s)
        if appr <= 0:  # no approach line: plunge from safe Z
            keys[-2] = np.full(r, -1)
    # Cutting lines.
    if len(cut):
        c = len(cut)
        jc = j[cut]
        parts = [mode_word[cut], _literal("G1", c)]
        if modal:
            changed = [printed[cut, a] != printed[cut - 1, a] for a in range(5)]
            changed[0] = changed[0] | ~np.any(changed, axis=0)  # a repeated point keeps X
            for a in range(5):
                parts.append(_word(letters[a], jc[:, a], dec[a], changed[a]))
            # G93 lines always carry F; a G94 line when its printed F differs from the last.
            show_f = (g93[cut] | switch[cut]
                      | (_rounded(f_cut[cut], FEED_DECIMALS)
                         != _rounded(f_pt[cut - 1], FEED_DECIMALS)))
            parts.append(f_word(cut, f_cut[cut], show_f))
        else:
            for a in range(5):
                parts.append(_word(letters[a], jc[:, a], dec[a]))
            parts.append(f_word(cut, f_cut[cut], None))
        rows.append(_lines(parts))
        keys.append(5 * cut + 4)

    blend = "G64"
    if blend_tol_mm is not None:
        tol = float(blend_tol_mm)
        if not (math.isfinite(tol) and 0 < tol < _MAX_ABS):
            raise ValueError(f"blend_tol_mm must be positive, got {blend_tol_mm!r}")
        blend = f"G64 P{format_fixed(tol, LINEAR_DECIMALS)}"
    keys = [4 * k for k in keys]
    if stop.any():
        # G61 just before the first line of each run of exact-stop moves, G64 just after
        # its last (each move's line has key 5i + 4).
        edge = np.diff(np.concatenate([[0], stop.astype(np.int8), [0]]))
        first, last = np.flatnonzero(edge == 1), np.flatnonzero(edge == -1) - 1
        rows.append(_lines([_literal("G61", len(first))]))
        keys.append(4 * (5 * first + 4) - 1)
        rows.append(_lines([_literal(blend, len(last))]))
        keys.append(4 * (5 * last + 4) + 1)
    width = max(r.shape[1] for r in rows)
    body = np.zeros((sum(len(r) for r in rows), width), dtype=np.uint8)
    allkeys = np.concatenate(keys)
    order = np.argsort(allkeys, kind="stable")
    pos = 0
    stacked = []
    for r in rows:
        stacked.append((pos, len(r)))
        pos += len(r)
    for (p0, ln), r in zip(stacked, rows):
        body[p0:p0 + ln, : r.shape[1]] = r
    body = body[order[allkeys[order] >= 0]]
    flat = body.reshape(-1)
    text_body = flat[flat != 0].tobytes().decode("ascii")

    head = []
    for cmt in comments:
        clean = str(cmt).replace("(", "[").replace(")", "]").replace("\n", " ")
        head.append(f"({clean[:240]})")
    head.append("G21 G90 G94 G17 G40 G49")
    if blend_tol_mm is not None:
        head.append(blend)
    head += [
        f"T{int(tool_number)} M6",
        f"S{format_fixed(float(spindle_rpm), 1)} M3",
        f"G0 Z{format_fixed(safe, LINEAR_DECIMALS)}",
    ]
    tail = []
    if g93[-1]:
        tail.append("G94")
    tail += [f"G0 Z{format_fixed(safe, LINEAR_DECIMALS)}", "M5", "M30"]
    return "\n".join(head) + "\n" + text_body + "\n".join(tail) + "\n"


def format_fixed(value: float, decimals: int) -> str:
    """One fixed-point number as the writer prints it."""
    f = _fixed_field(np.array([value]), decimals).reshape(-1)
    return f[f != 0].tobytes().decode("ascii")


# --------------------------------------------------------------------------- reading

@dataclass(frozen=True, eq=False)
class Moves:
    """Motion lines of a program, in order.

    Attributes
    ----------
    joints : (M, 5) float
        Machine position after each move: X Y Z (mm), tilt, C (deg). The machine starts at
        all zeros (as ``rs274`` assumes).
    rapid : (M,) bool
        G0 moves.
    feed_mm_s : (M,) float
        Feed of each G1 move in mm/s (inverse time converted with the tip's travel in part
        coordinates); NaN for rapids.
    line : (M,) int
        1-based line number of each move.
    inverse_time : (M,) bool
        Moves programmed in G93.
    f_word : (M,) float
        The F in force for the move as written (mm/min, or 1/min in G93); NaN for rapids.
    axis_names : tuple of 5 str
    """

    joints: FloatArray
    rapid: BoolArray
    feed_mm_s: FloatArray
    line: IntArray
    inverse_time: BoolArray
    f_word: FloatArray
    axis_names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.line)


_COMMENT = re.compile(r"\([^)]*\)")
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"
_WORD = re.compile(r"([A-Z])(" + _NUM + ")")
_G_OK = {"17", "21", "20", "40", "49", "54", "61", "61.1", "64", "80", "90", "93", "94", "0", "1",
         "00", "01"}
_M_OK = {"0", "1", "2", "3", "4", "5", "6", "7", "8", "9", "30", "00", "01", "02", "03",
         "04", "05", "06", "07", "08", "09"}


_CHUNK_BYTES = 1 << 22
_POW10 = 10 ** np.arange(16, dtype=np.int64)

# Record columns: motion (-1 none, 0, 1), 5 axes, F (NaN = absent), inverse event (-1 none,
# 0 G94, 1 G93), scale event (NaN none, 1 or 25.4).
RECORD_COLUMNS = 9


def parse_line(raw: str, lineno: int, axis_index: dict, other_rotary: str, letters,
               fail) -> list[float] | None:
    """Tokenise and check one line; None for a line with nothing in it."""
    s = raw
    if "(" in s or ")" in s:
        s = _COMMENT.sub("", s)
        if "(" in s or ")" in s:
            raise fail(lineno, "unbalanced parenthesis")
    if ";" in s:
        s = s.split(";", 1)[0]
    s = s.replace(" ", "").replace("\t", "").upper()
    if not s or s == "%":
        return None
    words = _WORD.findall(s)
    if sum(len(w) + len(v) for w, v in words) != len(s):
        raise fail(lineno, f"malformed words in {raw.strip()!r}")
    rec = [-1.0] + [math.nan] * 6 + [-1.0, math.nan]
    gvals = [v.lstrip("+") for w, v in words if w == "G"]
    for letter, val in words:
        if letter in axis_index:
            k = 1 + axis_index[letter]
            if not math.isnan(rec[k]):
                raise fail(lineno, f"{letter} word repeated")
            rec[k] = float(val)
        elif letter == "G":
            g = val.lstrip("+")
            if g not in _G_OK:
                raise fail(lineno, f"unsupported G{val}")
            gv = float(g)
            if gv in (0.0, 1.0):
                rec[0] = gv
            elif gv in (93.0, 94.0):
                rec[7] = 1.0 if gv == 93.0 else 0.0
            elif gv in (20.0, 21.0):
                rec[8] = 25.4 if gv == 20.0 else 1.0
        elif letter == "M":
            if val.lstrip("+") not in _M_OK:
                raise fail(lineno, f"unsupported M{val}")
        elif letter == "F":
            rec[6] = float(val)
        elif letter in "NTS":
            pass
        elif letter in "PQ":
            if "64" not in gvals:
                raise fail(lineno, f"{letter} word without G64")
        elif letter == other_rotary:
            raise fail(lineno, f"{letter} word: machine axes are {' '.join(letters)}")
        else:
            raise fail(lineno, f"unsupported word {letter}{val}")
    if all(math.isnan(x) for x in rec[1:7]) and rec[0] < 0 and rec[7] < 0 and math.isnan(rec[8]):
        return None
    return rec


def _ffill(values: np.ndarray, start: float) -> np.ndarray:
    """Forward fill NaNs (modal values) with ``start`` before the first value."""
    ok = ~np.isnan(values)
    idx = np.where(ok, np.arange(len(values)), -1)
    np.maximum.accumulate(idx, out=idx)
    return np.where(idx >= 0, values[np.maximum(idx, 0)], start)


def fast_records(data: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                 letters: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Records of the lines in the writer's own form, parsed on the bytes with numpy.

    A line qualifies when it is ``G0`` or ``G1``, or ``G93 `` or ``G94 `` and then one of
    them (the writer's switches of feed mode), followed by words `` <L><number>`` with L in
    X Y Z tilt C F, in that order, numbers made of an optional '-', digits and at most one
    '.'. Anything else is left to the general parser.

    Returns
    -------
    lines : (k,) int
        Indices of the qualifying lines.
    rec : (k, RECORD_COLUMNS) float
    """
    length = ends - starts
    pad = np.concatenate([data, np.zeros(5, dtype=np.uint8)])
    pre = ((length >= 6) & (pad[starts] == ord("G")) & (pad[starts + 1] == ord("9"))
           & ((pad[starts + 2] == ord("3")) | (pad[starts + 2] == ord("4")))
           & (pad[starts + 3] == ord(" ")) & (pad[starts + 4] == ord("G")))
    if not pre.any():
        return _motion_records(data, starts, ends, letters)
    # The feed-mode word taken off the front (the bytes closed up), the rest read as a
    # motion line, and the mode put in the record as the general parser puts it.
    drop = np.zeros(len(data), dtype=bool)
    drop[(starts[pre][:, None] + np.arange(4)).ravel()] = True
    before = np.cumsum(pre) - pre
    idx, rec = _motion_records(data[~drop], starts - 4 * before, ends - 4 * (before + pre),
                               letters)
    mode = np.where(pad[starts + 2] == ord("3"), 1.0, 0.0)
    rec[:, 7] = np.where(pre[idx], mode[idx], rec[:, 7])
    return idx, rec


def _motion_records(data: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                    letters: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fast_records` of the lines that begin with ``G0`` or ``G1``."""
    nb = len(data)
    nlines = len(starts)
    length = ends - starts
    col_of = np.full(256, -1, dtype=np.int64)
    for c, ch in enumerate((*letters, "F")):
        col_of[ord(ch)] = c + 1
    allowed = np.zeros(256, dtype=bool)
    allowed[[ord(ch) for ch in "0123456789.- "]] = True
    allowed[col_of >= 0] = True
    if nb == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, RECORD_COLUMNS))
    pad = np.concatenate([data, np.zeros(3, dtype=np.uint8)])
    allowed[10] = True
    notallowed = ~allowed[data]
    notallowed[starts[length > 0]] = False  # the leading G, checked below
    bad_pos = np.flatnonzero(notallowed)
    bad_line = np.zeros(nlines, dtype=bool)
    bad_line[np.searchsorted(starts, bad_pos, side="right") - 1] = True
    std = (~bad_line & (length >= 2)
           & (pad[starts] == ord("G"))
           & ((pad[starts + 1] == ord("0")) | (pad[starts + 1] == ord("1")))
           & ((length == 2) | (pad[starts + 2] == ord(" "))))
    line_of = np.repeat(np.arange(nlines, dtype=np.int32), length + 1)[:nb]
    isdigit = (data >= 48) & (data <= 57)
    cd = np.zeros(nb + 1, dtype=np.int32)
    np.cumsum(isdigit.view(np.int8), dtype=np.int32, out=cd[1:])
    brk = np.concatenate([np.flatnonzero((data == 32) | (data == 10)), [nb]])
    for _ in range(3):  # demote lines that fail a check, then re-check
        in_std = std[line_of]
        in_std[starts[std] + 1] = False  # the motion digit is not a number word
        in_std[starts[std]] = False
        lpos = np.flatnonzero(in_std & (col_of[data] > 0))
        sp = np.flatnonzero(in_std & (data == 32))
        minus = np.flatnonzero(in_std & (data == ord("-")))
        fails = [line_of[sp[col_of[pad[sp + 1]] <= 0]],
                 line_of[lpos[pad[np.maximum(lpos - 1, 0)] != 32]],
                 line_of[minus[col_of[pad[np.maximum(minus - 1, 0)]] <= 0]]]
        ws = lpos + 1
        we = brk[np.searchsorted(brk, ws)]
        ndig = cd[we] - cd[ws]
        dots = np.flatnonzero(in_std & (data == ord(".")))
        dot_word = np.searchsorted(ws, dots, side="right") - 1
        ndot = np.bincount(dot_word, minlength=len(ws)) if len(ws) else np.zeros(0, np.int64)
        wl = line_of[lpos]
        wc = col_of[data[lpos]]
        same = wl[1:] == wl[:-1]
        fails += [wl[(ndig < 1) | (ndig > 15) | (ndot > 1)],
                  wl[1:][same & (wc[1:] <= wc[:-1])]]
        bad_lines = np.unique(np.concatenate(fails))
        if not len(bad_lines):
            break
        std[bad_lines] = False
    else:  # pragma: no cover - checks are local to a line, so this converges at once
        std[:] = False
        lpos = ws = we = ndig = wl = wc = np.zeros(0, dtype=np.int64)
    idx = np.flatnonzero(std)
    rec = np.full((len(idx), RECORD_COLUMNS), np.nan)
    rec[:, 7] = -1.0
    rec[:, 0] = pad[starts[idx] + 1] - 48.0
    if len(lpos):
        # Digits of the number words are contiguous and in word order.
        dpos = np.flatnonzero(isdigit & in_std)
        first = np.concatenate([[0], np.cumsum(ndig)[:-1]])
        word_of = np.repeat(np.arange(len(ws)), ndig)
        power = (first + ndig)[word_of] - np.arange(len(dpos)) - 1
        vals = (data[dpos].astype(np.int64) - 48) * _POW10[power]
        mant = np.add.reduceat(vals, first)
        nfrac = np.zeros(len(lpos), dtype=np.int64)
        if len(dots):
            nfrac[dot_word] = cd[we[dot_word]] - cd[dots + 1]
        value = mant.astype(np.float64) / 10.0 ** nfrac
        value = np.where(data[ws] == ord("-"), -value, value)
        row = np.searchsorted(idx, wl)
        rec[row, wc] = value
    return idx, rec


def read_program(text: str, machine: Machine | str | None = None, *,
                 name: str = "program", start=None) -> Moves:
    """Parse the moves of a program (what :func:`write_program` writes plus common variants).

    Accepts comments in parentheses and after ';', N words, lowercase, spaces inside words,
    ``%`` lines, G0 G1 G17 G20 G21 G40 G49 G54 G61 G64 (P Q) G80 G90 G93 G94, M0-M9 M30,
    T, S, F and the five axis words. Anything else (arcs, incremental mode, tool length
    offsets, subroutines, ...) is refused. A line with G0/G1 or axis words is one move (as in
    ``rs274``, even without axis words). Changing between G93 and G94 resets F to 0.

    Lines in the writer's own form are parsed on the bytes with numpy (:func:`fast_records`),
    the rest line by line; all modal state (positions, F, feed mode, units) is then resolved
    with numpy forward fills.

    Parameters
    ----------
    text : str
    machine : Machine or str, optional
        Gives the rotary letters; None: taken from the program (A or B, with C).
    name : str
        Named in error messages (e.g. the file name).
    start : (5,) float, or a function of :class:`Moves`, optional
        Where the machine stands before the program: the axes the first moves do not name
        keep these values (default zeros, as ``rs274`` assumes), as if the program were read
        behind a G0 to them. A function is given the moves read from zeros and returns the
        joints (or None: zeros); the text is read once either way.

    Raises
    ------
    ProgramError
        Unsupported or malformed words; the message names the line.
    """
    if machine is not None:
        mach = load_machine(machine)
        letters = mach.axis_names
    else:
        has_b = re.search(r"(?<![A-Z])B\s*[-+.\d]", _COMMENT.sub("", text.upper())) is not None
        letters = ("X", "Y", "Z", "B", "C") if has_b else ("X", "Y", "Z", "A", "C")
        mach = Machine(name="program", kind="xyzbc-trt" if has_b else "xyzac-trt")
    axis_index = {ch: i for i, ch in enumerate(letters)}
    other_rotary = "B" if letters[3] == "A" else "A"

    def fail(lineno: int, msg: str) -> ProgramError:
        return ProgramError(f"{name}: line {lineno}: {msg}")

    text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    data = np.frombuffer(text.encode("utf-8", errors="replace"), dtype=np.uint8)
    if len(data) == len(text):  # ASCII: byte offsets are character offsets
        nl = np.flatnonzero(data == 10)
        starts = np.concatenate([[0], nl + 1])
        ends = np.concatenate([nl, [len(data)]])
        # Chunks of about 4 MB keep the per-byte work arrays small.
        cuts = np.unique(np.concatenate([
            np.searchsorted(starts, np.arange(0, len(data), _CHUNK_BYTES)), [len(starts)]]))
        got = []
        for l0, l1 in zip(cuts[:-1].tolist(), cuts[1:].tolist()):
            b0, b1 = int(starts[l0]), int(ends[l1 - 1])
            idx, r = fast_records(data[b0:b1], starts[l0:l1] - b0, ends[l0:l1] - b0, letters)
            got.append((idx + l0, r))
        fast_idx = np.concatenate([g[0] for g in got]) if got else np.zeros(0, dtype=np.int64)
        fast_rec = np.vstack([g[1] for g in got]) if got else np.zeros((0, RECORD_COLUMNS))
    else:
        fast_idx, fast_rec = np.zeros(0, dtype=np.int64), np.zeros((0, RECORD_COLUMNS))
    is_fast = np.zeros(len(lines), dtype=bool)
    is_fast[fast_idx] = True
    slow_rows, slow_idx = [], []
    for i in np.flatnonzero(~is_fast).tolist():
        r = parse_line(lines[i], i + 1, axis_index, other_rotary, letters, fail)
        if r is not None:
            slow_rows.append(r)
            slow_idx.append(i)
    where = np.concatenate([fast_idx, np.array(slow_idx, dtype=np.int64)])
    rec = np.vstack([fast_rec,
                     np.array(slow_rows, dtype=np.float64).reshape(-1, RECORD_COLUMNS)])
    order = np.argsort(where, kind="stable")
    rec, lineno = rec[order], where[order] + 1
    # A number too long for a float reads as inf; axis values as large as _MAX_ABS are no
    # position of any machine (and would overflow the kinematics).
    big = np.isinf(rec).any(axis=1) | (np.abs(np.nan_to_num(rec[:, 1:7])) >= _MAX_ABS).any(axis=1)
    if big.any():
        i = int(np.flatnonzero(big)[0])
        raise fail(int(lineno[i]), f"a number out of range (|value| must stay below {_MAX_ABS:g})")

    scale = _ffill(rec[:, 8], 1.0)
    inv_event = np.where(rec[:, 7] >= 0, rec[:, 7], np.nan)
    inverse = _ffill(inv_event, 0.0) > 0.5
    f_raw = rec[:, 6].copy()
    if (f_raw < 0).any():
        i = int(np.flatnonzero(f_raw < 0)[0])
        raise fail(int(lineno[i]), "negative F")
    has_f = ~np.isnan(f_raw)
    # A change of feed mode resets F (as rs274 does); the line's own F comes after it.
    f_raw = np.where(~np.isnan(inv_event) & ~has_f, 0.0, f_raw)
    f_raw = np.where(has_f & ~inverse, f_raw * scale, f_raw)
    feed = _ffill(f_raw, 0.0)
    motion = _ffill(np.where(rec[:, 0] >= 0, rec[:, 0], np.nan), -1.0)
    axes_present = ~np.isnan(rec[:, 1:6])
    is_move = axes_present.any(axis=1) | (rec[:, 0] >= 0)
    bad = is_move & (motion < 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise fail(int(lineno[i]), "axis words with no motion mode (G0 or G1)")
    rapid_all = motion == 0
    bad = is_move & ~rapid_all & inverse & ~has_f
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise fail(int(lineno[i]), "G93 feed move without F")
    bad = is_move & ~rapid_all & ~(feed > 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise fail(int(lineno[i]), "feed move with no feed rate")
    vals = rec[:, 1:6].copy()
    vals[:, :3] *= scale[:, None]
    sel = np.flatnonzero(is_move)
    rapid = rapid_all[sel]
    fword = np.where(rapid, np.nan, feed[sel])
    inv = inverse[sel] & ~rapid

    def moves_from(j0: np.ndarray) -> Moves:
        joints = np.column_stack([_ffill(vals[sel, a], float(j0[a])) for a in range(5)]) \
            if len(sel) else np.zeros((0, 5))
        feed_mm_s = fword / 60.0
        if inv.any():
            tip = part_coords(mach, joints[:, :3], joints)
            prev = np.vstack([part_coords(mach, j0[None, :3], j0), tip[:-1]])
            dist = np.linalg.norm(tip - prev, axis=1)
            feed_mm_s = np.where(inv, dist * fword / 60.0, feed_mm_s)
        return Moves(joints=joints, rapid=rapid, feed_mm_s=feed_mm_s,
                     line=lineno[sel].astype(np.int64), inverse_time=inv, f_word=fword,
                     axis_names=tuple(letters))

    if start is None:
        return moves_from(np.zeros(5))
    if callable(start):
        j0 = start(moves_from(np.zeros(5)))
        if j0 is None:
            return moves_from(np.zeros(5))
    else:
        j0 = start
    return moves_from(np.asarray(j0, dtype=np.float64).reshape(5))
