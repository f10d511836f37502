"""Scallop map of a verification: residual height per surface sample, seen from the tool side."""

from __future__ import annotations

from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.lines import Line2D

from ofdpath.report import new_figure, save_figure

#: Samples drawn at most (an even subsample of larger sets).
MAX_POINTS = 150000


def plot_verify(result, path: str | Path, *, title: str = "", gouge_tol_mm: float = 0.01) -> Path:
    """Write a PNG of the residual heights of a :class:`~ofdpath.check.verify.VerifyResult`.

    Samples are drawn in part XY (mm), coloured by residual height from 0 to 2h (values
    above are drawn at the cap colour); unreachable samples are grey, uncut samples black,
    gouges (residual below ``-gouge_tol_mm``) red crosses and the boundary band (within r of
    the mesh boundary, not counted) faint.

    Parameters
    ----------
    result : VerifyResult with ``points (n, 3)``, ``residual (n,)``, ``reachable (n,)``,
        ``counted (n,)``, ``scallop_mm`` and ``radius_mm``.
    path : output PNG path.
    title : figure title (the verify figures are appended).
    """
    P = np.asarray(result.points, float)
    res = np.asarray(result.residual, float)
    reach = np.asarray(result.reachable, bool)
    counted = np.asarray(result.counted, bool)
    h = float(result.scallop_mm) or 0.1
    if len(P) > MAX_POINTS:
        keep = np.linspace(0, len(P) - 1, MAX_POINTS).astype(np.int64)
        P, res, reach, counted = P[keep], res[keep], reach[keep], counted[keep]
    # Draw the top-most sample last where points overlap in projection.
    order = np.argsort(P[:, 2], kind="stable") if len(P) else np.zeros(0, np.int64)
    P, res, reach, counted = P[order], res[order], reach[order], counted[order]

    fig, ax = new_figure(8.0, 7.0)
    # Marker size (pt^2) so that the samples tile their bounding box at ~430 pt across.
    ext = np.ptp(P[:, :2], axis=0) if len(P) else np.ones(2)
    span = float(max(ext.max(), 1e-9))
    spacing = np.sqrt(max(float(ext[0] * ext[1]), span * span * 1e-3) / max(len(P), 1))
    size = float(np.clip((2.2 * spacing * 430.0 / span) ** 2, 0.2, 30.0))
    band = ~counted
    unreach = counted & ~reach
    cut = counted & reach & np.isfinite(res)
    uncut = counted & reach & ~np.isfinite(res)
    gouge = counted & np.isfinite(res) & (res < -gouge_tol_mm)
    cmap = mpl.colormaps["viridis"]
    norm = mpl.colors.Normalize(vmin=0.0, vmax=2 * h)
    # One scatter in z order with per-sample colours, so overlapping samples occlude as seen
    # from the tool side whatever their class.
    rgba = np.zeros((len(P), 4))
    rgba[cut] = cmap(norm(np.clip(res[cut], 0.0, 2 * h)))
    styles = [(band, "#e4e4e4", "boundary band (not counted)"),
              (unreach, "#808080", "unreachable"),
              (uncut, "#000000", "uncut")]
    handles = []
    for mask, colour, label in styles:
        if mask.any():
            rgba[mask] = mpl.colors.to_rgba(colour)
            handles.append(Line2D([], [], ls="", marker="o", ms=5, color=colour, label=label))
    ax.scatter(P[:, 0], P[:, 1], s=size, c=rgba, lw=0, rasterized=True)
    if gouge.any():
        ax.scatter(P[gouge, 0], P[gouge, 1], s=max(size * 1.5, 6.0), c="red", marker="x", lw=0.8)
        handles.append(Line2D([], [], ls="", marker="x", ms=5, color="red",
                              label=f"gouge > {gouge_tol_mm:g} mm"))
    sc = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sc, ax=ax, shrink=0.8)
    cb.set_label(f"residual height (mm), capped at 2h = {2 * h:g}")
    cb.ax.axhline(h, color="white", lw=1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    figs = (f"max scallop {result.max_scallop_mm:.4f} mm, ≤ h on "
            f"{100 * result.scallop_ok_fraction:.2f} %, reachable "
            f"{100 * result.reachable_fraction:.1f} %, max gouge {result.max_gouge_mm:.4f} mm")
    ax.set_title(f"{title}\n{figs}" if title else figs, fontsize=9)
    if handles:
        ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.8)
    return save_figure(fig, path)
