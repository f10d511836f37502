"""Cutter location: the ball centre of every CC point, lifted clear of the design surface.

A ball of radius r centred at ``cc + r n`` touches the surface at ``cc`` only where the
surface's concave radius is at least r. In grooves and tight corners it would cut into the
walls beside ``cc``; there the ball is lifted along the tool axis until it touches without
penetrating (the "drop cutter" rule, along the axis), which leaves the groove uncut — the
verifier reports such areas as unreachable — but never gouges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray

#: How far (mm) the tool moves along its axis between the approach point and the point it
#: cuts (``G0`` down to there, ``G1`` the rest: :func:`ofdpath.machine.gcode.write_program`'s
#: ``approach_mm``); a retract rises this far from the point before its rapid part.
APPROACH_MM = 2.0
#: The least clearance (mm) of the ball and the shank from the whole part along every rapid:
#: the retract, approach and plunge line of every end is accepted only where, beyond
#: :data:`APPROACH_MM` from the point, it keeps this much more than the cutter's radius from
#: the mesh (:func:`clear_retracts`); the traverses above the part keep more (the part's top
#: plus the ball's radius plus 2 mm, or safe Z where the table turns).
RAPID_CLEARANCE_MM = 0.25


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
    dist : :class:`ofdpath.surface.proximity.MeshDistance` of the design surface.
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
                    probe_step_mm: float | None = None, break_tol_mm: float = 0.005,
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
    broken : (M,) bool — fed segments into these points that no inserted point clears (its
        midpoint can be moved clear neither way, or it still dips more than ``break_tol_mm``
        after the last round, e.g. a link across a thin wall): the tool must retract before
        them instead.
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
    stuck = np.zeros(len(seg_d), bool)          # segment i -> i+1 cannot be cleared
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
        bad = np.flatnonzero(fed[1:] & (seg_d < radius_mm - tol_mm) & ~stuck)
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
        none = ~pushed.ok & ~lifted.ok
        stuck[bad[none]] = True
        bad, new_centre, ax = bad[~none], new_centre[~none], ax[~none]
        if not len(bad):
            continue
        ins = bad + 1
        centre = np.insert(centre, ins, new_centre, axis=0)
        axis = np.insert(axis, ins, ax, axis=0)
        pos = np.insert(pos, ins, 0.5 * (pos[bad] + pos[bad + 1]))
        fed = np.insert(fed, ins, True)
        # Segment `bad` became two: (bad -> mid) and (mid -> bad + 1), both to be probed.
        seg_d = np.insert(seg_d, ins, np.inf)
        stuck = np.insert(stuck, ins, False)
        out = ins + np.arange(len(ins))              # the second halves in the new order
        stale = np.zeros(len(seg_d), bool)
        stale[out] = True
        stale[out - 1] = True
    # Segments still dipping after the last round (probed once more where they changed).
    idx = np.flatnonzero(stale & fed[1:])
    if len(idx):
        a, b = centre[idx], centre[idx + 1]
        f = np.linspace(0.0, 1.0, probes + 2)[1:-1]
        P = a[:, None] + f[None, :, None] * (b - a)[:, None]
        seg_d[idx] = dist.distance(P.reshape(-1, 3)).reshape(len(idx), probes).min(axis=1)
    broken = np.zeros(len(centre), bool)
    broken[1:] = fed[1:] & (stuck | (seg_d < radius_mm - break_tol_mm))
    _, _, contact = dist.closest(centre)
    normal = centre - contact
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return pos, centre, axis, contact, normal, broken


def fibonacci_sphere(n: int) -> FloatArray:
    """``n`` unit vectors spread evenly over the sphere."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    s = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    return np.column_stack([s * np.cos(phi), s * np.sin(phi), z])


def nearest_passing(pref: FloatArray, cand: FloatArray, allowed: BoolArray, test, *,
                    batch: int = 16) -> IntArray:
    """For each of ``m`` points, the candidate direction nearest its preferred one that is
    allowed and passes ``test``.

    Parameters
    ----------
    pref : (m, 3) unit vectors; cand : (k, 3) unit candidates; allowed : (m, k) bool.
    test : ``test(rows (q,), cand_idx (q,)) -> (q,) bool``, vectorised over (point,
        candidate) pairs; it is called on ``batch`` candidates per point at a time, nearest
        first, and only for points that have not found one yet.

    Returns
    -------
    found : (m,) int64 — the candidate index, -1 where none passes.
    """
    m = len(pref)
    found = np.full(m, -1, np.int64)
    if not m or not len(cand):
        return found
    rank = np.argsort(np.where(allowed, -(pref @ cand.T), np.inf), axis=1)
    n_ok = allowed.sum(axis=1)
    for b0 in range(0, len(cand), batch):
        todo = np.flatnonzero((found < 0) & (n_ok > b0))
        if not len(todo):
            break
        pick = rank[todo, b0:b0 + batch]
        valid = (np.arange(pick.shape[1])[None, :] < (n_ok[todo] - b0)[:, None]).ravel()
        rows = np.repeat(todo, pick.shape[1])[valid]
        cidx = pick.ravel()[valid]
        gi = np.flatnonzero(test(rows, cidx))
        # The first passing candidate of each row (a row's candidates are consecutive, ranked).
        _, first = np.unique(rows[gi], return_index=True)
        found[rows[gi[first]]] = cidx[gi[first]]
    return found


def retract_ends(link) -> tuple[IntArray, IntArray]:
    """``(arrive, depart)``: the points a retract block plunges to (``link == 2``) and the
    points the tool retracts from (the one before each of those, and the last point)."""
    lk = np.asarray(link).reshape(-1)
    arrive = np.flatnonzero(lk == 2)
    depart = np.concatenate([arrive[arrive > 0] - 1, [len(lk) - 1]]) if len(lk) else arrive
    return arrive, depart.astype(np.int64)


def _box_exit(c: FloatArray, a: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Exit parameter of each ray ``c + t a`` from the box ``[lo, hi]`` (slab method, the ray
    starts inside or below it; a start outside the box on the far side has exit 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - c) / a
        t2 = (hi - c) / a
    t_exit = np.nan_to_num(np.maximum(t1, t2), nan=np.inf, posinf=np.inf, neginf=-np.inf)
    return np.clip(t_exit.min(axis=1), 0.0, None)


def shank_clear(centre: FloatArray, axis: FloatArray, dist, shank_radius_mm: float,
                t_hi: FloatArray, *, box: tuple[FloatArray, FloatArray],
                tol_mm: float = 0.004, clear_from_mm: float = math.inf,
                clearance_mm: float = 0.0) -> BoolArray:
    """True where a shank of radius ``shank_radius_mm`` whose axis runs from
    ``centre + rs axis`` to ``centre + t_hi axis`` keeps clear of the mesh.

    The shank is the verifier's (:func:`ofdpath.check.verify._rapid_contacts`): spheres of
    radius rs on the tool axis from one shank radius above the ball centre up. The axis is
    sampled every rs/2 and each sample must be ``rs + m - tol_mm`` from the mesh, where
    ``m = sqrt(rs^2 + (rs/4)^2) - rs`` (0.03 rs) covers the axis points between two samples:
    no point of the mesh is then within ``rs - 0.01`` mm of any point of that axis segment,
    the verifier's contact depth, for ``tol_mm < 0.01``. Samples farther than ``rs + m``
    from ``box`` (the part's bounding box) are clear without a query. Samples from
    ``clear_from_mm`` up the axis must keep ``clearance_mm`` more (the shank of a tool in a
    rapid, :data:`RAPID_CLEARANCE_MM`), with the margin of a shank that much wider.
    """
    c = np.asarray(centre, float).reshape(-1, 3)
    a = np.asarray(axis, float).reshape(-1, 3)
    ok = np.ones(len(c), bool)
    rs = float(shank_radius_mm)
    step = 0.5 * rs
    margin = math.hypot(rs, 0.5 * step) - rs
    wide = rs + float(clearance_mm)
    margin_far = math.hypot(wide, 0.5 * step) - wide
    lo = np.asarray(box[0], float) - wide - margin_far
    hi = np.asarray(box[1], float) + wide + margin_far
    # Only the stretch of each shank axis inside the inflated box can come near the part.
    t_top = np.minimum(np.broadcast_to(np.asarray(t_hi, float), (len(c),)), _box_exit(c, a, lo, hi))
    k = np.where(t_top >= rs, np.ceil(np.maximum(t_top - rs, 0.0) / step).astype(np.int64) + 1, 0)
    rows = np.flatnonzero(k)
    if not len(rows):
        return ok
    kk = k[rows]
    row = np.repeat(rows, kk)
    j = np.arange(len(row)) - np.repeat(np.cumsum(kk) - kk, kk)
    t = np.minimum(rs + j * step, t_top[row])
    d = dist.distance(c[row] + t[:, None] * a[row])
    need = np.where(t >= clear_from_mm, wide + margin_far, rs + margin - tol_mm)
    ok[rows] = np.minimum.reduceat(d - need, np.cumsum(kk) - kk) >= 0.0
    return ok


def ray_clear(centre: FloatArray, axis: FloatArray, dist, radius_mm: float, *,
              box: tuple[FloatArray, FloatArray], tol_mm: float = 0.004,
              step_mm: float | None = None, shank_radius_mm: float | None = None,
              clearance_mm: float = 0.0, approach_mm: float = APPROACH_MM) -> BoolArray:
    """True where the ball moved from ``centre`` up its ``axis`` until it has left ``box``
    (the part's bounding box, lo and hi corners) stays at least ``radius_mm - tol_mm`` from
    the mesh: the straight retract (and the approach and plunge, reversed) of a table/tilting
    machine, whose spindle moves along machine Z, i.e. along the tool axis in part
    coordinates.

    The ball sweep covers a shank no wider than the ball. A wider shank
    (``shank_radius_mm > radius_mm``) is swept too (:func:`shank_clear`): moving up its own
    axis, the shank passes every point of that axis from rs above the start centre until it
    has left the box, so the line is clear only if the shank is clear at the start (where
    the tool was cutting) and all the way out.

    Sampled every ``step_mm`` (default r/8, which can miss a dip of at most
    r - sqrt(r^2 - (r/16)^2) = 0.002 r between samples).

    With ``clearance_mm`` the rapid part of the line, from ``approach_mm`` up (the ball) and
    from ``approach_mm`` plus the shank radius up (a wider shank), must keep that much more
    from the mesh, the dip between samples of a ball that much larger added: the clearance
    of a rapid (:data:`RAPID_CLEARANCE_MM`). The fed plunge below needs only to touch.
    """
    c = np.asarray(centre, float).reshape(-1, 3)
    a = np.asarray(axis, float).reshape(-1, 3)
    if not len(c):
        return np.zeros(0, bool)
    ok = np.ones(len(c), bool)
    cl = float(clearance_mm)
    if shank_radius_mm is not None and shank_radius_mm > radius_mm:
        ok = shank_clear(c, a, dist, shank_radius_mm, np.full(len(c), np.inf), box=box,
                         tol_mm=tol_mm, clear_from_mm=approach_mm + shank_radius_mm,
                         clearance_mm=cl)
    step = 0.125 * radius_mm if step_mm is None else float(step_mm)
    if cl > 0 and approach_mm > 0:
        step = approach_mm / math.ceil(approach_mm / step - 1e-9)   # a sample at the approach point
    lo = np.asarray(box[0], float) - radius_mm - cl
    hi = np.asarray(box[1], float) + radius_mm + cl
    # Exit parameter of each ray from the inflated box.
    t_exit = _box_exit(c, a, lo, hi)
    k = np.ceil(t_exit / step).astype(np.int64) + 1
    row = np.repeat(np.arange(len(c)), k)
    j = np.arange(len(row)) - np.repeat(np.cumsum(k) - k, k)
    t = np.minimum(j * step, t_exit[row])
    d = dist.distance(c[row] + t[:, None] * a[row])
    if cl > 0:
        far = radius_mm + cl
        need = np.where(t >= approach_mm, far + far - math.sqrt(far**2 - (0.5 * step)**2),
                        radius_mm - tol_mm)
    else:
        need = np.full(len(t), radius_mm - tol_mm)
    return ok & (np.minimum.reduceat(d - need, np.cumsum(k) - k) >= 0.0)


def clear_retracts(centre: FloatArray, axis: FloatArray, normal: FloatArray, link, dist,
                   radius_mm: float, *, box: tuple[FloatArray, FloatArray],
                   max_tilt_from_z_deg: float, max_contact_deg: float = 85.0,
                   collides=None, n_candidates: int = 600, batch: int = 12,
                   shank_radius_mm: float | None = None,
                   clearance_mm: float = RAPID_CLEARANCE_MM):
    """Re-orient the tool where a retract, approach or plunge would run into the part.

    A program leaves a point before every retract (``link == 2`` of the next point, and after
    the last point) straight up the tool axis, and arrives at a point after one straight down
    it. Where that line is not clear (:func:`ray_clear`) the point gets a copy of itself with
    the nearest axis whose line is clear: inside ``max_tilt_from_z_deg`` of +Z (the tilt
    range), within ``max_contact_deg`` of the contact normal (the ball, not the shank, touches
    the surface), and, given ``collides(centre, axis) -> bool``, with shank and holder clear at
    that axis and along the swing to it. The tool then turns in place about the ball centre
    (a fed move) before it leaves, or after it arrives. ``shank_radius_mm``: a shank wider
    than the ball is swept along the line too (:func:`ray_clear`). The rapid part of the
    line (beyond :data:`APPROACH_MM`) must keep ``clearance_mm`` from the part.

    Returns
    -------
    src : (M,) int64 — the input point of every output point (copies repeat it).
    axis : (M, 3) float — the axes.
    link : (M,) int8 — the links (an arrival copy takes the retract, the point itself 1).
    turned : (M,) bool — the points that got a new axis (copies, or points cut alone).
    left : (k,) int64 — input points whose retract line no candidate axis clears (left as
        they were; the caller drops them).
    """
    c = np.asarray(centre, float)
    ax = np.asarray(axis, float)
    nrm = np.asarray(normal, float)
    lk = np.asarray(link).astype(np.int8)
    n = len(c)
    src = np.arange(n, dtype=np.int64)
    if n == 0:
        return src, ax.copy(), lk.copy(), np.zeros(0, bool), np.zeros(0, np.int64)
    arrive, depart = retract_ends(lk)
    ends = np.unique(np.concatenate([arrive, depart]))
    blocked = ends[~ray_clear(c[ends], ax[ends], dist, radius_mm, box=box,
                              shank_radius_mm=shank_radius_mm, clearance_mm=clearance_mm)]
    cand = fibonacci_sphere(n_candidates)
    cand = cand[cand[:, 2] >= np.cos(np.radians(max_tilt_from_z_deg)) - 1e-12]
    # Admissible: the contact stays on the ball.
    allowed = (nrm[blocked] @ cand.T) >= np.cos(np.radians(max_contact_deg))

    def test(rows: IntArray, cidx: IntArray) -> BoolArray:
        P, A = c[blocked[rows]], cand[cidx]
        good = ray_clear(P, A, dist, radius_mm, box=box, shank_radius_mm=shank_radius_mm,
                         clearance_mm=clearance_mm)
        if collides is not None and good.any():
            g = np.flatnonzero(good)
            a0 = ax[blocked[rows[g]]]
            hit = np.zeros(len(g), bool)
            for f in (0.25, 0.5, 0.75, 1.0):
                # The swing from the point's axis to the candidate, the candidate last.
                s_ = (1 - f) * a0 + f * A[g]
                hit |= collides(P[g], s_ / np.maximum(np.linalg.norm(s_, axis=1, keepdims=True),
                                                      1e-12))
            good[g[hit]] = False
        return good

    found = nearest_passing(ax[blocked], cand, allowed, test, batch=batch)
    left = blocked[found < 0]
    blocked, found = blocked[found >= 0], found[found >= 0]
    if not len(blocked):
        return src, ax.copy(), lk.copy(), np.zeros(n, bool), left
    fix = np.zeros(n, bool)
    fix[blocked] = True
    new_axis = np.zeros((n, 3))
    new_axis[blocked] = cand[found]
    is_arr = np.zeros(n, bool)
    is_arr[arrive] = True
    is_dep = np.zeros(n, bool)
    is_dep[depart] = True
    alone = fix & is_arr & is_dep    # a point cut on its own: it simply takes the new axis
    before = fix & is_arr & ~alone   # a copy before the point, the retract arrives there
    after = fix & is_dep & ~alone    # a copy after it, the retract leaves from there
    count = 1 + before + after
    out_src = np.repeat(src, count)
    first = np.cumsum(count) - count
    out_axis = ax[out_src].copy()
    out_link = lk[out_src].copy()
    turned = np.zeros(len(out_src), bool)
    out_axis[first[alone]] = new_axis[alone]
    turned[first[alone]] = True
    b = np.flatnonzero(before)
    out_axis[first[b]] = new_axis[b]
    out_link[first[b] + 1] = 1
    turned[first[b]] = True
    a = np.flatnonzero(after)
    last = first[a] + count[a] - 1
    out_axis[last] = new_axis[a]
    out_link[last] = 1
    turned[last] = True
    return out_src, out_axis, out_link, turned, left
