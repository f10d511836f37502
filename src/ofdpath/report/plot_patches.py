"""Plot of the setups: the part's faces coloured by the setup and patch that finish them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from ofdpath._types import FloatArray, IntArray
from ofdpath.report import new_figure, save_figure

#: Colours of the patches, setup by setup (tab10 order); grey: unreached, dark: fixture.
PATCH_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
                 "#bcbd22", "#17becf")
UNREACHED = "#9e9e9e"
FIXTURE = "#303030"


def face_colours(n_faces: int, patches: list[IntArray], unreached: IntArray,
                 excluded: IntArray) -> list[str]:
    """A colour per face: its (first) patch's, grey where no setup reaches, dark where the
    fixture holds it, white elsewhere (faces not selected)."""
    col = np.full(n_faces, "#ffffff", dtype=object)
    col[np.asarray(excluded, np.int64)] = FIXTURE
    col[np.asarray(unreached, np.int64)] = UNREACHED
    for k in reversed(range(len(patches))):
        col[np.asarray(patches[k], np.int64)] = PATCH_COLOURS[k % len(PATCH_COLOURS)]
    return col.tolist()


def plot_patches(V: FloatArray, F: IntArray, path: str | Path, *, patches: list[IntArray],
                 labels: list[str], unreached: IntArray, excluded: IntArray,
                 title: str = "") -> Path:
    """Write a PNG: the part from above and from below, each face in its patch's colour.

    ``patches``: the part's faces of each patch (setup by setup), ``labels``: their names for
    the legend (``setup 1 patch 1``, ...).
    """
    from matplotlib.patches import Patch

    fig, ax0 = new_figure(12.0, 5.8)
    ax0.remove()
    colours = face_colours(len(F), patches, unreached, excluded)
    tri = V[F]
    for i, (elev, name) in enumerate(((30, "from above"), (-30, "from below"))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, edgecolors="none",
                                             linewidths=0))
        lo, hi = V.min(axis=0), V.max(axis=0)
        c, s = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())
        ax.set_xlim(c[0] - s, c[0] + s)
        ax.set_ylim(c[1] - s, c[1] + s)
        ax.set_zlim(c[2] - s, c[2] + s)
        ax.view_init(elev=elev, azim=-60)
        ax.set_title(name)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
    handles = [Patch(color=PATCH_COLOURS[k % len(PATCH_COLOURS)], label=lab)
               for k, lab in enumerate(labels)]
    if len(unreached):
        handles.append(Patch(color=UNREACHED, label="no setup reaches"))
    if len(excluded):
        handles.append(Patch(color=FIXTURE, label="fixture"))
    fig.legend(handles=handles, loc="lower center", ncol=min(6, len(handles)))
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
