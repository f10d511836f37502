"""Plot of pattern detection: the per-window detection map under the orientation field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.patches import Patch, Rectangle

from ofdpath.field.moments import PATTERNS
from ofdpath.report import new_figure, save_figure

_COLOURS = {"none": "#dddddd", "curl": "#1f77b4", "star": "#d62728", "spiral": "#9467bd",
            "shear": "#2ca02c"}


def plot_detection(vx, vy, mask, det, path: str | Path, *, title: str | None = None) -> Path:
    """Detection map (colour per window centre) with the field drawn as headless segments.

    Parameters
    ----------
    vx, vy : (H, W) float
        Orientation field (row = y, column = x).
    mask : (H, W) bool or None
    det : ofdpath.field.moments.Detection
        With ``map_pattern`` (call ``detect(..., with_map=True)``).
    path : str or Path
        PNG to write.
    title : str, optional

    Returns
    -------
    Path
    """
    vx = np.asarray(vx, dtype=float)
    vy = np.asarray(vy, dtype=float)
    h, w = vx.shape
    m = np.ones((h, w), bool) if mask is None else np.asarray(mask, bool)
    fig, ax = new_figure(7.0, 6.4)
    names = ("none",) + PATTERNS
    cmap = ListedColormap([_COLOURS[n] for n in names])
    # Window centres whose window holds too little of the domain are not classified at all:
    # drawn apart from "none" (no template near enough).
    unclassified = None
    if det.map_pattern is not None:
        img = det.map_pattern.astype(float) + 1.0          # -1..3 -> 0..4
        if det.map_distance is not None:
            unclassified = m & np.all(np.isnan(det.map_distance), axis=-1)
            img = np.where(unclassified, np.nan, img)
        img = np.where(m, img, np.nan)
        ax.imshow(img, cmap=cmap, vmin=-0.5, vmax=len(names) - 0.5, origin="lower",
                  interpolation="nearest", alpha=0.55, extent=(-0.5, w - 0.5, -0.5, h - 0.5))
    step = max(1, int(round(max(h, w) / 40)))
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    u, v = vx[::step, ::step], vy[::step, ::step]
    n = np.hypot(u, v)
    keep = m[::step, ::step] & (n > 0)
    u = np.where(keep, u / np.where(n > 0, n, 1), 0)
    v = np.where(keep, v / np.where(n > 0, n, 1), 0)
    ax.quiver(xs[keep], ys[keep], u[keep], v[keep], angles="xy", pivot="middle",
              headwidth=0, headlength=0, headaxislength=0, scale=1.1 / step, scale_units="xy",
              width=0.003, color="k")
    if det.centre_xy is not None:
        cx, cy = det.centre_xy
        ax.plot([cx], [cy], marker="+", ms=16, mew=2.5, color="#ff7f0e")
        r = det.window / 2.0
        ax.add_patch(Rectangle((cx - r, cy - r), 2 * r, 2 * r, fill=False, ec="#ff7f0e", lw=1.5,
                               ls="--"))
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(-0.5, h - 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (column)")
    ax.set_ylabel("y (row)")
    extra = ""
    if det.alpha_deg is not None:
        extra = f", α = {det.alpha_deg:.1f}°"
    if det.beta_deg is not None:
        extra = f", β = {det.beta_deg:.1f}°"
    dtxt = "  ".join(f"{k} {v:.3f}" for k, v in det.distances.items())
    ax.set_title(title or f"pattern: {det.pattern}{extra}\n{dtxt}", fontsize=10)
    handles = [Patch(color=_COLOURS[n], label=n) for n in names]
    if unclassified is not None and unclassified.any():
        handles.append(Patch(facecolor="white", edgecolor="#999999",
                             label="not classified (window mostly outside)"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.85)
    return save_figure(fig, path)
