"""Orientation field (OF) in the parameter plane: paper §2.1, Figure 1(c)-(d), eq 2.3.

The per-vertex feed directions f* are pushed into UV through each triangle's Jacobian (per face,
per corner), turned into doubled-angle vectors e^{2iθ} (so that f and −f agree), weighted by
the feed confidence and interpolated barycentrically at the centres of an H×W grid of square
cells. The orientation of a cell is half the argument of the interpolated doubled vector.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ofdpath._types import BoolArray, FloatArray
from ofdpath.errors import ConfigError
from ofdpath.field.fieldfile import save_field

# Tiny confidence floor so that the orientation stays defined where every direction is equally
# good (sphere, plane); the weight map still reports zero there.
_FLOOR = 1e-9


@dataclass(frozen=True)
class OrientationField:
    """A bidirectional unit field on a regular grid in the parameter plane.

    Attributes
    ----------
    vx, vy : (H, W) float
        Unit orientation at the cell centres (0 outside the mask). (vx, vy) ≡ (−vx, −vy).
    mask : (H, W) bool
        True where the cell centre lies inside the parameter domain.
    weight : (H, W) float
        Confidence-weighted coherence: modulus of the interpolated confidence-weighted
        doubled vector, in [0, 1] (0 outside the mask).
    extent : (u0, u1, v0, v1)
        Grid box in UV. Cell (row i, col j) has its centre at
        ``(u0 + (j + 0.5) du, v0 + (i + 0.5) dv)``, ``du = (u1 − u0)/W = dv = (v1 − v0)/H``.
    """

    vx: FloatArray
    vy: FloatArray
    mask: BoolArray
    weight: FloatArray
    extent: tuple[float, float, float, float]

    @property
    def shape(self) -> tuple[int, int]:
        return self.vx.shape  # type: ignore[return-value]

    @property
    def cell_size(self) -> tuple[float, float]:
        """(du, dv): cell width along u (columns) and height along v (rows)."""
        u0, u1, v0, v1 = self.extent
        H, W = self.vx.shape
        return (u1 - u0) / W, (v1 - v0) / H

    def cell_to_uv(self, xy: FloatArray) -> FloatArray:
        """UV of continuous cell coordinates ``xy (m, 2)`` = (column x, row y); integers are
        cell centres."""
        xy = np.asarray(xy, dtype=np.float64)
        du, dv = self.cell_size
        u0, _, v0, _ = self.extent
        return np.stack([u0 + (xy[..., 0] + 0.5) * du, v0 + (xy[..., 1] + 0.5) * dv], axis=-1)

    def uv_to_cell(self, uv: FloatArray) -> FloatArray:
        """Continuous cell coordinates (column x, row y) of ``uv (m, 2)``; inverse of
        :meth:`cell_to_uv`."""
        uv = np.asarray(uv, dtype=np.float64)
        du, dv = self.cell_size
        u0, _, v0, _ = self.extent
        return np.stack([(uv[..., 0] - u0) / du - 0.5, (uv[..., 1] - v0) / dv - 0.5], axis=-1)

    def doubled(self) -> np.ndarray:
        """Doubled-angle vectors e^{2iθ} (H, W) complex, 0 outside the mask."""
        z = (self.vx + 1j * self.vy) ** 2
        return np.where(self.mask, z, 0.0)


def grid_for(uv: FloatArray, size: int) -> tuple[int, int, tuple[float, float, float, float]]:
    """Grid of square cells over the bounding box of ``uv (n, 2)``, ``size`` cells on the long
    side. Returns ``H, W, extent``; the box is centred on the UV bounding box."""
    if int(size) != size or size < 2:
        raise ConfigError(f"--size: need an integer of at least 2 cells, got {size!r}")
    size = int(size)
    lo = uv.min(axis=0)
    hi = uv.max(axis=0)
    span = hi - lo
    long_side = float(span.max())
    if not np.isfinite(long_side) or long_side <= 0:
        raise ConfigError("flattening: the parameter domain is degenerate (zero extent)")
    cell = long_side / size
    W = max(1, int(np.ceil(span[0] / cell - 1e-9)))
    H = max(1, int(np.ceil(span[1] / cell - 1e-9)))
    cu = 0.5 * (lo[0] + hi[0])
    cv = 0.5 * (lo[1] + hi[1])
    extent = (cu - 0.5 * W * cell, cu + 0.5 * W * cell, cv - 0.5 * H * cell, cv + 0.5 * H * cell)
    return H, W, tuple(float(e) for e in extent)  # type: ignore[return-value]


def push_corners(smap: Any, feed: Any) -> FloatArray:
    """Feed directions pushed into UV per face and corner.

    Parameters
    ----------
    smap : SurfaceMap
        With ``F (m, 3)`` and ``jacobians (m, 2, 3)`` (or ``push_to_uv(face, vec3)``).
    feed : FeedField or (n, 3) float
        Per-vertex feed directions (``feed.f``).

    Returns
    -------
    g : (m, 3, 2) float
        The direction of the vertex at corner c of face t mapped by the Jacobian of face t.
    """
    f = np.asarray(getattr(feed, "f", feed), dtype=np.float64)
    F = np.asarray(smap.F)
    m = F.shape[0]
    J = getattr(smap, "jacobians", None)
    if J is not None:
        # Same as push_to_uv per corner, without repeating each (2, 3) Jacobian three times.
        return np.einsum("mij,mcj->mci", np.asarray(J), f[F])
    faces = np.repeat(np.arange(m, dtype=np.int64), 3)
    g = smap.push_to_uv(faces, f[F.reshape(-1)])
    return np.asarray(g, dtype=np.float64).reshape(m, 3, 2)


def doubled_angle(g: FloatArray) -> np.ndarray:
    """Unit doubled-angle vectors e^{2iθ} of 2D directions ``g (..., 2)`` (0 where g = 0)."""
    gx, gy = g[..., 0], g[..., 1]
    n2 = gx * gx + gy * gy
    z = (gx + 1j * gy) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n2 > 0, z / np.where(n2 > 0, n2, 1.0), 0.0)


def rasterise(smap: Any, feed: Any, *, size: int = 256) -> OrientationField:
    """Orientation field of ``feed`` in the parameter plane of ``smap``.

    Parameters
    ----------
    smap : SurfaceMap
        The flattening: ``UV (n, 2)``, ``F (m, 3)``, ``push_to_uv`` and ``locate(uv)`` (face
        and barycentric coordinates of UV points, face −1 outside).
    feed : FeedField
        Per-vertex ``f (n, 3)`` and ``confidence (n,)`` (no-fit vertices carry 0).
    size : int
        Cells on the long side of the UV bounding box; cells are square.

    Returns
    -------
    OrientationField
    """
    uv = np.asarray(_uv_of(smap), dtype=np.float64)
    F = np.asarray(smap.F)
    H, W, extent = grid_for(uv, size)
    u0, u1, v0, v1 = extent
    cell = (u1 - u0) / W

    z = doubled_angle(push_corners(smap, feed))                         # (m, 3)
    conf = np.asarray(getattr(feed, "confidence", np.ones(uv.shape[0])), dtype=np.float64)
    conf = np.where(np.isfinite(conf), conf, 0.0)
    c = conf[F]                                                         # (m, 3)

    jj, ii = np.meshgrid(np.arange(W), np.arange(H), indexing="xy")
    centres = np.column_stack([u0 + (jj.ravel() + 0.5) * cell, v0 + (ii.ravel() + 0.5) * cell])
    face, bary = _locate(smap, centres)
    inside = face >= 0
    fi = face[inside]
    b = bary[inside]
    zc = z[fi]
    cc = c[fi]
    Zw = np.sum(b * cc * zc, axis=1)
    Zo = np.sum(b * (cc + _FLOOR) * zc, axis=1)

    vx = np.zeros(H * W)
    vy = np.zeros(H * W)
    wt = np.zeros(H * W)
    theta = 0.5 * np.angle(Zo)
    vx[inside] = np.cos(theta)
    vy[inside] = np.sin(theta)
    wt[inside] = np.clip(np.abs(Zw), 0.0, 1.0)
    return OrientationField(
        vx=vx.reshape(H, W), vy=vy.reshape(H, W), mask=inside.reshape(H, W),
        weight=wt.reshape(H, W), extent=extent,
    )


def save(field: OrientationField, path: str | Path) -> Path:
    """Write ``field`` in the SPEC §3 ``.npz`` format (plus ``extent`` and ``weight``)."""
    save_field(path, field.vx, field.vy, mask=field.mask,
               extent=np.asarray(field.extent, dtype=np.float64), weight=field.weight)
    return Path(path)


def _uv_of(smap: Any) -> FloatArray:
    for name in ("UV", "uv"):
        if hasattr(smap, name):
            return getattr(smap, name)
    raise AttributeError("surface map has no UV coordinates")


def _locate(smap: Any, uv: FloatArray) -> tuple[np.ndarray, FloatArray]:
    """Face (k,) int (−1 outside) and barycentric coordinates (k, 3) of UV points."""
    out = smap.locate(uv)
    face = np.asarray(out[0], dtype=np.int64)
    bary = np.asarray(out[1], dtype=np.float64)
    return face, bary
