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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.config import ToolConfig
from ofdpath.errors import ConfigError

AXIS_MODES = ("normal", "fixed")


@dataclass(frozen=True)
class AxisConfig:
    """Options of the tool-axis stage (angles in degrees, lengths in mm)."""

    mode: str = "normal"
    lead_deg: float = 0.0
    tilt_deg: float = 0.0
    smooth_mm: float = 2.0
    max_contact_deg: float = 80.0
    collision_check: bool = True
    fixed_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if self.mode not in AXIS_MODES:
            raise ConfigError(f"--axis: unknown mode {self.mode!r} (choose from {', '.join(AXIS_MODES)})")
        for name in ("lead_deg", "tilt_deg"):
            v = getattr(self, name)
            if not np.isfinite(v) or abs(v) >= 45.0:
                raise ConfigError(f"--{name[:-4]}: {v!r} deg must be finite and below 45 deg")
        if not np.isfinite(self.smooth_mm) or self.smooth_mm < 0:
            raise ConfigError(f"--axis-smooth: {self.smooth_mm!r} mm must be >= 0")
        a = np.asarray(self.fixed_axis, float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
            raise ConfigError(f"--fixed-axis: {self.fixed_axis!r} is not a direction")


@dataclass(frozen=True)
class AxisResult:
    """Tool axes for a path.

    axis : (N, 3) float, unit, from the tip toward the spindle, part coordinates.
    reachable : (N,) bool, False where no admissible axis clears the part.
    """

    axis: FloatArray
    reachable: BoolArray
    n_tilted: int
    n_unreachable: int
    max_tilt_deg: float
    mode: str

    def summary(self) -> dict:
        return {
            "mode": self.mode,
            "tilted_for_clearance": self.n_tilted,
            "unreachable_points": self.n_unreachable,
            "max_tilt_from_normal_deg": round(self.max_tilt_deg, 3),
        }


def _unit(v: FloatArray) -> FloatArray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-300, n, 1.0)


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
    return _unit(d)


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


class _Clearance:
    """Ray-cast collision test of the shank and holder cylinders against a mesh."""

    N_RIM = 6

    def __init__(self, V: FloatArray, F: IntArray, tool: ToolConfig) -> None:
        import trimesh

        self.mesh = trimesh.Trimesh(np.asarray(V, float), np.asarray(F, np.int64), process=False)
        self.tool = tool
        self.bbox_diag = float(np.linalg.norm(np.ptp(self.mesh.vertices, axis=0)))

    def collides(self, centre: FloatArray, axis: FloatArray) -> BoolArray:
        """True where the shank (from the ball centre up) or the holder meets the mesh."""
        m = len(centre)
        if m == 0:
            return np.zeros(0, bool)
        tool = self.tool
        # Two unit vectors perpendicular to each axis.
        helper = np.where(np.abs(axis[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        e1 = _unit(np.cross(axis, helper))
        e2 = np.cross(axis, e1)
        ang = np.arange(self.N_RIM) * 2 * np.pi / self.N_RIM
        ring = np.cos(ang)[None, :, None] * e1[:, None] + np.sin(ang)[None, :, None] * e2[:, None]
        # The ball's own equator is at the centre; start the shank rays a hair above it so
        # that the contact itself does not count. The shank radius is capped by the ball.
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
        return hit.reshape(len(starts), m).any(axis=0)


def tool_axes(cc: FloatArray, normal: FloatArray, piece: IntArray, *, V: FloatArray, F: IntArray,
              tool: ToolConfig, config: AxisConfig = AxisConfig(),
              tilt_limits_deg: tuple[float, float] = (-120.0, 120.0)) -> AxisResult:
    """Choose the tool axis of every CC point.

    Parameters
    ----------
    cc, normal : (N, 3) float
        CC points (mm) and unit surface normals toward the tool.
    piece : (N,) int
        Continuous piece of each point (the axis is smoothed within a piece only).
    V, F : the design surface, for the collision check.
    tilt_limits_deg : the machine's tilt axis range; the angle of the axis to +Z must stay
        inside ``max(|lo|, |hi|)``.
    """
    cc = np.asarray(cc, float)
    normal = _unit(np.asarray(normal, float))
    n = len(cc)
    if config.mode == "fixed":
        axis = np.tile(_unit(np.asarray(config.fixed_axis, float)[None]), (n, 1))
    else:
        axis = normal.copy()
        if config.lead_deg or config.tilt_deg:
            f = feed_directions(cc, normal, piece)
            side = _unit(np.cross(normal, f))
            # Lead: lean the spindle back against the feed so the ball cuts off its tip.
            axis = _rotate(axis, side, np.full(n, -np.radians(config.lead_deg)))
            axis = _rotate(axis, f, np.full(n, np.radians(config.tilt_deg)))
        if config.smooth_mm > 0:
            s = _arc_length(cc, piece)
            axis = _unit(smooth_along(axis, s, piece, config.smooth_mm))

    zmax = np.radians(max(abs(tilt_limits_deg[0]), abs(tilt_limits_deg[1])))
    contact = np.radians(config.max_contact_deg)
    z = np.array([0.0, 0.0, 1.0])

    def admissible(ax: FloatArray, nn: FloatArray) -> BoolArray:
        ang_n = np.arccos(np.clip(np.sum(ax * nn, axis=1), -1, 1))
        ang_z = np.arccos(np.clip(ax[:, 2], -1, 1))
        return (ang_n <= contact + 1e-9) & (ang_z <= zmax + 1e-9)

    ok = admissible(axis, normal)
    n_tilted = 0
    if config.collision_check and n:
        clear = _Clearance(V, F, tool)
        centre = cc + tool.radius_mm * normal
        bad = ~ok | clear.collides(centre, axis)
        # Tilt the colliding axes toward +Z (the open side of a part set up facing +Z), then
        # further, in steps, until the assembly is clear and the contact stays on the ball.
        todo = np.flatnonzero(bad)
        # A fixed (3-axis) program has no freedom: what collides is unreachable.
        for frac in (np.linspace(0.1, 1.0, 10) if config.mode != "fixed" else ()):
            if not len(todo):
                break
            cand = _unit((1 - frac) * axis[todo] + frac * z)
            good = admissible(cand, normal[todo]) & ~clear.collides(centre[todo], cand)
            axis[todo[good]] = cand[good]
            n_tilted += int(good.sum())
            todo = todo[~good]
        reachable = np.ones(n, bool)
        reachable[todo] = False
    else:
        reachable = ok
    tilt = np.degrees(np.arccos(np.clip(np.sum(axis * normal, axis=1), -1, 1)))
    return AxisResult(
        axis=axis,
        reachable=reachable,
        n_tilted=n_tilted,
        n_unreachable=int((~reachable).sum()),
        max_tilt_deg=float(tilt[reachable].max()) if reachable.any() else 0.0,
        mode=config.mode,
    )
