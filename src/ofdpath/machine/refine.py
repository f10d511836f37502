"""Kinematic (nonlinearity) error control: points inserted where the controller's joint-linear
motion would take the ball centre off the chord (the kinematics stage, after :func:`ik`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.machine.ik import fk, machine_coords, tool_axis
from ofdpath.machine.machines import Machine

__all__ = ["Refined", "refine_path"]


@dataclass(frozen=True, eq=False)
class Refined:
    """A path with points inserted against the kinematic (nonlinearity) error.

    Attributes
    ----------
    joints : (M, 5) float
        The refined joints; M >= N.
    index : (M,) int64
        For each point, the original point i at the end of the segment it lies on
        (``i - 1 -> i``); for an original point, its own index.
    frac : (M,) float
        Position along that segment, in (0, 1]; exactly 1 for the original points.
    max_dev_mm : float
        Largest ball-centre deviation from the chords left after refinement (sampled).
    rounds : int
        Refinement rounds run.
    """

    joints: FloatArray
    index: IntArray
    frac: FloatArray
    max_dev_mm: float
    rounds: int

    @property
    def inserted(self) -> BoolArray:
        """(M,) bool, True for the inserted points."""
        return self.frac < 1.0

    @property
    def n_inserted(self) -> int:
        return int(np.count_nonzero(self.frac < 1.0))

    def take(self, values: FloatArray, *, unit: bool = False) -> FloatArray:
        """Per-point values (N, ...) carried to the refined path: linear along each segment.

        ``unit=True`` renormalises rows (normals, axes).
        """
        v = np.asarray(values)
        out = v[self.index].astype(np.float64, copy=True)
        ins = np.flatnonzero(self.frac < 1.0)
        if len(ins):
            f = self.frac[ins].reshape((-1,) + (1,) * (v.ndim - 1))
            out[ins] = v[self.index[ins] - 1] * (1.0 - f) + v[self.index[ins]] * f
        if unit:
            out /= np.linalg.norm(out, axis=-1, keepdims=True)
        return out

    def take_int(self, values: IntArray) -> IntArray:
        """Integer labels (track ids) carried to the refined path: those of the segment end."""
        return np.asarray(values)[self.index]

    def take_link(self, link: IntArray) -> np.ndarray:
        """Link codes on the refined path: the original code at original points, 0 (cut) at
        the inserted ones (they continue the move they split)."""
        out = np.asarray(link)[self.index].copy()
        out[self.frac < 1.0] = 0
        return out


def _segment_deviation(machine: Machine, joints: np.ndarray, target: np.ndarray,
                       seg: np.ndarray, radius: float, samples: int) -> np.ndarray:
    """Max distance (mm) of the joint-linear ball centre of segments seg -> seg+1 from the
    chord between their target centres, at ``samples - 1`` interior sub-samples."""
    if len(seg) == 0:
        return np.zeros(0)
    s = np.arange(1, samples) / samples
    j0, j1 = joints[seg], joints[seg + 1]
    J = (j0[:, None, :] + s[None, :, None] * (j1 - j0)[:, None, :]).reshape(-1, 5)
    tip, ax = fk(machine, J)
    c = (tip + radius * ax).reshape(len(seg), samples - 1, 3)
    a, b = target[seg], target[seg + 1]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    t = np.clip(np.einsum("kij,kj->ki", c - a[:, None], ab) / L2[:, None], 0.0, 1.0)
    near = a[:, None] + t[..., None] * ab[:, None]
    return np.linalg.norm(c - near, axis=2).max(axis=1)


def refine_path(machine: Machine, joints: FloatArray, link: IntArray, *, tool_radius_mm: float,
                centres: FloatArray | None = None, tol_mm: float = 0.005, samples: int = 16,
                max_rounds: int = 6, max_split: int = 64,
                unsplit: BoolArray | None = None) -> Refined:
    """Insert points where joint-linear motion would move the ball centre off the path.

    The controller interpolates every joint linearly between two program points; seen from
    the rotating part, the ball centre then follows a curve, not the chord between the
    intended centres. Each round measures, for every fed segment at once (link of its end
    != 2), the largest distance of the ball centre from the chord at ``samples - 1`` interior
    sub-samples, and splits each segment over ``tol_mm`` into n equal parts
    (n ≈ sqrt(dev / tol), the error being quadratic in the step). An inserted point has
    rotary joints linear between its neighbours and X Y Z chosen so its ball centre is
    exactly on the chord; rounds repeat until every segment is within tolerance.

    Parameters
    ----------
    machine : Machine
    joints : (N, 5) float
        Joints of the path (from :func:`ik`, ball centres exact).
    link : (N,) int
        0 cut, 1 fed link, 2 retract before the point (that move is not refined).
    tool_radius_mm : float
        Ball radius r (centre = tip + r·axis).
    centres : (N, 3) float, optional
        Intended ball centres (part coordinates, mm); default: those of ``joints``.
    tol_mm : float
        Largest allowed deviation of the ball centre from the chord (default 0.005 mm).
    samples : int
        Sub-samples per segment in each round.
    max_rounds, max_split : int
        Rounds of refinement and the most parts a segment is split into per round.
    unsplit : (N,) bool, optional
        Segments (by their end point) left as they are: moves clear of the part whose path
        does not matter (a cutter turned in place, lifted).

    Returns
    -------
    Refined
        Joints and the map from the refined points to the original ones; carry cc, normal,
        axis, track and link with ``take`` / ``take_int`` / ``take_link``.
    """
    J = np.asarray(joints, dtype=np.float64).reshape(-1, 5)
    lk = np.asarray(link).reshape(-1)
    n = len(J)
    if lk.shape != (n,):
        raise ValueError(f"link must be ({n},), got {lk.shape}")
    if not (np.isfinite(tol_mm) and tol_mm > 0):
        raise ValueError(f"tol_mm must be positive, got {tol_mm!r}")
    r = float(tool_radius_mm)
    if centres is None:
        tip, ax = fk(machine, J)
        C = tip + r * ax
    else:
        C = np.asarray(centres, dtype=np.float64).reshape(-1, 3).copy()
        if len(C) != n:
            raise ValueError(f"centres must be ({n}, 3), got {np.shape(centres)}")
    u = np.arange(n, dtype=np.float64)  # position: original index, fractions in between
    fed = np.zeros(n, bool)
    fed[1:] = lk[1:] != 2  # segment k-1 -> k is fed (joint-linear)
    if unsplit is not None:
        fed &= ~np.asarray(unsplit, bool).reshape(-1)
    aim = 0.8 * tol_mm  # measure against a margin: the sampled maximum may miss the peak
    rounds = 0
    dev = np.zeros(0)
    # The deviation of the segment into every point; a round measures only the segments a
    # split made (the others have the same ends, and keep their deviation).
    dev_in = np.zeros(n)
    fresh = fed.copy()

    def measure() -> tuple[np.ndarray, np.ndarray]:
        new = np.flatnonzero(fresh[1:])
        dev_in[new + 1] = _segment_deviation(machine, J, C, new, r, samples)
        seg = np.flatnonzero(fed[1:])
        return seg, dev_in[seg + 1]

    for rounds in range(1, max_rounds + 1):
        seg, dev = measure()
        over = dev > aim
        if not over.any():
            break
        s_over = seg[over]
        parts = np.clip(np.ceil(np.sqrt(dev[over] / aim) * 1.05), 2, max_split).astype(np.int64)
        k = np.repeat(s_over, parts - 1)
        # Fractions j / p for j = 1 .. p-1 of every split segment (vectorised ragged range).
        starts = np.cumsum(parts - 1) - (parts - 1)
        jj = np.arange(len(k)) - np.repeat(starts, parts - 1) + 1
        f = jj / np.repeat(parts, parts - 1)
        Jn = J[k] + f[:, None] * (J[k + 1] - J[k])
        Cn = C[k] + f[:, None] * (C[k + 1] - C[k])
        tn = tool_axis(machine, Jn)
        Jn[:, :3] = machine_coords(machine, Cn - r * tn, Jn)
        un = u[k] + f * (u[k + 1] - u[k])
        order = np.argsort(np.concatenate([u, un]), kind="stable")
        J = np.concatenate([J, Jn])[order]
        C = np.concatenate([C, Cn])[order]
        u = np.concatenate([u, un])[order]
        fed = np.concatenate([fed, np.ones(len(un), bool)])[order]
        dev_in = np.concatenate([dev_in, np.zeros(len(un))])[order]
        # New: the segments into the inserted points and into the point after each.
        added = np.concatenate([np.zeros(len(order) - len(un), bool), np.ones(len(un), bool)])[order]
        fresh = added.copy()
        fresh[1:] |= added[:-1]
        fresh &= fed
    else:
        seg, dev = measure()
    index = np.ceil(u - 1e-12).astype(np.int64)
    frac = np.where(np.abs(u - np.round(u)) < 1e-12, 1.0, u - (index - 1))
    index = np.where(frac == 1.0, np.round(u).astype(np.int64), index)
    return Refined(joints=J, index=index, frac=frac,
                   max_dev_mm=float(dev.max()) if len(dev) else 0.0, rounds=rounds)
