"""Plot of a toolpath's tracks: the parameter plane (UV) and the surface (3D), side by side."""

from __future__ import annotations

from pathlib import Path

import matplotlib.cm as cm
import numpy as np
from matplotlib.collections import LineCollection
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from ofdpath.report import new_figure, save_figure


def _segments(X: np.ndarray, link: np.ndarray, kind: int) -> np.ndarray:
    """(k, 2, d) segments of the moves that arrive with ``link == kind``."""
    i = np.flatnonzero(link[1:] == kind) + 1
    return np.stack([X[i - 1], X[i]], axis=1)


def track_runs(cut: np.ndarray, track: np.ndarray) -> list[np.ndarray]:
    """The cutting moves ``cut`` (indices of the points they arrive at, increasing) as runs
    of consecutive moves along one track: each run's point indices, from the point before its
    first move. One polyline per run draws what one segment per move drew, as a path per
    track instead of one per move (tens of thousands)."""
    brk = np.flatnonzero((np.diff(cut) != 1) | (track[cut[1:]] != track[cut[:-1]])) + 1
    return [np.arange(r[0] - 1, r[-1] + 1) for r in np.split(cut, brk) if len(r)]


def plot_tracks(toolpath, smap, path: str | Path, *, title: str | None = None,
                max_points_3d: int = 60000) -> Path:
    """Write a PNG with the UV view (tracks over the domain outline) and a 3D view.

    Cutting moves are coloured by track (cut order), fed links are grey, retracts dashed red
    in UV. Returns the path written.
    """
    tp = toolpath
    fig, ax = new_figure(13.0, 6.0)
    ax.remove()
    ax_uv = fig.add_subplot(1, 2, 1)
    ax_3d = fig.add_subplot(1, 2, 2, projection="3d")
    cmap = cm.get_cmap("viridis") if hasattr(cm, "get_cmap") else cm.viridis
    ntr = max(int(tp.n_tracks), 1)

    # UV view.
    for k, loop in enumerate(smap.boundary_uv):
        lp = np.vstack([loop, loop[:1]])
        ax_uv.plot(lp[:, 0], lp[:, 1], color="k", lw=1.2 if k == 0 else 0.9)
    cut = np.flatnonzero(tp.link[1:] == 0) + 1
    runs = track_runs(cut, tp.track) if len(cut) else []
    colours = cmap(np.array([tp.track[r[-1]] for r in runs]) / max(ntr - 1, 1))
    ax_uv.add_collection(LineCollection([tp.uv[r] for r in runs], colors=colours,
                                        linewidths=0.6))
    fed = _segments(tp.uv, tp.link, 1)
    if len(fed):
        ax_uv.add_collection(LineCollection(fed, colors="0.55", linewidths=0.6))
    rap = _segments(tp.uv, tp.link, 2)
    if len(rap):
        ax_uv.add_collection(LineCollection(rap, colors="tab:red", linewidths=0.6,
                                            linestyles="dashed"))
    ax_uv.set_aspect("equal")
    ax_uv.autoscale_view()
    ax_uv.set_xlabel("u")
    ax_uv.set_ylabel("v")
    rest = int(tp.meta.get("rest_points", 0))
    ax_uv.set_title(f"{tp.strategy}: {tp.n_tracks} tracks, {tp.n_cc} CC points, "
                    f"{tp.n_retracts} retracts"
                    + (f" (incl. a rest pass through {rest} points)" if rest else ""), fontsize=9)

    # 3D view (cutting moves only; thinned for very long paths).
    step = max(1, len(cut) // max_points_3d)
    if step == 1:
        ax_3d.add_collection3d(Line3DCollection([tp.cc[r] for r in runs], colors=colours,
                                                linewidths=0.5))
    else:
        c3 = cut[::step]
        seg3 = np.stack([tp.cc[c3 - 1], tp.cc[c3]], axis=1)
        ax_3d.add_collection3d(Line3DCollection(seg3, colors=cmap(tp.track[c3] / max(ntr - 1, 1)),
                                                linewidths=0.5))
    lo, hi = tp.cc.min(axis=0), tp.cc.max(axis=0)
    mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-9)
    ax_3d.set_xlim(mid[0] - half, mid[0] + half)
    ax_3d.set_ylim(mid[1] - half, mid[1] + half)
    ax_3d.set_zlim(mid[2] - half, mid[2] + half)
    ax_3d.set_xlabel("x (mm)")
    ax_3d.set_ylabel("y (mm)")
    ax_3d.set_zlabel("z (mm)")
    ax_3d.set_title(f"cut length {tp.length_mm:.0f} mm", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)
