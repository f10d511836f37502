"""Cutter location: the ball centre of every CC point, lifted clear of the design surface.

A ball of radius r centred at ``cc + r n`` touches the surface at ``cc`` only where the
surface's concave radius is at least r. In grooves and tight corners it would cut into the
walls beside ``cc``; there the ball is lifted along the tool axis until it touches without
penetrating (the "drop cutter" rule, along the axis), which leaves the groove uncut — the
verifier reports such areas as unreachable — but never gouges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ofdpath._types import BoolArray, FloatArray


@dataclass(frozen=True)
class Lift:
    """Ball centres after the lift.

    centre : (N, 3) float, mm.
    lift_mm : (N,) float, how far each centre moved along the axis.
    ok : (N,) bool, False where no lift up to ``max_lift_mm`` clears the surface.
    """

    centre: FloatArray
    lift_mm: FloatArray
    ok: BoolArray

    @property
    def n_lifted(self) -> int:
        return int(np.sum(self.lift_mm > 0))


def lift_clear(centre: FloatArray, axis: FloatArray, dist, radius_mm: float, *,
               tol_mm: float = 0.001, max_lift_mm: float | None = None, iters: int = 30) -> Lift:
    """Move every ball centre along its axis until it is at least ``radius_mm - tol_mm`` from
    the mesh.

    Parameters
    ----------
    centre, axis : (N, 3) float — ball centres (mm) and unit tool axes.
    dist : :class:`ofdpath.proximity.MeshDistance` of the design surface.
    radius_mm : ball radius.
    max_lift_mm : give up beyond this lift (default 3 r): the point is not machinable.
    """
    centre0 = np.asarray(centre, float)
    axis = np.asarray(axis, float)
    n = len(centre0)
    max_lift = 3.0 * radius_mm if max_lift_mm is None else float(max_lift_mm)
    target = radius_mm - tol_mm
    lift = np.zeros(n)
    d0 = dist.distance(centre0)
    todo = np.flatnonzero(d0 < target)
    # Bracket the smallest clear lift of each bad centre: lo is known to gouge, hi is known to
    # be clear. Newton-like steps from below until a clear lift is found, then bisection.
    lo = np.zeros(len(todo))
    hi = np.full(len(todo), np.inf)
    cur = np.zeros(len(todo))
    active = np.ones(len(todo), bool)
    for _ in range(iters):
        if not active.any():
            break
        k = np.flatnonzero(active)
        d, _, C = dist.closest(centre0[todo[k]] + cur[k, None] * axis[todo[k]])
        clear = d >= target
        hi[k[clear]] = np.minimum(hi[k[clear]], cur[k[clear]])
        lo[k[~clear]] = np.maximum(lo[k[~clear]], cur[k[~clear]])
        done = np.isfinite(hi[k]) & (hi[k] - lo[k] <= 0.25 * tol_mm)
        gave_up = ~np.isfinite(hi[k]) & (lo[k] > max_lift)
        active[k[done | gave_up]] = False
        k2 = k[~(done | gave_up)]
        if not len(k2):
            break
        bracketed = np.isfinite(hi[k2])
        # Newton-like guess for unbracketed points.
        sel = ~(done | gave_up)
        u = (centre0[todo[k2]] + cur[k2, None] * axis[todo[k2]]) - C[sel]
        u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
        rate = np.clip(np.sum(axis[todo[k2]] * u, axis=1), 0.2, 1.0)
        guess = cur[k2] + (radius_mm - d[sel] + 0.5 * tol_mm) / rate
        cur[k2] = np.where(bracketed, 0.5 * (lo[k2] + hi[k2]), guess)
    ok = np.ones(n, bool)
    good = np.isfinite(hi) & (hi <= max_lift)
    lift[todo[good]] = hi[good]
    ok[todo[~good]] = False
    centre = centre0 + lift[:, None] * axis
    return Lift(centre=centre, lift_mm=lift, ok=ok)


def push_clear(point: FloatArray, dist, radius_mm: float, *, tol_mm: float = 0.001,
               iters: int = 12) -> Lift:
    """Move every point closer than ``radius_mm - tol_mm`` to the mesh out to the offset
    surface along the distance gradient, i.e. to the nearest clear ball centre.

    Each round puts a bad point at ``r + tol/2`` from its closest surface point, along the line
    from that point; in a concave corner the rounds alternate between the walls and settle
    where the ball touches both. A point on the far side of its closest face (behind the
    design surface, or pushed there) fails: only the tool side is clear. Unlike
    :func:`lift_clear` this follows no tool axis, so a ball under a lip or beside a step comes
    out sideways, the shortest way, instead of up through the lip.

    Returns a :class:`Lift` whose ``lift_mm`` is the distance moved.
    """
    P0 = np.asarray(point, float).reshape(-1, 3)
    P = P0.copy()
    V, F = dist.V, dist.F
    target = radius_mm - tol_mm
    ok = np.ones(len(P), bool)
    todo = np.flatnonzero(dist.distance(P) < target)
    for _ in range(iters):
        if not len(todo):
            break
        d, face, C = dist.closest(P[todo])
        bad = d < target
        todo, d, face, C = todo[bad], d[bad], face[bad], C[bad]
        if not len(todo):
            break
        tri = V[F[face]]
        nf = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nf /= np.maximum(np.linalg.norm(nf, axis=1, keepdims=True), 1e-300)
        u = P[todo] - C
        side = np.sum(u * nf, axis=1)
        behind = side < -1e-9 * max(radius_mm, 1.0)
        ok[todo[behind]] = False
        u = np.where((d > 1e-9 * radius_mm)[:, None], u / np.maximum(d, 1e-300)[:, None], nf)
        P[todo] = C + (radius_mm + 0.5 * tol_mm) * u
        todo = todo[~behind]
    if len(todo):
        ok[todo[dist.distance(P[todo]) < target]] = False
    P = np.where(ok[:, None], P, P0)
    return Lift(centre=P, lift_mm=np.where(ok, np.linalg.norm(P - P0, axis=1), 0.0), ok=ok)


def clamp_to_cone(axis: FloatArray, max_angle_deg: float) -> FloatArray:
    """Unit axes tilted back toward +Z where their angle to +Z exceeds ``max_angle_deg``
    (azimuth kept; an axis pointing straight down takes azimuth +X).

    >>> clamp_to_cone(np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]), 60.0).round(6).tolist()
    [[0.866025, 0.0, 0.5], [0.0, 0.866025, 0.5]]
    """
    axis = np.asarray(axis, float)
    cz = np.cos(np.radians(max_angle_deg))
    over = axis[:, 2] < cz
    if not over.any():
        return axis
    out = axis.copy()
    h = axis[over, :2]
    hn = np.linalg.norm(h, axis=1, keepdims=True)
    h = np.where(hn > 1e-12, h / np.maximum(hn, 1e-12), np.array([1.0, 0.0]))
    sz = np.sqrt(max(1.0 - cz * cz, 0.0))
    out[over] = np.column_stack([sz * h, np.full(len(h), cz)])
    return out


def refine_segments(centre: FloatArray, axis: FloatArray, link, dist, radius_mm: float, *,
                    tol_mm: float = 0.002, rounds: int = 16, probes: int = 3,
                    probe_step_mm: float | None = None,
                    max_tilt_from_z_deg: float | None = None):
    """Insert lifted points into ball-centre segments that would cut into the surface.

    Between two clear centres the straight move can still dip below the offset surface (over
    a convex ridge, across a groove rim, or climbing out from under a lip). Every fed segment
    (``link`` 0 or 1 at its end) is probed at ``probes`` interior points, or more where it is
    long (at most ``probe_step_mm`` apart, default r/8); a segment that comes closer than
    ``radius_mm - tol_mm`` gets its midpoint inserted, moved clear by :func:`lift_clear` along
    the axis or by :func:`push_clear` along the distance gradient, whichever moves it less;
    repeated for a few rounds, all segments of a round at once. An inserted point takes the
    mean of its neighbours' axes, tilted back inside ``max_tilt_from_z_deg`` of +Z (the
    machine's tilt range) where the mean of two steep axes would leave it.

    Returns
    -------
    order : (M,) float — position of every output point in the input sequence (integers for
        the input points, fractions for inserted ones), increasing.
    centre, axis : (M, 3) — the refined centres and unit axes.
    contact, normal : (M, 3) — the contact point on the surface and the unit direction from it
        to the centre (for the input points: the closest point too).
    """
    centre = np.asarray(centre, float)
    axis = np.asarray(axis, float)
    link = np.asarray(link)
    pos = np.arange(len(centre), dtype=float)
    step = 0.125 * radius_mm if probe_step_mm is None else float(probe_step_mm)
    fed = np.concatenate([[False], link[1:] != 2])   # segment i-1 -> i is fed
    # Closest probe distance of every segment; only segments made by the last insertions are
    # probed again (the others have not moved).
    seg_d = np.full(max(len(centre) - 1, 0), np.inf)
    stale = np.ones(len(seg_d), bool)
    for _ in range(rounds):
        if len(centre) < 2:
            break
        idx = np.flatnonzero(stale)
        if len(idx):
            a, b = centre[idx], centre[idx + 1]
            # ``probes`` interior points, more on long segments: at most ``probe_step`` apart.
            k = np.maximum(probes, np.ceil(np.linalg.norm(b - a, axis=1) / step) - 1)
            k = k.astype(np.int64)
            seg = np.repeat(np.arange(len(idx)), k)
            j = np.arange(len(seg)) - np.repeat(np.cumsum(k) - k, k)
            f = (j + 1.0) / (k[seg] + 1.0)
            P = a[seg] + f[:, None] * (b - a)[seg]
            seg_d[idx] = np.minimum.reduceat(dist.distance(P), np.cumsum(k) - k)
        bad = np.flatnonzero(fed[1:] & (seg_d < radius_mm - tol_mm))
        if not len(bad):
            break
        mid = 0.5 * (centre[bad] + centre[bad + 1])
        ax = axis[bad] + axis[bad + 1]
        ax /= np.maximum(np.linalg.norm(ax, axis=1, keepdims=True), 1e-12)
        if max_tilt_from_z_deg is not None:
            ax = clamp_to_cone(ax, max_tilt_from_z_deg)
        lifted = lift_clear(mid, ax, dist, radius_mm, tol_mm=0.5 * tol_mm)
        pushed = push_clear(mid, dist, radius_mm, tol_mm=0.5 * tol_mm)
        # The nearer clear centre of the two: up the axis (over a ridge), or out along the
        # distance gradient (round a lip or a step edge the axis would run into).
        take = pushed.ok & (~lifted.ok | (pushed.lift_mm < lifted.lift_mm))
        new_centre = np.where(take[:, None], pushed.centre, lifted.centre)
        ins = bad + 1
        centre = np.insert(centre, ins, new_centre, axis=0)
        axis = np.insert(axis, ins, ax, axis=0)
        pos = np.insert(pos, ins, 0.5 * (pos[bad] + pos[bad + 1]))
        fed = np.insert(fed, ins, True)
        # Segment `bad` became two: (bad -> mid) and (mid -> bad + 1), both to be probed.
        seg_d = np.insert(seg_d, ins, np.inf)
        out = ins + np.arange(len(ins))              # the second halves in the new order
        stale = np.zeros(len(seg_d), bool)
        stale[out] = True
        stale[out - 1] = True
    _, _, contact = dist.closest(centre)
    normal = centre - contact
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return pos, centre, axis, contact, normal
