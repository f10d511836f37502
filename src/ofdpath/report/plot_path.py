"""Plots of the finished path: the toolpath coloured by feed (UV and 3D), the feed along the
path, the lead and tilt of an inclined cutter along it, and the compare bar chart."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from ofdpath._types import FloatArray
from ofdpath.report import new_figure, save_figure
from ofdpath.report.html import display_indices

#: Segments drawn at most per panel (longer paths are drawn at a stride; links stay exact).
MAX_SEGMENTS = 120_000

_AXIS_NAMES = ("X", "Y", "Z", "rot 1", "rot 2")


def _cut_segments(link: np.ndarray, max_segments: int) -> np.ndarray:
    """End indices ``i`` of the cut segments (i-1 -> i) to draw, thinned to ``max_segments``
    by merging consecutive cut moves (the start of each drawn piece is ``prev[i]``)."""
    idx, _ = display_indices(link, max_segments)
    return idx


def _pieces(X: np.ndarray, link: np.ndarray, max_segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Drawn cut segments ``(k, 2, d)`` between displayed points and the index of each end."""
    idx = _cut_segments(link, max_segments)
    if len(idx) < 2:
        return np.zeros((0, 2, X.shape[1])), np.zeros(0, np.int64)
    a, b = idx[:-1], idx[1:]
    ok = link[b] == 0
    return np.stack([X[a[ok]], X[b[ok]]], axis=1), b[ok]


def _links(X: np.ndarray, link: np.ndarray, kind: int) -> np.ndarray:
    i = np.flatnonzero(link[1:] == kind) + 1
    return np.stack([X[i - 1], X[i]], axis=1)


def plot_toolpath_feed(cc: FloatArray, link: np.ndarray, feed_mm_s: FloatArray, path: str | Path, *,
                       uv: FloatArray | None = None, boundary_uv: Sequence[np.ndarray] = (),
                       title: str = "", max_segments: int = MAX_SEGMENTS) -> Path:
    """The toolpath coloured by feed: UV (when ``uv`` is given) and 3D, side by side.

    Parameters
    ----------
    cc : (N, 3) float, mm
        CC points in cut order.
    link : (N,) int
        Arrival kind per point (0 cut, 1 fed link, 2 retract + rapid + plunge).
    feed_mm_s : (N,) float
        Feed into each point, mm/s.
    path : PNG file to write.
    uv : (N, 2) float, optional
        Parameter-plane position per point.
    boundary_uv : list of (k, 2) float
        Domain outlines drawn in the UV panel (outer first).
    title : str
    max_segments : int
        Display limit per panel.

    Returns
    -------
    Path
    """
    cc = np.asarray(cc, dtype=float)
    link = np.asarray(link)
    feed = np.asarray(feed_mm_s, dtype=float)
    two = uv is not None and len(uv) == len(cc)
    fig, ax0 = new_figure(13.0 if two else 7.5, 6.0)
    ax0.remove()
    cut_f = feed[link == 0] if (link == 0).any() else feed
    lo, hi = (float(np.nanmin(cut_f)), float(np.nanmax(cut_f))) if len(cut_f) else (0.0, 1.0)
    constant = hi - lo < 0.01 * max(abs(hi), 1.0)
    if constant:
        # A constant feed: a readable bar around it instead of a 1e-9 wide one.
        lo, hi = lo - 1.0, hi + 1.0
    norm = mpl.colors.Normalize(vmin=lo, vmax=hi)
    cmap = mpl.colormaps["viridis"]
    panels = []
    if two:
        ax = fig.add_subplot(1, 2, 1)
        uv = np.asarray(uv, dtype=float)
        for k, loop in enumerate(boundary_uv):
            lp = np.vstack([loop, loop[:1]])
            ax.plot(lp[:, 0], lp[:, 1], color="k", lw=1.0 if k == 0 else 0.8)
        seg, end = _pieces(uv, link, max_segments)
        ax.add_collection(LineCollection(seg, colors=cmap(norm(feed[end])), linewidths=0.7))
        for kind, style in ((1, dict(colors="0.4", linewidths=0.8)),
                            (2, dict(colors="tab:red", linewidths=0.8, linestyles="dashed"))):
            s = _links(uv, link, kind)
            if len(s):
                ax.add_collection(LineCollection(s, **style))
        ax.autoscale_view()
        ax.set_aspect("equal")
        ax.set_xlabel("u (parameter plane)")
        ax.set_ylabel("v (parameter plane)")
        ax.set_title("UV: cut coloured by feed, links grey, retracts dashed red", fontsize=9)
        panels.append(ax)
    ax3 = fig.add_subplot(1, 2 if two else 1, 2 if two else 1, projection="3d")
    seg, end = _pieces(cc, link, max_segments)
    ax3.add_collection3d(Line3DCollection(seg, colors=cmap(norm(feed[end])), linewidths=0.6))
    for kind, style in ((1, dict(colors="0.4", linewidths=0.8)),
                        (2, dict(colors="tab:red", linewidths=0.8, linestyles="dashed"))):
        s = _links(cc, link, kind)
        if len(s):
            ax3.add_collection3d(Line3DCollection(s, **style))
    if len(cc):
        lo3, hi3 = cc.min(axis=0), cc.max(axis=0)
        mid, half = (lo3 + hi3) / 2, max(float((hi3 - lo3).max()) / 2, 1e-9)
        ax3.set_xlim(mid[0] - half, mid[0] + half)
        ax3.set_ylim(mid[1] - half, mid[1] + half)
        ax3.set_zlim(mid[2] - half, mid[2] + half)
    ax3.set_xlabel("x (mm)")
    ax3.set_ylabel("y (mm)")
    ax3.set_zlabel("z (mm)")
    ax3.set_title(f"3D: {len(cc):,} CC points"
                  + (f"; feed {0.5 * (lo + hi):.4g} mm/s on every cut segment" if constant else ""),
                  fontsize=9)
    sm = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, ax=[ax3] + panels, shrink=0.7, pad=0.12, label="feed (mm/s)")
    cb.formatter.set_useOffset(False)
    cb.update_ticks()
    if title:
        fig.suptitle(title, fontsize=10)
    return _save_no_tight(fig, path)


def _save_no_tight(fig, path: str | Path) -> Path:
    """Save without tight_layout (it fights a colour bar shared by two axes)."""
    path = Path(path)
    fig.savefig(path, format="png", bbox_inches="tight")
    plt.close(fig)
    return path


def plot_feed_along(cc: FloatArray, link: np.ndarray, feed_mm_s: FloatArray, path: str | Path, *,
                    feed0_mm_s: float | None = None, limiting_axis: np.ndarray | None = None,
                    axis_names: Sequence[str] = _AXIS_NAMES, title: str = "",
                    capped_s: Sequence[float] | None = None, max_points: int = 200_000) -> Path:
    """Feed (eq 2.8) against the distance along the path; links shaded, F0 dashed.

    Parameters
    ----------
    cc : (N, 3) float, mm
    link : (N,) int
    feed_mm_s : (N,) float
        Feed into each point, mm/s.
    path : PNG file to write.
    feed0_mm_s : float, optional
        Programmed feed F0 (drawn as a dashed line).
    limiting_axis : (N-1,) int, optional
        Axis capping each segment's feed (0..4; -1 the programmed feed; -2 a retract):
        the share of cut length each caps goes to the title.
    axis_names : 5 str
        Machine axis names for that share (e.g. X Y Z A C).
    title : str
    capped_s : 5 float, optional
        Time lost to each axis' speed limit (``timing.Timing.capped_s``), also in the title.
    max_points : int
        Points drawn at most (a stride).

    Returns
    -------
    Path
    """
    cc = np.asarray(cc, dtype=float)
    link = np.asarray(link)
    feed = np.asarray(feed_mm_s, dtype=float)
    seg = np.linalg.norm(np.diff(cc, axis=0), axis=1) if len(cc) > 1 else np.zeros(0)
    seg = np.where(link[1:] == 2, 0.0, seg)  # rapids are not part of the fed length
    s = np.concatenate([[0.0], np.cumsum(seg)])
    y = np.where(link == 2, np.nan, feed)  # a gap at each retract
    stride = max(1, int(np.ceil(len(s) / max_points)))
    fig, ax = new_figure(10.0, 4.0)
    ax.plot(s[::stride], y[::stride], lw=0.7, color="tab:blue", label="feed (eq 2.8)")
    i1 = np.flatnonzero(link == 1)
    if len(i1):
        ax.scatter(s[i1], feed[i1], s=6, color="0.35", zorder=3, label="fed link")
    i2 = np.flatnonzero(link[1:] == 2) + 1
    for x in s[i2][:200]:
        ax.axvline(x, color="tab:red", lw=0.5, ls=":")
    if feed0_mm_s is not None:
        ax.axhline(float(feed0_mm_s), color="k", lw=0.8, ls="--", label=f"F0 = {feed0_mm_s:g} mm/s")
    ax.set_xlabel("distance along the path (mm, rapids excluded)")
    ax.set_ylabel("feed (mm/s)")
    ax.set_ylim(bottom=0)
    ax.legend(loc="lower right", fontsize=8)
    head = title or "feed along the path"
    if limiting_axis is not None and len(seg):
        la = np.asarray(limiting_axis)
        w = np.where(la >= -1, seg[: len(la)], 0.0)
        tot = float(w.sum()) or 1.0
        share = [f"{'F0' if a == -1 else axis_names[a]} {100 * float(w[la == a].sum()) / tot:.0f} %"
                 for a in range(-1, 5) if (la == a).any()]
        head += "\nlength capped by: " + ", ".join(share)
    if capped_s is not None:
        lost = [f"{axis_names[a]} {float(v):.2f} s" for a, v in enumerate(capped_s) if v > 0.005]
        head += "; time lost to the caps: " + (", ".join(lost) if lost else "none")
    ax.set_title(head, fontsize=9)
    return save_figure(fig, path)


def plot_compare(rows: Sequence[Mapping], path: str | Path, *, title: str = "") -> Path:
    """Bar chart of machining time per strategy (LinuxCNC 2.9's planner, the model's
    ``time_s``, beside eq 2.9's ``time_eq29_s`` when the rows have it, else the eq 2.8 time
    with accelerations), labelled with the improvement of auto over each row (%); for rows
    of cutters (each with a ``tool``) per cutter, labelled with the time against the first
    cutter's.

    Parameters
    ----------
    rows : compare.json rows (``strategy``, ``time_s``, optional ``time_eq29_s`` or
        ``time_accel_s``, ``improvement_pct``; ``tool`` and ``time_ratio`` for a comparison
        of cutters).
    path : PNG file to write.
    title : str

    Returns
    -------
    Path
    """
    tools = bool(rows) and all(r.get("tool") for r in rows)
    names = [f"{r['tool']}\n{r.get('strategy')}" if tools else str(r.get("strategy"))
             for r in rows]
    t = np.array([np.nan if r.get("time_s") is None else float(r["time_s"]) for r in rows])
    second = "time_eq29_s" if any(r.get("time_eq29_s") is not None for r in rows) else "time_accel_s"
    has_acc = any(r.get(second) is not None for r in rows)
    fig, ax = new_figure(max(6.0, 0.9 * len(rows) + 2.5), 4.5)
    x = np.arange(len(rows))
    wdt = 0.4 if has_acc else 0.6
    colours = ["tab:green" if (i == 0 if tools else n == "auto") else "tab:blue"
               for i, n in enumerate(names)]
    bars = ax.bar(x - (wdt / 2 if has_acc else 0), t, wdt, color=colours,
                  label="LinuxCNC 2.9 planner (model)")
    if has_acc:
        ta = np.array([np.nan if r.get(second) is None else float(r[second]) for r in rows])
        ax.bar(x + wdt / 2, ta, wdt, color="0.6",
               label="eq 2.9" if second == "time_eq29_s" else "eq 2.8 with accelerations")
        ax.legend(fontsize=8)
    for i, (b, r) in enumerate(zip(bars, rows)):
        imp = r.get("improvement_pct")
        if tools:
            if i and r.get("time_ratio") is not None and np.isfinite(b.get_height()):
                ax.annotate(f"{float(r['time_ratio']):.2f} ×",
                            (b.get_x() + b.get_width() / 2, b.get_height()),
                            ha="center", va="bottom", fontsize=8)
        elif imp is not None and r.get("strategy") != "auto" and np.isfinite(b.get_height()):
            ax.annotate(f"{float(imp):+.0f} %", (b.get_x() + b.get_width() / 2, b.get_height()),
                        ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=0 if tools else 30, ha="center" if tools else "right")
    ax.set_xlabel("cutter, strategy" if tools else "strategy")
    ax.set_ylabel("machining time (s)")
    ax.set_title(title or ("machining time per cutter (labels: the time against the first "
                           f"cutter's, {rows[0]['tool']})" if tools else
                           "machining time per strategy (labels: auto's improvement over the row)"),
                 fontsize=9)
    return save_figure(fig, path)


def plot_lead_tilt(cc: FloatArray, link: np.ndarray, lead_deg: FloatArray, tilt_deg: FloatArray,
                   path: str | Path, *, lead_range_deg: tuple[float, float] | None = None,
                   title: str = "", max_points: int = 200_000,
                   max_segments: int = MAX_SEGMENTS) -> Path:
    """The inclination of an inclined cutter along its path: lead and tilt (degrees) against
    the distance along the path (retracts break the lines), and the path seen from above
    coloured by the lead.

    Parameters
    ----------
    cc : (N, 3) float, mm
    link : (N,) int
    lead_deg, tilt_deg : (N,) float
        Lead (in the feed plane, >= 0) and tilt (across it) of the tool axis per point
        (:meth:`ofdpath.plan.products.Program.lead_tilt_deg`), NaN where undefined.
    path : PNG file to write.
    lead_range_deg : (min, max), optional
        The cutter's admissible lead (``--tool-lead``), shaded.
    title : str
    max_points : points drawn at most in the left panel (a stride).
    max_segments : segments drawn at most in the right panel.

    Returns
    -------
    Path
    """
    cc = np.asarray(cc, dtype=float)
    link = np.asarray(link)
    lead = np.asarray(lead_deg, dtype=float)
    tilt = np.asarray(tilt_deg, dtype=float)
    seg = np.linalg.norm(np.diff(cc, axis=0), axis=1) if len(cc) > 1 else np.zeros(0)
    seg = np.where(link[1:] == 2, 0.0, seg)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    gap = link == 2
    fig, ax0 = new_figure(13.0, 4.5)
    ax0.remove()
    ax = fig.add_subplot(1, 2, 1)
    stride = max(1, int(np.ceil(len(s) / max_points)))
    sel = np.unique(np.concatenate([np.arange(0, len(s), stride), np.flatnonzero(gap)]))
    for v, name, colour in ((lead, "lead", "tab:blue"), (tilt, "tilt", "tab:orange")):
        y = np.where(gap, np.nan, v)[sel]
        ax.plot(s[sel], y, lw=0.7, color=colour, label=name)
    if lead_range_deg is not None:
        lo, hi = lead_range_deg
        ax.axhspan(lo, hi, color="tab:blue", alpha=0.08, label=f"--tool-lead {lo:g}:{hi:g}")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("distance along the path (mm, rapids excluded)")
    ax.set_ylabel("degrees")
    ok = np.isfinite(lead)
    if ok.any():
        top = float(np.nanmax(np.abs(np.concatenate([lead[ok], tilt[ok]]))))
        ax.set_ylim(min(-1.0, float(np.nanmin(tilt[ok])) - 1.0), max(top, 1.0) * 1.15 + 1.0)
    ax.legend(loc="upper right", fontsize=8)
    head = "lead and tilt of the tool axis to the surface"
    if ok.any():
        head += (f"\nlead {np.nanmin(lead):.1f}–{np.nanmax(lead):.1f}° (median "
                 f"{np.nanmedian(lead):.1f}°), tilt {np.nanmin(tilt):.1f}–{np.nanmax(tilt):.1f}°")
    ax.set_title(head, fontsize=9)
    ax2 = fig.add_subplot(1, 2, 2)
    pieces, end = _pieces(cc[:, :2], link, max_segments)
    lv = lead[end] if len(end) else np.zeros(0)
    fin = np.isfinite(lv)
    vmin, vmax = (float(lv[fin].min()), float(lv[fin].max())) if fin.any() else (0.0, 1.0)
    if vmax - vmin < 0.1:
        vmin, vmax = vmin - 0.5, vmax + 0.5
    norm = mpl.colors.Normalize(vmin=vmin, vmax=vmax)
    cmap = mpl.colormaps["viridis"]
    ax2.add_collection(LineCollection(pieces[fin], colors=cmap(norm(lv[fin])), linewidths=0.7))
    r = _links(cc[:, :2], link, 2)
    if len(r):
        ax2.add_collection(LineCollection(r, colors="tab:red", linewidths=0.6,
                                          linestyles="dashed"))
    ax2.autoscale_view()
    ax2.set_aspect("equal")
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("y (mm)")
    ax2.set_title("the path from above, coloured by the lead (retracts dashed red)", fontsize=9)
    fig.colorbar(mpl.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax2, shrink=0.8,
                 label="lead (deg)")
    if title:
        fig.suptitle(title, fontsize=10)
    return _save_no_tight(fig, path)
