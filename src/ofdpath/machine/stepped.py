"""Rotary axes held in steps: few, larger rotary moves instead of one at every CC point.

LinuxCNC 2.9 blends a program block that moves a rotary axis parabolically: planned to stop
at its end, at half its acceleration, the next block starting while it brakes. A block that
turns the table by Δθ therefore lasts at least about ``2 sqrt(Δθ / (a/2))`` whatever its
feed (a the rotary acceleration), and N such blocks turning Θ in all take about
``2 sqrt(N Θ / (a/2))``: a surface that needs the table to turn is cut fastest with the turn
in as few blocks as the kinematic tolerance allows, the blocks between them moving X Y Z
only (those the controller joins tangentially or by arcs at full feed).

:func:`hold_rotaries` draws such a program from the one that turns at every point. Along each
run of fed moves (between retracts) the rotary joints are held constant over stretches; each
stretch's value keeps the tilt joint within ``tol_deg`` of every one of its points' own and
the turn joint within ``tol_deg / sin(tilt)`` (the same angle of the axis; the axis within
``√2 tol_deg`` of its own), chosen as the middle of what the stretch allows; a stretch ends when no common value
is left (the fewest stretches for that band, the greedy stabbing of intervals). A point whose
held axis the caller's check refuses (the tilt cone about its normal, the machine's tilt
range, the shank and holder) is given again with half the band, and in the end its own axis.
The ball centres do not move: X Y Z are those of the tip below the same centre on the held
axis; the caller's kinematic refinement then splits a step block that strays off its chord.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ofdpath import _jit
from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.machine.ik import machine_coords, tool_axis
from ofdpath.machine.machines import Machine

__all__ = ["hold_rotaries", "stretches", "HOLD_TOL_DEG"]

#: Default band (deg) a held axis may keep from each point's own axis.
HOLD_TOL_DEG = 1.5
#: Below this tilt (deg) the turn joint's band is that of this tilt (C is nearly free there).
_FREE_TILT_DEG = 2.0


def _stab_py(lo, hi, boundary, label, held_lo, held_hi):  # pragma: no cover - compiled
    """Greedy stabbing of the bands ``[lo, hi] (N, k)`` (see :func:`stretches`): fills
    ``label`` and the rows of ``held_lo``/``held_hi`` (the intersection of each stretch's
    bands) and returns the number of stretches."""
    n, k = lo.shape
    s = -1
    cur_lo = np.empty(k)
    cur_hi = np.empty(k)
    for i in range(n):
        ok = s >= 0 and not boundary[i]
        if ok:
            for j in range(k):
                if max(cur_lo[j], lo[i, j]) > min(cur_hi[j], hi[i, j]):
                    ok = False
                    break
        if ok:
            for j in range(k):
                cur_lo[j] = max(cur_lo[j], lo[i, j])
                cur_hi[j] = min(cur_hi[j], hi[i, j])
            label[i] = s
            continue
        if s >= 0:
            for j in range(k):
                held_lo[s, j] = cur_lo[j]
                held_hi[s, j] = cur_hi[j]
        s += 1
        for j in range(k):
            cur_lo[j] = lo[i, j]
            cur_hi[j] = hi[i, j]
        label[i] = s
    if s >= 0:
        for j in range(k):
            held_lo[s, j] = cur_lo[j]
            held_hi[s, j] = cur_hi[j]
    return s + 1


def stretches(rot: FloatArray, band: FloatArray, boundary: BoolArray, *,
              compiled: bool = True, bounds: bool = False):
    """The fewest stretches of consecutive points with a common value within each point's band.

    Parameters
    ----------
    rot : (N, k) float
        Values per point (rotary joints, deg; the turn joint unwrapped along the path).
    band : (N, k) float
        Half-width of each point's band (deg).
    boundary : (N,) bool
        Points that start a stretch of their own (a new run, a point kept exact).
    compiled : bool
        Use the compiled kernel (from ``_jit.NUMBA_MIN`` points); False runs the plain Python one.
    bounds : bool
        Also return the intersection ``(lo, hi)`` of each stretch's bands, ``(S, k)`` each.

    Returns
    -------
    label : (N,) int64
        Stretch of each point, non-decreasing from 0.
    held : (S, k) float
        The value of each stretch: the middle of the intersection of its points' bands.
    """
    rot = np.asarray(rot, np.float64)
    band = np.asarray(band, np.float64)
    n, k = rot.shape
    lo = np.ascontiguousarray(rot - band)
    hi = np.ascontiguousarray(rot + band)
    label = np.zeros(n, np.int64)
    held_lo = np.empty((n, k))
    held_hi = np.empty((n, k))
    kern = None
    if compiled and n >= _jit.NUMBA_MIN:
        got = _jit.compiled(globals(), ("_stab_py",))
        kern = got[0] if got is not None else None
    m = (kern or _stab_py)(lo, hi, np.ascontiguousarray(boundary, np.bool_), label,
                           held_lo, held_hi)
    if bounds:
        return label, 0.5 * (held_lo[:m] + held_hi[:m]), (held_lo[:m], held_hi[:m])
    return label, 0.5 * (held_lo[:m] + held_hi[:m])


def hold_rotaries(machine: Machine, joints: FloatArray, link: IntArray, centre: FloatArray, *,
                  tool_radius_mm: float, tol_deg: float = HOLD_TOL_DEG,
                  exact: BoolArray | None = None,
                  admissible: Callable[[IntArray, FloatArray], BoolArray] | None = None,
                  levels: int = 3) -> tuple[FloatArray, int]:
    """Joints whose rotary axes are held over stretches of each fed run (module docstring).

    Parameters
    ----------
    machine : Machine
    joints : (N, 5) float
        The program's joints (ball centres exact), rotary joints continuous along the path.
    link : (N,) int
        0 cut, 1 fed link, 2 retract before the point: a retract starts a new run.
    centre : (N, 3) float
        Ball centres (part coordinates) the new joints keep.
    tool_radius_mm : float
        Ball radius r (tip = centre - r axis).
    tol_deg : float
        Band of the held axis about each point's own one (deg); 0 leaves the joints as they are.
    exact : (N,) bool, optional
        Points that keep their own axis (retract ends, axes chosen to clear a line).
    admissible : callable, optional
        ``admissible(rows, axes) -> (len(rows),) bool``: whether the held axes (part
        coordinates) may be used at those points.
    levels : int
        Halvings of the band tried for stretches with a refused point before such points
        keep their own axis.

    Returns
    -------
    joints : (N, 5) float
    n_rotary : int
        Fed moves that still turn a rotary axis.
    """
    j0 = np.asarray(joints, np.float64)
    n = len(j0)
    lk = np.asarray(link)
    if n < 3 or tol_deg <= 0:
        return j0.copy(), _rotary_moves(j0, lk)
    fixed = np.zeros(n, bool) if exact is None else np.asarray(exact, bool).copy()
    fixed[0] = True
    new_run = np.concatenate([[True], lk[1:] == 2])
    # Runs' end points (the one before each retract, and the last) keep their own axes.
    fixed |= np.concatenate([lk[1:] == 2, [True]])
    rot = j0[:, 3:5]
    sin_t = np.sin(np.radians(np.maximum(np.abs(rot[:, 0]), _FREE_TILT_DEG)))
    out_rot = rot.copy()
    todo = ~fixed
    tol = float(tol_deg)
    for level in range(levels + 1):
        if not todo.any():
            break
        band = np.column_stack([np.full(n, tol), np.minimum(tol / sin_t, 180.0)])
        boundary = new_run | ~todo | np.concatenate([[True], ~todo[:-1]])
        label, held = stretches(rot, band, boundary)
        cand = held[label]
        rows = np.flatnonzero(todo)
        ok = np.ones(len(rows), bool)
        if admissible is not None and len(rows):
            trial = np.concatenate([np.zeros((len(rows), 3)), cand[rows]], axis=1)
            ok = np.asarray(admissible(rows, tool_axis(machine, trial)), bool)
        # A stretch is taken whole or not at all: a refused point sends its stretch to the
        # next, narrower band.
        bad_label = np.zeros(len(held), bool)
        bad_label[label[rows[~ok]]] = True
        take = rows[~bad_label[label[rows]]]
        out_rot[take] = cand[take]
        todo[take] = False
        tol *= 0.5
    out = j0.copy()
    out[:, 3:5] = out_rot
    changed = np.flatnonzero(np.any(out_rot != rot, axis=1))
    if len(changed):
        axis = tool_axis(machine, out[changed])
        tip = centre[changed] - tool_radius_mm * axis
        out[changed, :3] = machine_coords(machine, tip, out[changed])
    return out, _rotary_moves(out, lk)


def _rotary_moves(joints: FloatArray, link: IntArray) -> int:
    """Fed moves (link != 2 at their end) that change a rotary joint."""
    if len(joints) < 2:
        return 0
    turn = np.any(np.abs(np.diff(joints[:, 3:5], axis=0)) > 1e-9, axis=1)
    return int(np.count_nonzero(turn & (np.asarray(link)[1:] != 2)))

