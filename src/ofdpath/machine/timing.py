"""Machining time: the paper's eq 2.8–2.9 with axis velocity limits, plus an estimate with
acceleration limits, plus retract/rapid/plunge time.

Eq 2.8: the feed of segment k (from CC point k to k+1) is

    F_k = min(F0, min_a v_a · l_k / d_{a,k}),

l_k the CC path length, d_{a,k} the travel of axis a (X Y Z of the programmed tip in machine
coordinates, mm; A/B and C in degrees against deg/s). Equivalently t_k = max(l_k / F0,
max_a d_{a,k} / v_a), which is how it is evaluated (no division by a zero travel).
Eq 2.9: T = Σ t_k.

Acceleration model (``Timing.time_accel_s``), per fed run (the points between two retracts):

* Along segment k the path speed s' (mm/s of the CC point) is capped by F_k and its rate by the
  tangential limit a_k = min_a A_a · l_k / d_{a,k} (each axis moves d_{a,k}/l_k per mm of path,
  so its acceleration is that times s'').
* At the junction between segments k and k+1 the axis velocities jump by s' · Δu_a, with
  u_a = d_{a}/l (signed). Requiring that this change is made with the axis acceleration A_a
  within the time spent around the junction, (l_k + l_{k+1}) / (2 s'), gives
  s'² ≤ A_a (l_k + l_{k+1}) / (2 |Δu_a|): the centripetal limit s'² ≤ A·R on a circle.
* A run starts and ends at rest. Junction speeds follow from a forward and a backward pass
  w_{j+1} = min(cap_{j+1}, w_j + 2 a_j l_j) on w = s'², solved in closed form with a cumulative
  minimum (no Python loop); each segment is then a trapezoid (or triangle) between its
  junction speeds.
* A segment with no CC travel but axis motion (a reorientation in place) is a rest-to-rest move
  of its slowest axis. Rapid phases are rest-to-rest trapezoids per axis at the rapid velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ofdpath._types import FloatArray, IntArray
from ofdpath.machine.machines import Machine

__all__ = ["segment_feed", "segment_time", "machining_time", "Timing", "trapezoid_time",
           "LIMIT_FEED", "LIMIT_RAPID"]

LIMIT_FEED = -1  # limiting_axis value: the programmed feed F0 governs
LIMIT_RAPID = -2  # limiting_axis value: a retract / rapid / plunge segment

_EPS_LEN = 1e-12


def _travel(j0: np.ndarray, j1: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(j1, dtype=np.float64) - np.asarray(j0, dtype=np.float64))


def segment_time(machine: Machine, joints0: FloatArray, joints1: FloatArray,
                 length_mm: FloatArray, feed_mm_s: FloatArray | float
                 ) -> tuple[FloatArray, FloatArray, IntArray]:
    """Eq 2.8 per segment, with the time and the limiting axis.

    Parameters
    ----------
    joints0, joints1 : (m, 5) float
        Joints at the start and end of each segment.
    length_mm : (m,) float
        CC path length l_k.
    feed_mm_s : float or (m,) float
        Programmed feed F0.

    Returns
    -------
    time_s : (m,) float
        t_k = max(l_k / F0, max_a d_{a,k} / v_a).
    feed_mm_s : (m,) float
        F_k = l_k / t_k (F0 where the segment has no length and no travel).
    limiting_axis : (m,) int
        0..4 the axis that caps the feed, or ``LIMIT_FEED`` (-1) when F0 governs.
    """
    d = _travel(joints0, joints1).reshape(-1, 5)
    ln = np.asarray(length_mm, dtype=np.float64).reshape(-1)
    if len(ln) != len(d):
        raise ValueError(f"length_mm must be ({len(d)},), got {np.shape(length_mm)}")
    f0 = np.broadcast_to(np.asarray(feed_mm_s, dtype=np.float64), ln.shape)
    if not (np.isfinite(f0) & (f0 > 0)).all():
        raise ValueError("feed_mm_s must be positive and finite")
    t_axis = d / machine.vmax
    ax = np.argmax(t_axis, axis=1) if len(d) else np.zeros(0, dtype=np.int64)
    t_ax = t_axis[np.arange(len(d)), ax] if len(d) else np.zeros(0)
    t_feed = ln / f0
    t = np.maximum(t_feed, t_ax)
    limiting = np.where(t_ax > t_feed, ax, LIMIT_FEED).astype(np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        feed = np.where(t > 0, ln / t, f0)
    return t, feed, limiting


def segment_feed(machine: Machine, joints0: FloatArray, joints1: FloatArray,
                 length_mm: FloatArray, feed_mm_s: FloatArray | float) -> FloatArray:
    """Actual feed per segment by eq 2.8: F_k = min(F0, min_a v_a l_k / d_{a,k}), (m,) mm/s.

    Axes that do not move impose nothing; see :func:`segment_time`.
    """
    return segment_time(machine, joints0, joints1, length_mm, feed_mm_s)[1]


def trapezoid_time(distance: FloatArray, vmax: FloatArray | float,
                   amax: FloatArray | float) -> FloatArray:
    """Rest-to-rest time over ``distance`` with speed cap vmax and acceleration amax.

    d ≥ v²/a: d/v + v/a (trapezoid); else 2·sqrt(d/a) (triangle).
    """
    d = np.abs(np.asarray(distance, dtype=np.float64))
    v = np.asarray(vmax, dtype=np.float64)
    a = np.asarray(amax, dtype=np.float64)
    full = d >= v * v / a
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(full, d / v + v / a, 2.0 * np.sqrt(d / a))


@dataclass(frozen=True, eq=False)
class Timing:
    """Machining time of a toolpath.

    Attributes
    ----------
    time_s : float
        Eq 2.9 over the fed segments (cut + fed links) plus the retract/rapid/plunge time.
    time_accel_s : float
        The same with acceleration limits (model in the module docstring); ≥ ``time_s``.
    cut_time_s, link_time_s, rapid_time_s : float
        Segments with link 0, link 1, and link 2 (retract, rapid, plunge; with ``safe_z_mm``
        also the first descent and the final retract).
    cut_accel_s, link_accel_s, rapid_accel_s : float
        The acceleration-limited counterparts.
    feed_mm_s : (N-1,) float
        Eq 2.8 feed of each segment (into point k+1); the programmed (plunge) feed on link-2
        segments.
    limiting_axis : (N-1,) int
        0..4 the axis that caps the feed, -1 the programmed feed, -2 a link-2 segment.
    segment_time_s : (N-1,) float
        t_k (link-2 segments: their retract + rapid + plunge time).
    length_mm : float
        CC path length of the fed segments.
    feed_mean_mm_s : float
        length_mm / (cut_time_s + link_time_s).
    capped_s : (5,) float
        Time the fed segments lose to each machine axis' speed limit (eq 2.8): the sum of
        t_k − l_k / F0 over the segments that axis caps, in axis order X Y Z A/B C.
    """

    time_s: float
    time_accel_s: float
    cut_time_s: float
    link_time_s: float
    rapid_time_s: float
    cut_accel_s: float
    link_accel_s: float
    rapid_accel_s: float
    feed_mm_s: FloatArray
    limiting_axis: IntArray
    segment_time_s: FloatArray
    length_mm: float
    feed_mean_mm_s: float
    capped_s: FloatArray = field(default_factory=lambda: np.zeros(5))

    def as_dict(self) -> dict:
        """Scalars for plan.json."""
        return {k: float(getattr(self, k)) for k in (
            "time_s", "time_accel_s", "cut_time_s", "link_time_s", "rapid_time_s",
            "cut_accel_s", "link_accel_s", "rapid_accel_s", "length_mm", "feed_mean_mm_s")}


def _link_phases(machine: Machine, j0: np.ndarray, j1: np.ndarray,
                 safe_z: float | np.ndarray | None,
                 approach: float, plunge: np.ndarray, accel: bool) -> np.ndarray:
    """Time of retract + (rotate while moving X Y) + descent + plunge from j0 (m,5) to j1 (m,5)."""
    rv, am = machine.rapid, machine.amax

    def move(d, axes):
        d = np.abs(d)
        if accel:
            t = trapezoid_time(d, rv[axes], am[axes])
        else:
            t = d / rv[axes]
        return t.max(axis=1) if t.ndim == 2 else t

    if safe_z is None:
        return move(j1 - j0, slice(None))
    up = move(np.maximum(safe_z - j0[:, 2], 0.0), 2)
    # At safe Z the table turns while X Y move (one rapid): the slower of the two.
    rot = move(j1[:, 3:] - j0[:, 3:], slice(3, 5))
    xy = move(j1[:, :2] - j0[:, :2], slice(0, 2))
    return up + np.maximum(rot, xy) + _descent(machine, j1[:, 2], safe_z, approach, plunge, accel)


def _descent(machine: Machine, z: np.ndarray, safe_z: float | np.ndarray, approach: float,
             plunge: np.ndarray, accel: bool) -> np.ndarray:
    rv, am = machine.rapid[2], machine.amax[2]
    if approach > 0:
        down = np.maximum(safe_z - z - approach, 0.0)
        last = np.full_like(z, approach)
    else:
        down = np.zeros_like(z)
        last = np.maximum(safe_z - z, 0.0)
    if accel:
        return trapezoid_time(down, rv, am) + trapezoid_time(last, plunge, am)
    return down / rv + last / plunge


def machining_time(machine: Machine, cc: FloatArray, joints: FloatArray,
                   feed_mm_s: FloatArray | float, link: np.ndarray, *,
                   safe_z_mm: float | None = None, approach_mm: float = 2.0,
                   plunge_feed_mm_s: float | None = None,
                   length_mm: FloatArray | None = None,
                   retract_z_mm: FloatArray | None = None) -> Timing:
    """Machining time of a toolpath (eq 2.8–2.9, links, and an acceleration-limited estimate).

    Parameters
    ----------
    machine : Machine
    cc : (N, 3) float
        CC points (mm); l_k = |cc[k+1] - cc[k]|.
    joints : (N, 5) float
        Machine joints of the points (from :func:`ofdpath.machine.ik.ik`).
    feed_mm_s : float or (N,) float
        Programmed feed F0 into each point (mm/s).
    link : (N,) int
        0 cut, 1 fed link, 2 retract + rapid + plunge before the point.
    safe_z_mm : float, optional
        As given to :func:`ofdpath.machine.gcode.write_program`: link-2 moves are timed as the program
        runs them (retract to safe Z, turn the table while moving X Y, rapid down to the approach height, plunge),
        including the first descent and the final retract. Without it a link-2 move is one
        rapid straight to the next point (slowest axis governs).
    approach_mm, plunge_feed_mm_s
        As for ``write_program`` (plunge feed default: the feed into the point).
    length_mm : (N-1,) float, optional
        Path length of each segment, replacing ``|cc[k+1] - cc[k]|`` (e.g. where the contact
        point stands still while the ball rolls over a groove rim).
    retract_z_mm : (N,) float, optional
        With ``safe_z_mm``: the Z the retract before each point rises to
        (:func:`ofdpath.machine.gcode.retract_heights`); safe Z without it.

    Returns
    -------
    Timing
    """
    cc = np.asarray(cc, dtype=np.float64)
    j = np.asarray(joints, dtype=np.float64)
    n = len(cc)
    if cc.shape != (n, 3) or j.shape != (n, 5) or n == 0:
        raise ValueError(f"cc must be (N, 3) and joints (N, 5), got {cc.shape} and {j.shape}")
    lk = np.asarray(link).astype(np.int64).reshape(-1)
    if lk.shape != (n,):
        raise ValueError(f"link must be ({n},), got {lk.shape}")
    f_in = np.broadcast_to(np.asarray(feed_mm_s, dtype=np.float64), (n,))
    if not (np.isfinite(f_in) & (f_in > 0)).all():
        raise ValueError("feed_mm_s must be positive and finite")
    plunge = f_in if plunge_feed_mm_s is None else np.full(n, float(plunge_feed_mm_s))
    safe = None if safe_z_mm is None else float(safe_z_mm)
    appr = float(approach_mm)

    seg_link = lk[1:]
    length = (np.linalg.norm(np.diff(cc, axis=0), axis=1) if length_mm is None
              else np.asarray(length_mm, dtype=np.float64))
    t, feed, limiting = segment_time(machine, j[:-1], j[1:], length, f_in[1:])
    rapid_seg = seg_link == 2
    fed = ~rapid_seg
    z_link = safe
    if safe is not None and retract_z_mm is not None:
        z_link = np.asarray(retract_z_mm, dtype=np.float64).reshape(-1)[1:][rapid_seg]
    t_link = _link_phases(machine, j[:-1][rapid_seg], j[1:][rapid_seg], z_link, appr,
                          plunge[1:][rapid_seg], accel=False)
    ta_link = _link_phases(machine, j[:-1][rapid_seg], j[1:][rapid_seg], z_link, appr,
                           plunge[1:][rapid_seg], accel=True)
    t = t.copy()
    t[rapid_seg] = t_link
    feed = np.where(rapid_seg, plunge[1:], feed)
    limiting = np.where(rapid_seg, LIMIT_RAPID, limiting)

    extra = extra_a = 0.0
    if safe is not None:  # first descent (the program starts at safe Z) and final retract
        z0 = j[:1, 2]
        extra = float(_descent(machine, z0, safe, appr, plunge[:1], False)[0])
        extra_a = float(_descent(machine, z0, safe, appr, plunge[:1], True)[0])
        up = max(safe - j[-1, 2], 0.0)
        extra += up / machine.rapid[2]
        extra_a += float(trapezoid_time(up, machine.rapid[2], machine.amax[2]))

    ta = _accel_times(machine, j, length, feed, fed)
    ta[rapid_seg] = ta_link
    cut = fed & (seg_link == 0)
    lnk = fed & (seg_link == 1)
    cut_t, link_t = float(t[cut].sum()), float(t[lnk].sum())
    rapid_t = float(t[rapid_seg].sum()) + extra
    cut_a, link_a = float(ta[cut].sum()), float(ta[lnk].sum())
    rapid_a = float(ta[rapid_seg].sum()) + extra_a
    total_len = float(length[fed].sum())
    fed_time = cut_t + link_t
    lost = np.where(fed & (limiting >= 0), t - length / f_in[1:], 0.0)
    capped = np.bincount(np.maximum(limiting, 0), weights=lost, minlength=5)[:5]
    return Timing(
        time_s=cut_t + link_t + rapid_t,
        time_accel_s=cut_a + link_a + rapid_a,
        cut_time_s=cut_t, link_time_s=link_t, rapid_time_s=rapid_t,
        cut_accel_s=cut_a, link_accel_s=link_a, rapid_accel_s=rapid_a,
        feed_mm_s=feed, limiting_axis=limiting.astype(np.int64), segment_time_s=t,
        length_mm=total_len,
        feed_mean_mm_s=total_len / fed_time if fed_time > 0 else 0.0,
        capped_s=capped,
    )


def _accel_times(machine: Machine, j: np.ndarray, length: np.ndarray, feed: np.ndarray,
                 fed: np.ndarray) -> np.ndarray:
    """Acceleration-limited time of every segment (values on non-fed segments are unused)."""
    m = len(length)
    if m == 0:
        return np.zeros(0)
    dj = np.diff(j, axis=0)
    am = machine.amax
    moving = length > _EPS_LEN
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(moving[:, None], dj / np.where(moving, length, 1.0)[:, None], 0.0)
        # Tangential limit: each axis' acceleration |u_a| s'' ≤ A_a.
        a_tan = np.min(np.where(np.abs(u) > 0, am / np.abs(u), np.inf), axis=1)
        # Junction limit between segments k and k+1 (points 1..m-1).
        du = np.abs(np.diff(u, axis=0))
        lsum = 0.5 * (length[:-1] + length[1:])
        vj2 = np.min(np.where(du > 0, am * lsum[:, None] / du, np.inf), axis=1)
    f = np.where(fed & moving, feed, 0.0)
    cap = np.empty(m + 1)  # squared speed caps at the points 0..m
    cap[0], cap[-1] = 0.0, 0.0
    cap[1:-1] = np.minimum(np.minimum(f[:-1], f[1:]) ** 2, vj2)
    # Rest at the ends of every fed run and around reorientations in place.
    stop = ~(fed & moving)
    cap[:-1][stop] = 0.0
    cap[1:][stop] = 0.0
    fmax2 = float(max(f.max(initial=0.0), 1e-9)) ** 2
    with np.errstate(invalid="ignore"):
        b = np.where(fed & moving, np.minimum(2.0 * a_tan * length, 4.0 * fmax2), 0.0)

    def sweep(cap_, b_):
        s = np.concatenate([[0.0], np.cumsum(b_)])
        return s + np.minimum.accumulate(cap_ - s)

    w = np.minimum(sweep(cap, b), sweep(cap[::-1], b[::-1])[::-1])
    w = np.maximum(w, 0.0)
    v0, v1 = np.sqrt(w[:-1]), np.sqrt(w[1:])
    a = a_tan
    ta = np.zeros(m)
    run = fed & moving
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        F = np.where(run, f, 1.0)
        d_acc = np.where(np.isinf(a), 0.0, (F * F - v0 * v0) / (2 * a))
        d_dec = np.where(np.isinf(a), 0.0, (F * F - v1 * v1) / (2 * a))
        cruise = d_acc + d_dec <= length
        t_trap = (np.where(np.isinf(a), 0.0, (F - v0) / a + (F - v1) / a)
                  + (length - d_acc - d_dec) / F)
        vp = np.sqrt(np.maximum((2 * a * length + v0 * v0 + v1 * v1) / 2.0, 0.0))
        vp = np.minimum(vp, F)
        t_tri = (vp - v0) / a + (vp - v1) / a
        ta = np.where(run, np.where(cruise, t_trap, t_tri), 0.0)
    # Reorientation in place (fed, no CC travel): slowest axis, rest to rest.
    still = fed & ~moving
    if still.any():
        tt = trapezoid_time(np.abs(dj[still]), machine.vmax, am)
        ta[still] = np.nan_to_num(tt, nan=0.0).max(axis=1)
    return ta


def time_floor(V: FloatArray, F: IntArray, mrr_mm2_s: FloatArray) -> float:
    """A lower bound of the cutting time of any finishing program on the surface, seconds.

    Each vertex owns a third of its faces' area ``a_v``; at best it is cut at the largest
    removal rate any feed direction offers there, ``MRR*_v = w(f*) F(f*)`` (eq 2.1-2.2: the
    OFD maximises it), so no toolpath whose tracks keep within eq 2.1's strip width removes
    the surface faster: ``T >= sum_v a_v / MRR*_v``. Links, retracts and rapids come on top.
    Vertices where the ball does not fit (MRR NaN) are left out, as the programs leave them.

    Parameters
    ----------
    V : (n, 3) float64, mm
    F : (m, 3) int64
    mrr_mm2_s : (n,) float64, the feed field's ``mrr`` (mm^2/s)

    Examples
    --------
    >>> from ofdpath.surface.builtin import plane
    >>> V, F = plane(10.0, 11)                 # 10 x 10 mm
    >>> round(time_floor(V, F, np.full(len(V), 2.0)), 9)   # 100 mm^2 at 2 mm^2/s
    50.0
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    mrr = np.asarray(mrr_mm2_s, dtype=np.float64)
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    area_v = np.bincount(F.ravel(), weights=np.repeat(a / 3.0, 3), minlength=len(V))
    ok = np.isfinite(mrr) & (mrr > 0)
    return float(np.sum(area_v[ok] / mrr[ok]))
