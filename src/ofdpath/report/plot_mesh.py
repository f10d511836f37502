"""Plot of intake: the surface in part coordinates beside its UV layout.

A mesh of more than :data:`MAX_FACES` triangles is drawn reduced for display only
(:func:`ofdpath.report.display.reduce_mesh`, vertex clustering: the surface in 3D, the
layout in UV), a closed surface at about the picture's resolution.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection

from ofdpath._types import FloatArray, IntArray
from ofdpath.report import new_figure, save_figure
from ofdpath.report.display import reduce_mesh

#: Faces drawn as they are at most; a larger mesh is drawn reduced (display only) to
#: :data:`DRAWN_FACES` in 3D (the same picture at this size) and :data:`WIRE_FACES` in UV.
MAX_FACES = 80000
DRAWN_FACES = 40000
#: Faces of the UV wireframe of a reduced mesh: a denser one is a grey mass at this size.
WIRE_FACES = 20000


def plot_mesh(V: FloatArray, F: IntArray, path: str | Path, *, uv: FloatArray | None = None,
              loops: list[IntArray] | None = None, color: FloatArray | None = None,
              color_label: str = "z (mm)", title: str = "") -> Path:
    """Write a PNG: the surface (3D, coloured) and, when given, its UV layout.

    Parameters
    ----------
    V : (n, 3) float64, mm, part coordinates.
    F : (m, 3) int64
    path : output PNG path.
    uv : (n, 2) float64, optional
        Parameter-plane position per vertex; drawn as a wireframe with the boundary loops.
    loops : list of (k,) int64, optional
        Boundary loops (outer first), drawn in both panels.
    color : (n,) float64, optional
        Per-vertex value for the 3D colour (default: z).
    color_label : str
        Colour-bar label.
    title : str
        Figure title.
    """
    fig, ax0 = new_figure(12.0 if uv is not None else 7.0, 5.5)
    ax0.remove()
    ncol = 2 if uv is not None else 1
    ax = fig.add_subplot(1, ncol, 1, projection="3d")
    big = len(F) > MAX_FACES
    c = V[:, 2] if color is None else np.asarray(color, dtype=float)
    Vs, Fs, (cs,) = reduce_mesh(V, F, DRAWN_FACES, c) if big else (V, F, (c,))
    fc = cs[Fs].mean(axis=1)
    surf = ax.plot_trisurf(Vs[:, 0], Vs[:, 1], Vs[:, 2], triangles=Fs, cmap="viridis",
                           linewidth=0.0, antialiased=False)
    surf.set_array(fc)
    # Robust colour range: a few spikes (boundary, slivers) must not wash out the rest.
    lo, hi = np.percentile(fc, [2, 98]) if len(fc) else (0.0, 1.0)
    surf.set_clim(lo, hi if hi > lo else lo + 1e-12)
    fig.colorbar(surf, ax=ax, shrink=0.6, label=color_label)
    for k, lp in enumerate(loops or []):
        cl = np.r_[lp, lp[:1]]
        ax.plot(V[cl, 0], V[cl, 1], V[cl, 2], color="red" if k == 0 else "orange", lw=1.0)
    span = (V.max(axis=0) - V.min(axis=0)).max() / 2 or 1.0
    mid = (V.max(axis=0) + V.min(axis=0)) / 2
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_zlim(mid[2] - span, mid[2] + span)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title("surface (part coordinates, tool from +Z)")
    if uv is not None:
        ax2 = fig.add_subplot(1, 2, 2)
        if big:
            # Each edge once, as one path (a collection of segments costs a path each).
            # The outline pinned (in 3D the loops are drawn over a surface just inside them).
            rim = np.concatenate([np.asarray(lp, np.int64) for lp in loops]) if loops else None
            uvs, Fu, _ = reduce_mesh(uv, F, WIRE_FACES, pin=rim)
            e = np.sort(np.concatenate([Fu[:, [0, 1]], Fu[:, [1, 2]], Fu[:, [2, 0]]]), axis=1)
            e = np.unique(e, axis=0)
            xy = np.concatenate([uvs[e], np.full((len(e), 1, 2), np.nan)], axis=1).reshape(-1, 2)
            ax2.plot(xy[:, 0], xy[:, 1], color="0.45", lw=0.2)
        else:
            seg = uv[np.stack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], 1).reshape(-1, 2)]
            ax2.add_collection(LineCollection(seg, colors="0.45", linewidths=0.2))
        for k, lp in enumerate(loops or []):
            cl = np.r_[lp, lp[:1]]
            ax2.plot(uv[cl, 0], uv[cl, 1], color="red" if k == 0 else "orange", lw=1.0)
        ax2.set_xlim(uv[:, 0].min(), uv[:, 0].max())
        ax2.set_ylim(uv[:, 1].min(), uv[:, 1].max())
        ax2.set_aspect("equal")
        ax2.set_xlabel("u")
        ax2.set_ylabel("v")
        ax2.set_title("UV layout (harmonic map)")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
