"""Plots of the feed-direction stage: OFD on the 3D surface, OF in UV, strip-width map."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.tri as mtri
import numpy as np
from matplotlib.collections import LineCollection
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

from ofdpath._types import FloatArray, IntArray
from ofdpath.report import new_figure, save_figure
from ofdpath.report.display import reduce_mesh

#: Faces the strip-width map draws at most; larger meshes are drawn reduced (display only,
#: :func:`ofdpath.report.display.reduce_mesh`: each cluster at its vertices' mean width).
MAX_MAP_FACES = 40_000


def _pick(n: int, max_n: int, seed: int = 0) -> np.ndarray:
    """Up to ``max_n`` indices of ``range(n)``, spread evenly (deterministic)."""
    if n <= max_n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, max_n).astype(np.int64))


def plot_ofd_3d(V: FloatArray, F: IntArray, feed: Any, path: str | Path, *,
                max_segments: int = 2500, max_faces: int = 20000) -> Path:
    """The feed directions f* as short segments on the 3D surface (decimated; the surface
    drawn reduced to ``max_faces`` triangles, display only).

    Parameters
    ----------
    V : (n, 3) float, F : (m, 3) int
        The surface (mm).
    feed : FeedField
        Per-vertex ``f``, ``w_mm``, ``no_fit``.
    path : PNG file to write.
    """
    fig, ax = new_figure(7.5, 6.5, projection="3d")
    Vr, Fr, _ = reduce_mesh(V, F, max_faces)        # display only: a closed surface
    tris = Vr[Fr]
    ax.add_collection3d(Poly3DCollection(tris, facecolor=(0.82, 0.84, 0.88, 0.55),
                                         edgecolor="none"))
    idx = _pick(len(V), max_segments)
    span = float(np.ptp(V, axis=0).max()) or 1.0
    half = 0.5 * span / max(np.sqrt(len(idx)), 1.0)
    p, d = V[idx], feed.f[idx]
    seg = np.stack([p - half * d, p + half * d], axis=1)
    colors = np.where(feed.no_fit[idx][:, None], [[0.85, 0.1, 0.1, 1.0]],
                      [[0.05, 0.25, 0.7, 1.0]])
    ax.add_collection3d(Line3DCollection(seg, colors=colors, linewidths=0.9))
    lo, hi = V.min(axis=0), V.max(axis=0)
    c = 0.5 * (lo + hi)
    for setter, k in ((ax.set_xlim, 0), (ax.set_ylim, 1), (ax.set_zlim, 2)):
        setter(c[k] - 0.5 * span, c[k] + 0.5 * span)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    title = f"optimal feed directions ({feed.mode})"
    if feed.n_no_fit:
        title += f" — {feed.n_no_fit} vertices where the tool does not fit (red)"
    ax.set_title(title, fontsize=9)
    return save_figure(fig, path)


def plot_field_uv(field: Any, path: str | Path, *, max_arrows: int = 48) -> Path:
    """The orientation field in the parameter plane as short unsigned segments, shaded by
    weight (confidence-weighted coherence)."""
    fig, ax = new_figure(7.0, 6.5)
    u0, u1, v0, v1 = field.extent
    wimg = np.where(field.mask, field.weight, np.nan)
    im = ax.imshow(wimg, origin="lower", extent=(u0, u1, v0, v1), cmap="Greys", vmin=0,
                   vmax=max(float(np.nanmax(wimg)) if field.mask.any() else 1.0, 1e-12),
                   interpolation="nearest")
    fig.colorbar(im, ax=ax, shrink=0.8, label="weight")
    H, W = field.vx.shape
    step = max(1, int(np.ceil(max(H, W) / max_arrows)))
    ii, jj = np.mgrid[step // 2:H:step, step // 2:W:step]
    ii, jj = ii.ravel(), jj.ravel()
    keep = field.mask[ii, jj]
    ii, jj = ii[keep], jj[keep]
    uv = field.cell_to_uv(np.column_stack([jj, ii]).astype(float))
    du, _ = field.cell_size
    half = 0.42 * step * du
    d = np.column_stack([field.vx[ii, jj], field.vy[ii, jj]])
    seg = np.stack([uv - half * d, uv + half * d], axis=1)
    ax.add_collection(LineCollection(seg, colors="tab:blue", linewidths=1.0))
    ax.set_xlim(u0, u1)
    ax.set_ylim(v0, v1)
    ax.set_aspect("equal")
    ax.set_xlabel("u")
    ax.set_ylabel("v")
    ax.set_title(f"orientation field {W}×{H}", fontsize=9)
    return save_figure(fig, path)


def plot_strip_width(V: FloatArray, F: IntArray, feed: Any, path: str | Path, *,
                     uv: FloatArray | None = None, loops: list[IntArray] | None = None) -> Path:
    """Strip width w(f*) (mm) per vertex, seen from the tool (+Z) or in ``uv`` if given;
    vertices where the tool does not fit are drawn in red. Above :data:`MAX_MAP_FACES`
    triangles the map is drawn from a mesh reduced for display (the colour range and the red
    vertices are the full mesh's; the boundary ``loops``, when given, keep the outline)."""
    fig, ax = new_figure(7.0, 6.0)
    xy = V[:, :2] if uv is None else np.asarray(uv)
    w = np.asarray(feed.w_mm, dtype=np.float64)
    bad = ~np.isfinite(w)
    wf = np.where(bad, np.nanmin(w) if (~bad).any() else 0.0, w)
    # Eq 2.1 grows without bound as a concave radius nears the tool radius: clip the colours
    # to the bulk of the surface so that the map stays readable.
    hi = float(np.percentile(wf, 98)) if wf.size else 1.0
    lo = float(wf.min()) if wf.size else 0.0
    # Clustered in 3D (or in UV for the UV map), drawn in the map's plane.
    rim = np.concatenate([np.asarray(lp, np.int64) for lp in loops]) if loops else None
    _, Fs, (xys, ws) = reduce_mesh(V if uv is None else xy, F, MAX_MAP_FACES, xy, wf, pin=rim)
    tri = mtri.Triangulation(xys[:, 0], xys[:, 1], Fs)
    tc = ax.tripcolor(tri, ws, shading="gouraud", cmap="viridis", vmin=lo,
                      vmax=max(hi, lo + 1e-9))
    fig.colorbar(tc, ax=ax, shrink=0.8, label="strip width w (mm)")
    if bad.any():
        ax.plot(xy[bad, 0], xy[bad, 1], ".", color="red", ms=2, label="tool does not fit")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)" if uv is None else "u")
    ax.set_ylabel("y (mm)" if uv is None else "v")
    ax.set_title(f"strip width (eq 2.1), {feed.mode} mode", fontsize=9)
    return save_figure(fig, path)


def plot_all(V: FloatArray, F: IntArray, feed: Any, field: Any, out: Any, *,
             loops: list[IntArray] | None = None) -> list[Path]:
    """The three plots of the stage into ``out`` (an :class:`~ofdpath.outputs.Outputs` or a
    directory): ``ofd_3d.png``, ``field_uv.png``, ``strip_width.png`` (``loops``: the
    boundary loops, as :func:`plot_strip_width`)."""
    where = out.path if hasattr(out, "path") else (lambda name: Path(out) / name)
    return [
        plot_ofd_3d(V, F, feed, where("ofd_3d.png")),
        plot_field_uv(field, where("field_uv.png")),
        plot_strip_width(V, F, feed, where("strip_width.png"), loops=loops),
    ]
