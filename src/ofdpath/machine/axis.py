"""Tool axis per CC point: along the normal (the paper), with lead/tilt, fixed (3-axis),
smoothed along the path, inside the machine's tilt range and clear of the part.

For a ball-end mill the cut surface does not depend on the axis (the ball is a sphere): the
axis only decides reach, collisions of shank and holder, which part of the ball cuts, and
how far the rotary axes must travel (machine time). Every mode therefore keeps the ball
centre at ``cc + r n`` and only chooses the direction ``t`` of the shank.

Collisions are found by casting rays parallel to the axis from the bottom discs of the shank
and holder cylinders (Embree through trimesh); an axis that collides is tilted step by step
toward the open side until the assembly is clear. Points no admissible axis can reach are
returned as unreachable; the caller leaves them out and retracts around them.

Modes (``AXIS_MODES``):

* ``normal``: the paper's axis along the normal (with optional lead/tilt), smoothed.
* ``min-rotation``: per point the axis inside the admissible cone (angle to the normal in
  [min_lead, max_tilt], |tilt axis| within the machine's range, shank and holder clear) that
  is nearest a constant reference (+Z, or +Z leaned by the minimum lead): a constant axis
  costs no rotary motion, so the rotary axes only move where the cone forces them to; the
  forced part is then smoothed on the sphere of directions and projected back into the cone,
  a few rounds over the whole path at once.
* ``fixed``: 3-axis, one axis for the whole surface; what it cannot reach is reported.
* ``indexed`` (3+2): the normals are clustered into as few patches as give every point an
  admissible fixed axis; each patch is machined with its own axis and the tool retracts
  between patches (``AxisResult.select`` orders the path patch by patch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.config import AXIS_MODES, PlanConfig, ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.geom import unit
from scipy.ndimage import maximum_filter1d

from ofdpath.machine.cutter import fibonacci_sphere, nearest_passing, shank_clear
from ofdpath.machine.shape import FIXED_MAX_INCL_DEG, lead_axes, tip_from_contact
from ofdpath.machine.stepped import stretches
from ofdpath.machine.taut import taut_string
from ofdpath.surface.proximity import MeshDistance, ray_mesh



@dataclass(frozen=True)
class AxisConfig:
    """Options of the tool-axis stage (angles in degrees, lengths in mm).

    The command line sets ``mode`` (``--axis``), ``lead_deg`` (``--lead``), ``tilt_deg``
    (``--tilt``), ``max_tilt_deg`` (``--max-tilt``), ``min_lead_deg`` (``--min-lead``),
    ``axis_tol_deg`` (``--axis-tol``) and ``collision_check`` (``--no-collision-check``); the
    other fields have no option and keep their defaults there.

    Attributes
    ----------
    mode : one of ``AXIS_MODES`` (``--axis``; default ``min-rotation``, as the command line's).
    lead_deg, tilt_deg : ``normal`` mode: lean against the feed / to the side.
    smooth_mm : ``normal`` mode: moving-average window of the axis along the path.
    max_contact_deg : ``fixed``/``indexed``/``normal``: largest angle between axis and normal
        (the contact stays on the ball).
    collision_check : test shank and holder against the mesh (ray casts).
    fixed_axis : ``fixed`` mode's axis.
    max_tilt_deg, min_lead_deg : ``min-rotation``: the admissible angles between axis and
        normal (the minimum keeps the ball's tip, where the cutting speed is zero, off the
        surface).
    rotation_smooth_mm : ``min-rotation``: smoothing window where the cone forces a tilt.
    axis_tol_deg : deviation of the programmed axis the kinematics may use near A = 0 to keep
        C from swinging (``ofdpath.machine.ik.ik(..., axis_tol_deg=)``); harmless for a ball-end mill
        since the ball centre is kept exact.
    max_patches : ``indexed``: most fixed-axis patches.
    spread_c : ``min-rotation``: where the cone forces a tilt, move its azimuth within the
        cone so that the table turns evenly (:func:`_spread_azimuth`).
    """

    mode: str = PlanConfig.axis
    lead_deg: float = PlanConfig.lead_deg
    tilt_deg: float = PlanConfig.tilt_deg
    smooth_mm: float = 2.0
    max_contact_deg: float = 80.0
    collision_check: bool = PlanConfig.collision_check
    fixed_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    max_tilt_deg: float = PlanConfig.max_tilt_deg
    min_lead_deg: float = PlanConfig.min_lead_deg
    rotation_smooth_mm: float = 10.0
    axis_tol_deg: float = PlanConfig.axis_tol_deg
    max_patches: int = 8
    spread_c: bool = True

    def __post_init__(self) -> None:
        if self.mode not in AXIS_MODES:
            raise ConfigError(f"--axis: unknown mode {self.mode!r} (choose from {', '.join(AXIS_MODES)})")
        for name in ("lead_deg", "tilt_deg"):
            v = getattr(self, name)
            if not np.isfinite(v) or abs(v) >= 45.0:
                raise ConfigError(f"--{name[:-4]}: {v!r} deg must be finite and below 45 deg")
        if not np.isfinite(self.smooth_mm) or self.smooth_mm < 0:
            raise ConfigError(f"AxisConfig.smooth_mm: {self.smooth_mm!r} mm must be >= 0")
        if not np.isfinite(self.max_tilt_deg) or not (0.0 < self.max_tilt_deg < 90.0):
            raise ConfigError(f"--max-tilt: {self.max_tilt_deg!r} deg must be in (0, 90)")
        if not np.isfinite(self.min_lead_deg) or not (0.0 <= self.min_lead_deg < self.max_tilt_deg):
            raise ConfigError(f"--min-lead: {self.min_lead_deg!r} deg must be in [0, --max-tilt)")
        if not np.isfinite(self.rotation_smooth_mm) or self.rotation_smooth_mm < 0:
            raise ConfigError(f"AxisConfig.rotation_smooth_mm: {self.rotation_smooth_mm!r} mm must "
                              "be >= 0")
        if not np.isfinite(self.axis_tol_deg) or not (0.0 <= self.axis_tol_deg <= 5.0):
            raise ConfigError(f"--axis-tol: {self.axis_tol_deg!r} deg must be in [0, 5]")
        if not (1 <= int(self.max_patches) <= 32):
            raise ConfigError(f"AxisConfig.max_patches: {self.max_patches!r} must be in 1..32")
        if not (0.0 < self.max_contact_deg <= 90.0):
            raise ConfigError(f"AxisConfig.max_contact_deg: {self.max_contact_deg!r} deg must be in "
                              "(0, 90]")
        a = np.asarray(self.fixed_axis, float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
            raise ConfigError(f"AxisConfig.fixed_axis: {self.fixed_axis!r} is not a direction")


@dataclass(frozen=True)
class AxisResult:
    """Tool axes for a path.

    axis : (N, 3) float, unit, from the tip toward the spindle, part coordinates.
    reachable : (N,) bool, False where no admissible axis clears the part.
    patch : (N,) int or None, the patch of each point (``indexed``), else None.
    order : (N,) int or None, the cut order (a permutation of the points; ``indexed`` machines
        patch by patch), None = as given.
    """

    axis: FloatArray
    reachable: BoolArray
    n_tilted: int
    n_unreachable: int
    max_tilt_deg: float
    mode: str
    patch: IntArray | None = None
    order: IntArray | None = None
    patch_axes: FloatArray | None = None
    n_spread: int = 0

    def select(self, link: IntArray) -> tuple[IntArray, np.ndarray]:
        """The points to cut, in cut order, and their link codes.

        Parameters
        ----------
        link : (N,) int
            Link codes of the toolpath as planned (0 cut, 1 fed link, 2 retract).

        Returns
        -------
        sel : (M,) int64
            Indices into the toolpath arrays of the reachable points, in cut order.
        link : (M,) int8
            Their link codes: 2 (retract) before a point whose predecessor was left out or
            reordered, at every patch change, and at the first point.
        """
        link = np.asarray(link).reshape(-1)
        n = len(self.reachable)
        order = np.arange(n, dtype=np.int64) if self.order is None else np.asarray(self.order, np.int64)
        sel = order[self.reachable[order]]
        out = link[sel].astype(np.int8)
        if len(sel):
            brk = np.ones(len(sel), bool)
            brk[1:] = sel[1:] != sel[:-1] + 1
            if self.patch is not None:
                p = np.asarray(self.patch)[sel]
                brk[1:] |= p[1:] != p[:-1]
            out[brk] = 2
        return sel, out

    def summary(self) -> dict:
        out = {
            "mode": self.mode,
            "tilted_for_clearance": self.n_tilted,
            "unreachable_points": self.n_unreachable,
            "spread_c_points": self.n_spread,
            "max_tilt_from_normal_deg": round(self.max_tilt_deg, 3),
        }
        if self.patch_axes is not None:
            out["patches"] = int(len(self.patch_axes))
            out["patch_axes"] = np.round(self.patch_axes, 6).tolist()
        return out


def feed_directions(cc: FloatArray, normal: FloatArray, piece: IntArray) -> FloatArray:
    """Unit feed direction at each CC point: central differences inside each piece,
    projected into the tangent plane.

    piece : (N,) int, id of the continuous piece each point belongs to.
    """
    n = len(cc)
    d = np.zeros_like(cc)
    if n < 2:
        return d
    fwd = np.zeros_like(cc)
    fwd[:-1] = cc[1:] - cc[:-1]
    same_next = np.zeros(n, bool)
    same_next[:-1] = piece[1:] == piece[:-1]
    same_prev = np.zeros(n, bool)
    same_prev[1:] = same_next[:-1]
    d += np.where(same_next[:, None], fwd, 0.0)
    bwd = np.zeros_like(cc)
    bwd[1:] = fwd[:-1]
    d += np.where(same_prev[:, None], bwd, 0.0)
    d -= np.sum(d * normal, axis=1, keepdims=True) * normal
    return unit(d)


def _rotate(v: FloatArray, k: FloatArray, ang: FloatArray) -> FloatArray:
    """Rotate vectors v about unit axes k by angles ang (radians), Rodrigues, row-wise."""
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    return v * c + np.cross(k, v) * s + k * np.sum(k * v, axis=1, keepdims=True) * (1 - c)


def smooth_along(values: FloatArray, s_mm: FloatArray, piece: IntArray, width_mm: float) -> FloatArray:
    """Moving average of ``values (N, k)`` over a window of ``width_mm`` of arc length,
    never across pieces. Vectorised with cumulative sums over the arc-length index."""
    if width_mm <= 0 or len(values) < 3:
        return values.copy()
    n = len(values)
    # Offset each piece far apart in arc length so that windows never straddle two pieces.
    key = s_mm + piece.astype(float) * (s_mm.max() + 10 * width_mm + 1.0)
    lo = np.searchsorted(key, key - width_mm / 2, side="left")
    hi = np.searchsorted(key, key + width_mm / 2, side="right")
    csum = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    cnt = (hi - lo)[:, None]
    out = (csum[hi] - csum[lo]) / np.maximum(cnt, 1)
    return out if n else values


def _arc_length(cc: FloatArray, piece: IntArray) -> FloatArray:
    step = np.zeros(len(cc))
    if len(cc) > 1:
        step[1:] = np.linalg.norm(np.diff(cc, axis=0), axis=1)
        step[1:][piece[1:] != piece[:-1]] = 0.0
    return np.cumsum(step)


class Clearance:
    """Ray-cast collision test of the shank and holder cylinders against a mesh."""

    N_RIM = 6

    def __init__(self, V: FloatArray, F: IntArray, tool: ToolConfig) -> None:
        # The mesh and its Embree scene are built once per mesh and shared by every call
        # (each candidate strategy of a plan checks its own axes against the same part).
        self.mesh = ray_mesh(V, F)
        self.tool = tool
        self.bbox_diag = float(np.linalg.norm(np.ptp(self.mesh.vertices, axis=0)))
        # A shank wider than the ball: tested as the verifier sees it (spheres on the axis,
        # closest-point distances), which rays from the bottom disc would not see where the
        # part rises beside the ball.
        self.wide_shank = tool.shank_diameter_mm / 2 > tool.radius_mm
        if self.wide_shank:
            self.dist = MeshDistance(V, F)
            self.box = (np.asarray(V, float).min(axis=0), np.asarray(V, float).max(axis=0))

    def collides(self, centre: FloatArray, axis: FloatArray) -> BoolArray:
        """True where the shank (from the ball centre up) or the holder meets the mesh."""
        m = len(centre)
        if m == 0:
            return np.zeros(0, bool)
        tool = self.tool
        # Two unit vectors perpendicular to each axis.
        helper = np.where(np.abs(axis[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        e1 = unit(np.cross(axis, helper))
        e2 = np.cross(axis, e1)
        ang = np.arange(self.N_RIM) * 2 * np.pi / self.N_RIM
        ring = np.cos(ang)[None, :, None] * e1[:, None] + np.sin(ang)[None, :, None] * e2[:, None]
        # The ball's own equator is at the centre; start the shank rays a hair above it so
        # that the contact itself does not count. The rays' shank radius is capped by the
        # ball; a wider shank is tested with distances below.
        rs = min(tool.shank_diameter_mm / 2, tool.radius_mm) * 0.98
        starts = [centre + 0.02 * axis]
        lengths = [np.full(m, tool.shank_length_mm + tool.holder_length_mm)]
        starts += list(np.moveaxis(centre[:, None] + 0.02 * axis[:, None] + rs * ring, 1, 0))
        lengths += [np.full(m, tool.shank_length_mm + tool.holder_length_mm)] * self.N_RIM
        hb = centre + tool.shank_length_mm * axis
        rh = tool.holder_diameter_mm / 2
        for frac in (0.5, 1.0):
            starts += list(np.moveaxis(hb[:, None] + frac * rh * ring, 1, 0))
            lengths += [np.full(m, tool.holder_length_mm)] * self.N_RIM
        origins = np.concatenate(starts)
        limit = np.concatenate(lengths)
        dirs = np.tile(axis, (len(starts), 1))
        loc, idx_ray, _ = self.mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
        hit = np.zeros(len(origins), bool)
        if len(idx_ray):
            dist = np.sum((loc - origins[idx_ray]) * dirs[idx_ray], axis=1)
            hit[idx_ray[dist < limit[idx_ray]]] = True
        hit = hit.reshape(len(starts), m).any(axis=0)
        if self.wide_shank and not hit.all():
            k = np.flatnonzero(~hit)
            hit[k] = ~shank_clear(centre[k], axis[k], self.dist, tool.shank_diameter_mm / 2,
                                  np.full(len(k), tool.shank_length_mm), box=self.box)
        return hit


def _angle(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise angle (rad) between unit vectors."""
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def project_to_cone(g: FloatArray, normal: FloatArray, lo_rad: float, hi_rad: float,
                    fallback: FloatArray | None = None) -> FloatArray:
    """Nearest direction to g (N, 3) whose angle to the normal is in [lo, hi] (radians).

    Moves along the great circle through the normal and g; where g is (anti)parallel to the
    normal the circle is taken toward ``fallback`` (N, 3) (any direction not along n).
    """
    c = np.sum(g * normal, axis=1)
    perp = g - c[:, None] * normal
    pn = np.linalg.norm(perp, axis=1)
    if fallback is None:
        fallback = np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    fb = fallback - np.sum(fallback * normal, axis=1, keepdims=True) * normal
    perp = np.where((pn > 1e-9)[:, None], perp, fb)
    perp = unit(perp)
    ang = np.clip(np.arccos(np.clip(c, -1.0, 1.0)), lo_rad, hi_rad)
    return unit(np.cos(ang)[:, None] * normal + np.sin(ang)[:, None] * perp)


def _reference_axis(n: int, lead_rad: float) -> FloatArray:
    """The constant axis min-rotation aims at: +Z, leaned toward +X past the minimum lead
    (so that it stays off the normal where the surface is level)."""
    if lead_rad <= 0:
        return np.tile([0.0, 0.0, 1.0], (n, 1))
    a = lead_rad + np.radians(2.0)
    return np.tile([np.sin(a), 0.0, np.cos(a)], (n, 1))


def _min_rotation(cc: FloatArray, normal: FloatArray, piece: IntArray, config: AxisConfig,
                  zmax: float) -> FloatArray:
    """Axes of ``min-rotation`` before the collision check: the constant reference projected
    into each point's cone, then smoothed along the path and projected back, a few rounds."""
    n = len(cc)
    lo, hi = np.radians(config.min_lead_deg), np.radians(config.max_tilt_deg)
    g = _reference_axis(n, lo)
    axis = project_to_cone(g, normal, lo, hi, fallback=g)
    if config.rotation_smooth_mm > 0 and n > 2:
        s = _arc_length(cc, piece)
        for width in (config.rotation_smooth_mm, config.rotation_smooth_mm / 2):
            for _ in range(2):
                sm = unit(smooth_along(axis, s, piece, width))
                axis = project_to_cone(sm, normal, lo, hi, fallback=g)
    # The smoothing's far tails are tiny leans off the reference with arbitrary azimuths:
    # snap them back so the reference (and a steady C) holds exactly there.
    near = _angle(axis, g) < np.radians(0.05)
    axis[near] = g[near]
    # The tilt axis range: lean toward +Z (on the cone's side nearest +Z) where needed.
    over = np.arccos(np.clip(axis[:, 2], -1, 1)) > zmax
    if over.any():
        axis[over] = project_to_cone(np.tile([0.0, 0.0, 1.0], (int(over.sum()), 1)),
                                     normal[over], lo, hi)
    return axis


def _cone_tilts(normal: FloatArray, psi: FloatArray,
                hi_rad: float) -> tuple[FloatArray, FloatArray, BoolArray, FloatArray]:
    """The tilts from +Z (rad) of the axes of azimuth ``psi`` (rad, about +Z from +X) within
    ``hi_rad`` of the normal: ``(lowest, highest, any, u)``, u the azimuth's unit vector.

    t(τ) = sin τ u + cos τ ẑ has t·n = R cos(τ − δ), R = |(u·n, n_z)|, δ = atan2(u·n, n_z):
    the cone is met for |τ − δ| <= acos(cos hi / R), one interval of tilts.
    """
    u = np.column_stack([np.cos(psi), np.sin(psi), np.zeros(len(psi))])
    un = np.sum(u * normal, axis=1)
    nz = normal[:, 2]
    r = np.hypot(un, nz)
    ok = r >= math.cos(hi_rad) - 1e-12
    delta = np.arctan2(un, nz)
    half = np.arccos(np.clip(math.cos(hi_rad) / np.maximum(r, 1e-300), -1.0, 1.0))
    return np.maximum(0.0, delta - half), delta + half, ok, u


def _tilted(u: FloatArray, tau: FloatArray) -> FloatArray:
    return np.sin(tau)[:, None] * u + np.cos(tau)[:, None] * np.array([0.0, 0.0, 1.0])


def _cone_axis(normal: FloatArray, psi: FloatArray, hi_rad: float,
               tilt: FloatArray) -> tuple[FloatArray, BoolArray]:
    """The axis of azimuth ``psi`` within ``hi_rad`` of the normal whose tilt is nearest
    ``tilt``, and whether the azimuth has one (:func:`_cone_tilts`)."""
    t_lo, t_hi, ok, u = _cone_tilts(normal, psi, hi_rad)
    return _tilted(u, np.clip(tilt, t_lo, t_hi)), ok


#: Azimuth offsets (deg) tried on each side of a forced tilt when the table's turn is spread.
SPREAD_OFFSETS_DEG = (15.0, 30.0, 45.0)
#: Most a spread axis's tilt (deg) may differ from the tilt min-rotation chose.
SPREAD_TILT_DEG = 12.0
#: Below this tilt from +Z (deg) the axis is left vertical (C is free there).
SPREAD_FREE_DEG = 1.0
#: A spread axis stays this far (rad) inside the machine's tilt range (the kinematics may bend
#: an axis by up to ``axis_tol_deg``), unless its own axis was already nearer the limit.
SPREAD_EDGE = math.radians(2.0)


def _spread_azimuth(cc: FloatArray, normal: FloatArray, axis: FloatArray, piece: IntArray,
                    cone: tuple[float, float], zmax: float,
                    clear: "Clearance | None") -> tuple[FloatArray, int]:
    """Spread the table's turn (C) evenly along each piece where the cone forces a tilt.

    Where ``min-rotation`` must tilt, its axis leans in the normal's own azimuth, so C follows
    the normal round every bend of the path: on rings round a steep flank C turns a full
    revolution per ring, fastest where the ring bends, and there C caps the feed (eq 2.8). A
    ball cuts the same whatever the azimuth, so any axis of the cone is as good for the
    surface: the azimuth may move off the normal's by the offsets whose least tilt
    (:func:`_cone_axis`, the tilt kept as near the chosen one as the cone allows) differs
    from the chosen tilt by at most ``SPREAD_TILT_DEG`` and whose shank and holder clear the
    part. Within that tube :func:`ofdpath.machine.taut.taut_string` draws the azimuth that
    turns as evenly as the tube allows (the least C time of eq 2.8 through the tube), and
    then the tilt through the tilts the cone allows there. Vertical axes stay vertical; an
    axis whose new direction collides keeps its old one. Returns the axes and how many
    changed.
    """
    lo_c, hi_c = cone
    n = len(axis)
    tilt = np.arccos(np.clip(axis[:, 2], -1.0, 1.0))
    psi0 = np.arctan2(axis[:, 1], axis[:, 0])
    constrained = tilt > np.radians(SPREAD_FREE_DEG)
    movable = constrained & (lo_c <= 0.0)
    if n < 3 or not movable.any():
        return axis, 0
    idx = np.flatnonzero(movable)
    wl = np.zeros(n)
    wr = np.zeros(n)
    for side, w in ((-1.0, wl), (1.0, wr)):
        alive = np.ones(len(idx), bool)
        for off in SPREAD_OFFSETS_DEG:
            cand, ok = _cone_axis(normal[idx], psi0[idx] + side * np.radians(off), hi_c, tilt[idx])
            t_c = np.arccos(np.clip(cand[:, 2], -1.0, 1.0))
            ok &= (np.abs(t_c - tilt[idx]) <= np.radians(SPREAD_TILT_DEG))
            ok &= t_c <= np.maximum(tilt[idx], zmax - SPREAD_EDGE)
            ok &= alive
            if clear is not None and ok.any():
                rows = np.flatnonzero(ok)
                ok[rows] = ~clear.collides(cc[idx[rows]] + clear.tool.radius_mm * normal[idx[rows]],
                                           cand[rows])
            w[idx[ok]] = np.radians(off)
            alive = ok
            if not alive.any():
                break
    defined = constrained
    # The azimuth continuous over the constrained points of each piece.
    src = np.maximum.accumulate(np.where(defined, np.arange(n), -1))
    src = np.where(src >= 0, src, np.argmax(defined))
    pd = psi0[src]
    step = np.concatenate([[0.0], (np.diff(pd) + np.pi) % (2 * np.pi) - np.pi])
    pd = pd[0] + np.cumsum(step)
    lo = np.where(defined, pd - wl, -np.inf)
    hi = np.where(defined, pd + wr, np.inf)
    s = _arc_length(cc, piece)
    psi = taut_string(s, piece, lo, hi, pd, pd)
    # The tilt, likewise: a taut string through the tilts the cone allows at the new azimuths
    # (within SPREAD_TILT_DEG of the chosen tilt), so that A turns as evenly as it can too.
    t_lo, t_hi, ok, u = _cone_tilts(normal, psi, hi_c)
    slack = np.radians(SPREAD_TILT_DEG)
    t_lo = np.where(movable, np.maximum(t_lo, tilt - slack), tilt)
    t_hi = np.where(movable, np.minimum(np.minimum(t_hi, tilt + slack), zmax), tilt)
    t_hi = np.maximum(t_hi, t_lo)
    tau = taut_string(s, piece, t_lo, t_hi, tilt, tilt)
    move = movable & ok & ((np.abs(psi - pd) > 1e-6) | (np.abs(tau - tilt) > 1e-6))
    if not move.any():
        return axis, 0
    rows = np.flatnonzero(move)
    cand = _tilted(u[rows], np.clip(tau[rows], t_lo[rows], t_hi[rows]))
    good = (_angle(cand, normal[rows]) <= hi_c + 1e-9) & (
        np.arccos(np.clip(cand[:, 2], -1.0, 1.0)) <= np.maximum(tilt[rows], zmax - SPREAD_EDGE))
    if clear is not None and good.any():
        r_ok = np.flatnonzero(good)
        good[r_ok] = ~clear.collides(cc[rows[r_ok]] + clear.tool.radius_mm * normal[rows[r_ok]],
                                     cand[r_ok])
    new = axis.copy()
    new[rows[good]] = cand[good]
    return new, int(good.sum())


def _kmeans_axes(normal: FloatArray, k: int, seed: int = 0) -> FloatArray:
    """k unit directions clustering the normals (k-means on the sphere, spherical means)."""
    # Here, not at the top: scipy.cluster.vq adds about 0.27 s to the import of this module
    # (python -X importtime), which every command line start pays (for AXIS_MODES), and only
    # the indexed mode needs it.
    from scipy.cluster.vq import kmeans2

    if k == 1:
        return unit(normal.mean(axis=0, keepdims=True))
    cent, _ = kmeans2(normal, k, minit="++", seed=seed, iter=20)
    return unit(cent)


def _indexed(cc: FloatArray, normal: FloatArray, piece: IntArray, config: AxisConfig,
             zmax: float) -> tuple[FloatArray, IntArray, FloatArray, BoolArray]:
    """Patches of ``indexed`` (3+2): as few fixed axes as give every point one within the
    maximum contact angle. Returns (axis (N,3), patch (N,), patch_axes (k,3), admissible (N,))."""
    contact = np.radians(config.max_contact_deg)
    n = len(cc)
    # One vertical patch is the 3-axis program; further patches cluster the normals +Z
    # cannot reach.
    zc = np.arccos(np.clip(normal[:, 2], -1, 1)) <= contact + 1e-9
    rest = normal[~zc]
    best = None
    for k in range(1, int(config.max_patches) + 1):
        axes = np.array([[0.0, 0.0, 1.0]])
        if k > 1:
            if len(rest) < k - 1:
                break
            axes = np.vstack([axes, _kmeans_axes(rest, k - 1)])
        axes = axes[np.arccos(np.clip(axes[:, 2], -1, 1)) <= zmax + 1e-9]
        ang = np.arccos(np.clip(normal @ axes.T, -1.0, 1.0))  # (N, k)
        adm = ang <= contact + 1e-9
        frac = adm.any(axis=1).mean()
        if best is None or frac > best[0] + 1e-12:
            best = (frac, axes, ang, adm)
        if frac >= 1.0:
            break
    _, axes, ang, adm = best
    # +Z wherever it is admissible (fewest patch changes), else the admissible axis closest
    # to the normal; then keep runs long:
    # a point takes its predecessor's patch when that axis is admissible for it too.
    label = np.where(adm[:, 0], 0, np.argmin(np.where(adm, ang, np.inf), axis=1))
    ok = adm.any(axis=1)
    for _ in range(3):
        prev = np.concatenate([[-1], label[:-1]])
        same_piece = np.concatenate([[False], piece[1:] == piece[:-1]])
        can = same_piece & (prev >= 0) & adm[np.arange(n), np.maximum(prev, 0)]
        nxt = np.concatenate([label[1:], [-1]])
        same_next = np.concatenate([piece[1:] == piece[:-1], [False]])
        # A point whose neighbours agree with each other but not with it joins them.
        joins = can & same_next & (nxt == prev) & (label != prev)
        label = np.where(joins, prev, label)
    return axes[label], label.astype(np.int64), axes, ok


def _search_clear(axis: FloatArray, normal: FloatArray, centre: FloatArray, clear: "Clearance",
                  cone_rad: tuple[float, float], zmax: float, *,
                  n_candidates: int = 800) -> tuple[FloatArray, BoolArray]:
    """For each point, the axis nearest ``axis`` within ``cone_rad`` (lo, hi) of its normal
    and ``zmax`` of +Z whose shank and holder clear the part, among ``n_candidates``
    directions spread over the sphere (about 7 deg apart).

    Returns the axes and a mask of the points where one was found (elsewhere ``axis``).
    """
    cand = fibonacci_sphere(n_candidates)
    cand = cand[np.arccos(np.clip(cand[:, 2], -1, 1)) <= zmax + 1e-9]
    ang = np.arccos(np.clip(normal @ cand.T, -1.0, 1.0))
    allowed = (ang >= cone_rad[0] - 1e-9) & (ang <= cone_rad[1] + 1e-9)
    found = nearest_passing(axis, cand, allowed,
                            lambda rows, cidx: ~clear.collides(centre[rows], cand[cidx]))
    out = axis.copy()
    out[found >= 0] = cand[found[found >= 0]]
    return out, found >= 0


def tool_axes(cc: FloatArray, normal: FloatArray, piece: IntArray, *, V: FloatArray, F: IntArray,
              tool: ToolConfig, config: AxisConfig = AxisConfig(),
              tilt_limits_deg: tuple[float, float] = (-120.0, 120.0),
              run: IntArray | None = None) -> AxisResult:
    """Choose the tool axis of every CC point.

    Parameters
    ----------
    cc, normal : (N, 3) float
        CC points (mm) and unit surface normals toward the tool.
    piece : (N,) int
        Continuous piece of each point (the axis is smoothed within a piece only).
    run : (N,) int, optional
        Run of each point between retracts (pieces joined by fed links): the table's turn is
        spread over a run (``spread_c``). Default: ``piece``.
    V, F : the design surface, for the collision check.
    config : AxisConfig
        The mode and its limits (see the module docstring).
    tilt_limits_deg : the machine's tilt axis range; the angle of the axis to +Z must stay
        inside ``max(|lo|, |hi|)``.

    Returns
    -------
    AxisResult
        Use ``AxisResult.select(link)`` for the points to cut, their order and link codes.
    """
    cc = np.asarray(cc, float)
    normal = unit(np.asarray(normal, float))
    piece = np.asarray(piece)
    n = len(cc)
    zmax = np.radians(max(abs(tilt_limits_deg[0]), abs(tilt_limits_deg[1])))
    patch = order = patch_axes = None
    cone_lo, cone_hi = 0.0, np.radians(config.max_contact_deg)
    if config.mode == "fixed":
        axis = np.tile(unit(np.asarray(config.fixed_axis, float)[None]), (n, 1))
    elif config.mode == "min-rotation":
        axis = _min_rotation(cc, normal, piece, config, zmax)
        cone_lo, cone_hi = np.radians(config.min_lead_deg), np.radians(config.max_tilt_deg)
    elif config.mode == "indexed":
        axis, patch, patch_axes, _ = _indexed(cc, normal, piece, config, zmax)
        # Machine patch by patch, each in path order; patches in the order they first occur.
        first = np.full(len(patch_axes), n, np.int64)
        np.minimum.at(first, patch, np.arange(n))
        rank = np.argsort(np.argsort(first))
        order = np.lexsort((np.arange(n), rank[patch])).astype(np.int64)
    else:
        axis = normal.copy()
        if config.lead_deg or config.tilt_deg:
            f = feed_directions(cc, normal, piece)
            side = unit(np.cross(normal, f))
            # Lead: lean the spindle back against the feed so the ball cuts off its tip.
            axis = _rotate(axis, side, np.full(n, -np.radians(config.lead_deg)))
            axis = _rotate(axis, f, np.full(n, np.radians(config.tilt_deg)))
        if config.smooth_mm > 0:
            s = _arc_length(cc, piece)
            axis = unit(smooth_along(axis, s, piece, config.smooth_mm))

    z = np.array([0.0, 0.0, 1.0])

    def admissible(ax: FloatArray, nn: FloatArray) -> BoolArray:
        ang_n = _angle(ax, nn)
        ang_z = np.arccos(np.clip(ax[:, 2], -1, 1))
        return (ang_n <= cone_hi + 1e-9) & (ang_n >= cone_lo - 1e-9) & (ang_z <= zmax + 1e-9)

    ok = admissible(axis, normal)
    n_tilted = 0
    if config.collision_check and n:
        clear = Clearance(V, F, tool)
        centre = cc + tool.radius_mm * normal
        bad = ~ok | clear.collides(centre, axis)
        todo = np.flatnonzero(bad)
        if config.mode == "indexed" and len(todo):
            # Another patch's axis may clear it (the path then retracts around it).
            for k in range(len(patch_axes)):
                if not len(todo):
                    break
                cand = np.tile(patch_axes[k], (len(todo), 1))
                good = admissible(cand, normal[todo]) & ~clear.collides(centre[todo], cand)
                axis[todo[good]] = cand[good]
                patch[todo[good]] = k
                todo = todo[~good]
        elif config.mode == "min-rotation" and len(todo):
            # Swing from the chosen axis toward the normal, then from the normal toward +Z.
            a0 = axis[todo].copy()
            steps = [(a0, normal[todo], f) for f in (0.25, 0.5, 0.75, 1.0)]
            steps += [(normal[todo], np.tile(z, (len(todo), 1)), f) for f in (0.25, 0.5, 0.75, 1.0)]
            sub = np.arange(len(todo))
            for a_from, a_to, frac in steps:
                if not len(sub):
                    break
                cand = unit((1 - frac) * a_from[sub] + frac * a_to[sub])
                cand = project_to_cone(cand, normal[todo[sub]], cone_lo, cone_hi)
                good = admissible(cand, normal[todo[sub]]) & ~clear.collides(centre[todo[sub]], cand)
                axis[todo[sub[good]]] = cand[good]
                n_tilted += int(good.sum())
                sub = sub[~good]
            todo = todo[sub]
        elif config.mode == "normal":
            # Tilt the colliding axes toward +Z (the open side of a part set up facing +Z),
            # then further, in steps, until the assembly is clear and the contact stays on
            # the ball.
            for frac in np.linspace(0.1, 1.0, 10):
                if not len(todo):
                    break
                cand = unit((1 - frac) * axis[todo] + frac * z)
                good = admissible(cand, normal[todo]) & ~clear.collides(centre[todo], cand)
                axis[todo[good]] = cand[good]
                n_tilted += int(good.sum())
                todo = todo[~good]
        if config.mode in ("min-rotation", "normal") and len(todo):
            # The swings above try a few axes in the plane of the first choice, the normal
            # and +Z; search the whole admissible cone for what is left.
            axis_t, found = _search_clear(axis[todo], normal[todo], centre[todo], clear,
                                          (cone_lo, cone_hi), zmax)
            axis[todo[found]] = axis_t[found]
            n_tilted += int(found.sum())
            todo = todo[~found]
        # A fixed (3-axis) program has no freedom: what collides is unreachable.
        reachable = np.ones(n, bool)
        reachable[todo] = False
    else:
        clear = None
        reachable = ok
    n_spread = 0
    if config.mode == "min-rotation" and config.spread_c:
        sel = reachable.copy()
        if sel.any():
            runs = piece if run is None else np.asarray(run)
            ax_s, n_spread = _spread_azimuth(cc[sel], normal[sel], axis[sel], runs[sel],
                                             (cone_lo, cone_hi), zmax, clear)
            axis[sel] = ax_s
    tilt = np.degrees(_angle(axis, normal))
    return AxisResult(
        axis=axis,
        reachable=reachable,
        n_tilted=n_tilted,
        n_spread=n_spread,
        n_unreachable=int((~reachable).sum()),
        max_tilt_deg=float(tilt[reachable].max()) if reachable.any() else 0.0,
        mode=config.mode,
        patch=patch,
        order=order,
        patch_axes=patch_axes,
    )


def orient_pieces(tangent: FloatArray, piece: IntArray) -> FloatArray:
    """Tangents with one sense of lean across neighbouring anti-parallel pieces.

    A flat or bull-nose cutter cuts the same surface leaning with or against its travel (its
    profile across the feed is symmetric), so the passes of a zigzag keep the lean of the
    first one instead of swinging the tool by twice the lead at every turn: a piece whose mean
    tangent points against its predecessor's (oriented) one by more than 60° is flipped.
    Closed loops (mean tangent near zero) keep their travel sense.
    """
    t = np.asarray(tangent, float)
    piece = np.asarray(piece)
    if not len(t):
        return t.copy()
    ids, inv = np.unique(piece, return_inverse=True)
    mean = np.zeros((len(ids), 3))
    np.add.at(mean, inv, t)
    cnt = np.bincount(inv, minlength=len(ids)).astype(float)
    mean /= np.maximum(cnt, 1.0)[:, None]
    ln = np.linalg.norm(mean, axis=1)
    sign = np.ones(len(ids))
    prev = None
    for k in range(len(ids)):
        if ln[k] < 0.5:
            continue     # a loop or a turning piece: no clear sense
        m = mean[k] / ln[k]
        if prev is not None and float(m @ prev) < -0.5:
            sign[k] = -1.0
        prev = sign[k] * m
    return t * sign[inv][:, None]


def lean_directions(cc: FloatArray, normal: FloatArray, piece: IntArray) -> FloatArray:
    """The directions a flat or bull-nose cutter leans to at each point: the feed directions
    with one sense across neighbouring anti-parallel pieces (:func:`orient_pieces`), and a
    point with no feed direction of its own (a piece of one point: the samples of a fed link
    between tracks) leaning as the point before it does (the first ones as the first point
    that has one), so that the link is cut on the axis the track it leaves ends on instead
    of the bare normal, two turns of the rotary axes fewer at every such link."""
    t = orient_pieces(feed_directions(cc, normal, piece), piece)
    has = np.linalg.norm(t, axis=1) > 0.5 if len(t) else np.zeros(0, bool)
    if not has.any() or has.all():
        return t
    src = np.maximum.accumulate(np.where(has, np.arange(len(t)), -1))
    src = np.where(src < 0, int(np.argmax(has)), src)
    return t[src]


def held_axes(ideal: FloatArray, run: IntArray, tol_deg: float) -> FloatArray:
    """Axes held constant over stretches of each ``run``, each within ``√2 tol_deg`` of its
    point's ``ideal`` axis: the fewest stretches (greedy stabbing,
    :func:`ofdpath.machine.stepped.stretches`) of a common value within ``tan tol_deg`` of
    every point's own in both coordinates of the axes' gnomonic projection ``(u_x, u_y) /
    u_z`` (free of the azimuth's pole at +Z; its distances exceed the angles they stand
    for), so that the program turns the rotary axes in few blocks and moves X Y Z only in
    between (LinuxCNC 2.9 plans every block that turns a rotary axis to stop at its end).
    Axes within 60 deg of +Z only (others keep their own)."""
    ideal = unit(np.asarray(ideal, float))
    run = np.asarray(run)
    n = len(ideal)
    if n < 2 or tol_deg <= 0:
        return ideal.copy()
    steep = ideal[:, 2] < 0.5
    g = ideal[:, :2] / np.maximum(ideal[:, 2], 0.5)[:, None]
    band = np.full((n, 2), math.tan(math.radians(tol_deg)))
    new_run = np.concatenate([[True], run[1:] != run[:-1]]) | steep | np.roll(steep, 1)
    label, held, (lo, hi) = stretches(g, band, new_run, bounds=True)
    # Within what each stretch allows, the value nearest the previous stretch's: the axis
    # turns as little as it can between stretches (in the same run).
    first = np.flatnonzero(np.concatenate([[True], label[1:] != label[:-1]]))
    starts_run = new_run[first]
    for s_ in range(1, len(held)):
        if not starts_run[s_]:
            held[s_] = np.clip(held[s_ - 1], lo[s_], hi[s_])
    out = unit(np.column_stack([held[label], np.ones(n)]))
    out[steep] = ideal[steep]
    return out


def inclined_axes(cc: FloatArray, normal: FloatArray, piece: IntArray, lead_rad: FloatArray, *,
                  V: FloatArray, F: IntArray, tool: ToolConfig, config: AxisConfig = AxisConfig(),
                  tilt_limits_deg: tuple[float, float] = (-120.0, 120.0),
                  run: IntArray | None = None, hold_deg: float = 0.0) -> AxisResult:
    """Tool axes of a flat or bull-nose cutter: the normal leaned by ``lead_rad`` in the feed
    direction (:func:`ofdpath.machine.shape.lead_axes`), the lead kept at least as large as
    each point needs over a window of ``config.smooth_mm`` (a moving maximum, then a moving
    mean over half the window), the axis smoothed along the path like the ``normal`` mode and
    held over stretches of each ``run`` within ``hold_deg`` of that (:func:`held_axes`); the
    caller asks for ``√2 hold_deg`` more lead than the surface needs (the held axis never
    leans less than it needs) and plans the strips for every axis within ``√2 hold_deg`` of
    the ideal one
    (:func:`ofdpath.machine.shape.strip_width`).

    The cutter's own sweep is checked by the drop-cutter in cutter location; here a point
    whose axis leaves the machine's tilt range or whose shank or holder meets the part is
    unreachable (another axis would change the cut, so it is not tilted away).
    """
    cc = np.asarray(cc, float)
    normal = unit(np.asarray(normal, float))
    piece = np.asarray(piece)
    n = len(cc)
    lam = np.asarray(lead_rad, float).copy()
    lam = np.where(np.isfinite(lam), lam, np.radians(tool.lead_max_deg))
    t = lean_directions(cc, normal, piece)
    s = _arc_length(cc, piece)
    if n and config.smooth_mm > 0:
        step = float(np.median(np.diff(s))) if n > 1 else 1.0
        k = int(max(1, round(config.smooth_mm / max(step, 1e-6))))
        lam_max = maximum_filter1d(lam, size=2 * k + 1, mode="nearest")
        lam = np.maximum(lam, smooth_along(lam_max[:, None], s, piece, 0.5 * config.smooth_mm)[:, 0])
    axis = lead_axes(normal, t, lam)
    if n and config.smooth_mm > 0:
        axis = unit(smooth_along(axis, s, piece, config.smooth_mm))
    if n and hold_deg > 0:
        axis = held_axes(axis, piece if run is None else run, hold_deg)
    zmax = np.radians(max(abs(tilt_limits_deg[0]), abs(tilt_limits_deg[1])))
    reachable = np.arccos(np.clip(axis[:, 2], -1, 1)) <= zmax + 1e-9
    if config.collision_check and n:
        clear = Clearance(V, F, tool)
        tip = tip_from_contact(tool, cc, normal, axis)
        k = np.flatnonzero(reachable)
        reachable[k] &= ~clear.collides(tip[k] + tool.radius_mm * axis[k], axis[k])
    tilt = np.degrees(_angle(axis, normal))
    return AxisResult(axis=axis, reachable=reachable, n_tilted=0,
                      n_unreachable=int((~reachable).sum()),
                      max_tilt_deg=float(tilt[reachable].max()) if reachable.any() else 0.0,
                      mode="inclined")


def fixed_cutter_axes(cc: FloatArray, normal: FloatArray, axis: FloatArray, *, V: FloatArray,
                      F: IntArray, tool: ToolConfig, config: AxisConfig = AxisConfig(),
                      tilt_limits_deg: tuple[float, float] = (-120.0, 120.0)) -> AxisResult:
    """A flat or bull-nose cutter held on one ``axis (3,)`` for the whole path, or on
    ``axis (n, 3)`` given per point (one per track), as its strips were planned: a point is
    unreachable where the axis is inclined to the normal more
    than :data:`ofdpath.machine.shape.FIXED_MAX_INCL_DEG` (the cutter's side would face the
    surface), outside the machine's tilt range, or where the shank or holder meets the part.
    The cutter's own sweep is checked by the drop-cutter in cutter location."""
    cc = np.asarray(cc, float)
    normal = unit(np.asarray(normal, float))
    n = len(cc)
    axes = unit(np.broadcast_to(np.asarray(axis, float), (n, 3)).copy())
    incl = np.degrees(_angle(axes, normal)) if n else np.zeros(0)
    zmax = max(abs(tilt_limits_deg[0]), abs(tilt_limits_deg[1]))
    reachable = ((incl <= FIXED_MAX_INCL_DEG + 1e-9)
                 & (np.degrees(np.arccos(np.clip(axes[:, 2], -1, 1))) <= zmax + 1e-9))
    if config.collision_check and n:
        clear = Clearance(V, F, tool)
        tip = tip_from_contact(tool, cc, normal, axes)
        k = np.flatnonzero(reachable)
        reachable[k] &= ~clear.collides(tip[k] + tool.radius_mm * axes[k], axes[k])
    return AxisResult(axis=axes, reachable=reachable, n_tilted=0,
                      n_unreachable=int((~reachable).sum()),
                      max_tilt_deg=float(incl[reachable].max()) if reachable.any() else 0.0,
                      mode="fixed")
