"""The self-contained ``report.html``: a 3D toolpath viewer, the plots, the tables and every
parameter, in one file that works offline from file:// (plotly.js is embedded, PNGs are
inlined as data URIs; the page loads nothing from the network).

Large inputs are decimated for display only: the mesh by vertex clustering, the path by a
stride that keeps every link and retract exact. The page states both.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from ofdpath._types import FloatArray, IntArray

#: Display limits of the 3D viewer (the files on disk always hold the full data).
MAX_DISPLAY_FACES = 40_000
MAX_DISPLAY_POINTS = 60_000
MAX_AXES = 400
MAX_SCALLOP_SAMPLES = 20_000

#: Order and captions of the sections the figures go to.
SECTIONS = ("Toolpath", "Orientation field and pattern detection", "Cut simulation",
            "Strategies compared", "Surface", "Plots")


def decimate_mesh(V: FloatArray, F: IntArray, max_faces: int = MAX_DISPLAY_FACES
                  ) -> tuple[FloatArray, IntArray, bool]:
    """Vertex-clustering decimation for display (:func:`ofdpath.report.display.reduce_mesh`).

    Vertices are snapped to a cubic grid whose cell is sized from the surface area so that
    about ``max_faces`` triangles survive; each cluster becomes its mean vertex and
    triangles that collapse (or repeat) are dropped.

    Parameters
    ----------
    V : (n, 3) float, mm
    F : (m, 3) int
    max_faces : int
        Faces kept at most.

    Returns
    -------
    V2 : (n2, 3) float
    F2 : (m2, 3) int64, ``m2 <= max_faces``
    decimated : bool
        False when the mesh was small enough and returned as is.
    """
    from ofdpath.report.display import reduce_mesh

    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    if len(F) <= max_faces:
        return V, F, False
    Vd, Fd, _ = reduce_mesh(V, F, max_faces)
    return Vd, Fd, True


def display_indices(link: np.ndarray, max_points: int = MAX_DISPLAY_POINTS) -> tuple[IntArray, int]:
    """Indices of the path points drawn: every ``stride``-th point plus, exactly, both ends
    of every link and retract (so that rapids and links are never smeared by the stride).

    Parameters
    ----------
    link : (N,) int
        Arrival kind per point (0 cut, 1 fed link, 2 retract + rapid + plunge).
    max_points : int
        Target number of points (links may add a few more).

    Returns
    -------
    idx : (k,) int64, increasing
    stride : int
    """
    link = np.asarray(link)
    n = len(link)
    if n == 0:
        return np.zeros(0, np.int64), 1
    stride = max(1, int(np.ceil(n / max_points)))
    keep = np.zeros(n, bool)
    keep[::stride] = True
    keep[-1] = True
    j = np.flatnonzero(link != 0)
    keep[j] = True
    keep[np.maximum(j - 1, 0)] = True
    return np.flatnonzero(keep), stride


def _gapped(P: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Rows of ``P`` with a NaN row inserted before each row where ``start`` is True
    (except the first): a polyline broken into pieces for plotly."""
    k = len(P)
    if k == 0:
        return P
    brk = np.asarray(start, bool).copy()
    brk[0] = False
    nb = int(brk.sum())
    out = np.full((k + nb,) + P.shape[1:], np.nan)
    pos = np.arange(k) + np.cumsum(brk)
    out[pos] = P
    return out


def _pairs(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Segments A[i] -> B[i] as one polyline with NaN separators: (3k, d)."""
    k, d = A.shape
    out = np.full((k, 3, d), np.nan)
    out[:, 0], out[:, 1] = A, B
    return out.reshape(3 * k, d)


class _Arrays:
    """Numeric arrays kept out of the figure dict and spliced into its JSON afterwards, so
    that NaN becomes ``null`` (a plotly gap) without a Python loop over the values."""

    def __init__(self) -> None:
        self.items: dict[str, str] = {}

    def add(self, a: np.ndarray, decimals: int = 3) -> str:
        key = f"@@arr{len(self.items)}@@"
        a = np.asarray(a, dtype=float)
        text = json.dumps(np.round(a, decimals).tolist(), allow_nan=True)
        self.items[key] = text.replace("NaN", "null")
        return key

    def add_int(self, a: np.ndarray) -> str:
        key = f"@@arr{len(self.items)}@@"
        self.items[key] = json.dumps(np.asarray(a, dtype=np.int64).tolist())
        return key

    def splice(self, text: str) -> str:
        for key, val in self.items.items():
            text = text.replace(f'"{key}"', val, 1)
        return text


def path_traces(cc: FloatArray, link: np.ndarray, feed_mm_s: FloatArray, axis: FloatArray, *,
                axis_len_mm: float, arrays: _Arrays | None = None,
                max_points: int = MAX_DISPLAY_POINTS, max_axes: int = MAX_AXES
                ) -> tuple[list[dict], dict]:
    """Plotly traces of a toolpath: cut moves coloured by feed, fed links, rapids, tool axes.

    Parameters
    ----------
    cc : (N, 3) float, mm
    link : (N,) int8
    feed_mm_s : (N,) float
        Feed into each point, mm/s.
    axis : (N, 3) float
        Unit tool axis per point.
    axis_len_mm : float
        Drawn length of a tool axis.

    Returns
    -------
    traces : list of plotly trace dicts (arrays as :class:`_Arrays` keys when given)
    info : dict with ``shown_points``, ``stride``, ``n_points``, ``axes_stride``, ``links``,
        ``retracts``
    """
    cc = np.asarray(cc, dtype=float)
    link = np.asarray(link)
    feed = np.asarray(feed_mm_s, dtype=float)
    axis = np.asarray(axis, dtype=float)
    arr = arrays or _Arrays()
    n = len(cc)
    idx, stride = display_indices(link, max_points)
    # Cutting polyline: broken before every point that is not reached by a cut move.
    starts = link[idx] != 0
    P = _gapped(np.column_stack([cc[idx], feed[idx]]), starts)
    cut = {"type": "scatter3d", "mode": "lines", "name": "cutting moves (colour: feed mm/s)",
           "x": arr.add(P[:, 0]), "y": arr.add(P[:, 1]), "z": arr.add(P[:, 2]),
           "connectgaps": False, "customdata": arr.add(P[:, 3], 1),
           "hovertemplate": "x %{x} y %{y} z %{z} mm<br>feed %{customdata} mm/s<extra></extra>",
           "line": {"color": arr.add(np.nan_to_num(P[:, 3], nan=float(np.nanmin(feed)) if n else 0.0), 2),
                    "colorscale": "Viridis", "width": 4, "showscale": True,
                    "colorbar": {"title": {"text": "feed mm/s"}, "x": 1.0}}}
    traces = [cut]
    i1 = np.flatnonzero(link[1:] == 1) + 1
    if len(i1):
        L = _pairs(cc[i1 - 1], cc[i1])
        traces.append({"type": "scatter3d", "mode": "lines", "name": f"fed links ({len(i1)})",
                       "x": arr.add(L[:, 0]), "y": arr.add(L[:, 1]), "z": arr.add(L[:, 2]),
                       "connectgaps": False, "hoverinfo": "skip",
                       "line": {"color": "#555555", "width": 3}})
    i2 = np.flatnonzero(link[1:] == 2) + 1
    if len(i2):
        # Retract along the tool axis, rapid, plunge along the next axis (schematic height).
        up = 2.5 * axis_len_mm
        R = np.full((len(i2), 5, 3), np.nan)
        R[:, 0], R[:, 1] = cc[i2 - 1], cc[i2 - 1] + up * axis[i2 - 1]
        R[:, 2], R[:, 3] = cc[i2] + up * axis[i2], cc[i2]
        R = R.reshape(-1, 3)
        traces.append({"type": "scatter3d", "mode": "lines",
                       "name": f"retract + rapid + plunge ({len(i2)}; schematic height)",
                       "x": arr.add(R[:, 0]), "y": arr.add(R[:, 1]), "z": arr.add(R[:, 2]),
                       "connectgaps": False, "hoverinfo": "skip",
                       "line": {"color": "#d62728", "width": 3, "dash": "dash"}})
    ai = np.unique(np.linspace(0, n - 1, min(max_axes, n)).astype(np.int64)) if n else np.zeros(0, np.int64)
    a_stride = max(1, int(round(n / max(len(ai), 1))))
    if len(ai):
        A = _pairs(cc[ai], cc[ai] + axis_len_mm * axis[ai])
        traces.append({"type": "scatter3d", "mode": "lines",
                       "name": f"tool axis (every ~{a_stride}th point)",
                       "x": arr.add(A[:, 0]), "y": arr.add(A[:, 1]), "z": arr.add(A[:, 2]),
                       "connectgaps": False, "hoverinfo": "skip",
                       "line": {"color": "#ff7f0e", "width": 2}})
    info = {"n_points": n, "shown_points": int(len(idx)), "stride": stride,
            "axes_stride": a_stride, "links": int(len(i1)), "retracts": int(len(i2))}
    return traces, info


#: PNGs larger than this are embedded as a 256-colour copy (the file beside the page stays).
EMBED_QUANTIZE_BYTES = 150_000


def embedded_png(path: str | Path) -> bytes:
    """PNG bytes to inline: the file itself, or for a large one a 256-colour copy (often a
    third of the size; plots have few colours). Falls back to the file without Pillow."""
    raw = Path(path).read_bytes()
    if len(raw) <= EMBED_QUANTIZE_BYTES:
        return raw
    try:
        import io

        from PIL import Image
    except ImportError:
        return raw
    with Image.open(io.BytesIO(raw)) as im:
        q = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MAXCOVERAGE,
                                       dither=Image.Dither.NONE)
        buf = io.BytesIO()
        # optimize=True searched the encoder settings: half the time of the copy (~0.1 s a
        # plot) for files ~3 % smaller.
        q.save(buf, format="PNG")
    out = buf.getvalue()
    return out if len(out) < len(raw) else raw


def scallop_traces(verify, *, arrays: _Arrays | None = None, max_samples: int = MAX_SCALLOP_SAMPLES,
                   gouge_tol_mm: float = 0.01) -> tuple[list[dict], dict]:
    """Plotly traces of a verification's samples: residual height (hidden until switched on
    in the legend) and gouges (red, shown).

    Parameters
    ----------
    verify : VerifyResult-like with ``points (n, 3)``, ``residual (n,)`` mm (+inf uncut),
        ``reachable (n,)``, ``counted (n,)`` and ``scallop_mm``.
    max_samples : residual samples drawn at most (an even subsample).

    Returns
    -------
    traces, info (``shown``, ``samples``, ``gouges``)
    """
    arr = arrays or _Arrays()
    P = np.asarray(getattr(verify, "points", np.zeros((0, 3))), dtype=float)
    if not len(P):
        return [], {"shown": 0, "samples": 0, "gouges": 0}
    res = np.asarray(verify.residual, dtype=float)
    counted = np.asarray(getattr(verify, "counted", np.ones(len(P), bool)), bool)
    reach = np.asarray(getattr(verify, "reachable", np.ones(len(P), bool)), bool)
    h = float(getattr(verify, "scallop_mm", 0.0) or 0.1)
    ok = np.flatnonzero(counted & reach & np.isfinite(res))
    sel = ok[np.unique(np.linspace(0, len(ok) - 1, min(max_samples, len(ok))).astype(np.int64))] \
        if len(ok) else ok
    traces = [{"type": "scatter3d", "mode": "markers", "visible": "legendonly",
               "name": f"residual height (scallop map, {len(sel):,} samples)",
               "x": arr.add(P[sel, 0]), "y": arr.add(P[sel, 1]), "z": arr.add(P[sel, 2]),
               "customdata": arr.add(res[sel], 4),
               "hovertemplate": "residual %{customdata} mm<extra></extra>",
               "marker": {"size": 2, "color": arr.add(np.clip(res[sel], 0.0, 2 * h), 4),
                          "colorscale": "Viridis", "cmin": 0.0, "cmax": 2 * h, "showscale": True,
                          "colorbar": {"title": {"text": "residual mm"}, "x": 1.1}}}]
    g = np.flatnonzero(counted & np.isfinite(res) & (res < -gouge_tol_mm))
    if len(g):
        g = g[: max_samples]
        traces.append({"type": "scatter3d", "mode": "markers",
                       "name": f"gouge > {gouge_tol_mm:g} mm ({len(g)} samples)",
                       "x": arr.add(P[g, 0]), "y": arr.add(P[g, 1]), "z": arr.add(P[g, 2]),
                       "hovertemplate": "gouge %{text} mm<extra></extra>",
                       "text": [f"{-v:.4f}" for v in res[g]],
                       "marker": {"size": 3, "color": "#e00000", "symbol": "x"}})
    return traces, {"shown": int(len(sel)), "samples": int(len(P)), "gouges": int(len(g))}


#: The quality bars of SPEC §5 the verify table is checked against.
QUALITY_BARS = {"scallop_ok_fraction": (">=", 0.995), "max_gouge_mm": ("<=", 0.01),
                "rapid_contacts": ("<=", 0), "a_limit_violations": ("<=", 0)}


def _verify_rows(ver: Mapping) -> list[dict]:
    rows = []
    for k, v in ver.items():
        bar = QUALITY_BARS.get(k)
        check = None
        if bar is not None and isinstance(v, (int, float)):
            op, lim = bar
            good = v >= lim if op == ">=" else v <= lim
            check = f"{'pass' if good else 'FAIL'} ({op} {lim:g})"
        rows.append({"quantity": k, "value": v, "quality bar": check})
    return rows


def _img_tag(path: Path, caption: str) -> str:
    data = base64.b64encode(embedded_png(path)).decode()
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return str(v)


def table(rows: Sequence[Mapping], cols: Sequence[str], table_id: str = "",
          headers: Sequence[str] | None = None, none: str = "") -> str:
    """An HTML table of ``rows`` (dicts) with the columns ``cols``; missing or None cells
    show ``none``."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in (headers or cols))
    body = []
    for r in rows:
        cells = "".join(f"<td>{html.escape(none if r.get(c) is None else _fmt(r.get(c)))}</td>"
                        for c in cols)
        body.append(f"<tr>{cells}</tr>")
    tid = f' id="{table_id}"' if table_id else ""
    return f"<table{tid}><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def flatten_params(d: Mapping, prefix: str = "") -> list[dict]:
    """``{"a": {"b": 1}}`` -> ``[{"parameter": "a.b", "value": 1}]`` (lists stay whole)."""
    rows: list[dict] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            rows += flatten_params(v, key + ".")
        else:
            rows.append({"parameter": key, "value": v})
    return rows


COMPARE_COLUMNS = ("tool", "strategy", "axis_mode", "n_cc", "length_mm", "time_s", "time_eq29_s",
                   "time_ratio", "max_scallop_mm", "scallop_ok_fraction", "max_gouge_mm",
                   "lead_min_deg", "lead_median_deg", "lead_max_deg", "improvement_pct")
#: The columns of :data:`COMPARE_COLUMNS` only a comparison of cutters has (rows with ``tool``).
TOOL_COLUMNS = ("tool", "axis_mode", "time_ratio", "lead_min_deg", "lead_median_deg",
                "lead_max_deg")


def _stats_text(st: Mapping | None) -> str | None:
    """``{"min", "median", "max"}`` as ``"min / median / max"`` (None without them)."""
    if not st or st.get("min") is None:
        return None
    return f"{st['min']:g} / {st['median']:g} / {st['max']:g}"


def _summary_rows(summary: Mapping) -> list[dict]:
    tp = summary.get("toolpath") or {}
    ax = summary.get("tool_axis") or {}
    pat = summary.get("pattern") or {}
    mesh = summary.get("mesh") or {}
    rows = [("mesh", mesh.get("path")),
            ("vertices / faces", f"{mesh.get('vertices')} / {mesh.get('faces')}" if mesh else None),
            ("bounding box mm", mesh.get("bbox_mm")),
            ("machine", summary.get("machine")),
            ("pattern", pat.get("name")), ("pattern alpha deg", pat.get("alpha_deg")),
            ("strategy", summary.get("strategy")),
            ("strategy angle deg", summary.get("strategy_angle_deg")),
            ("CC points", tp.get("n_cc")), ("tracks", tp.get("n_tracks")),
            ("retracts", tp.get("retracts")), ("path length mm", tp.get("length_mm")),
            ("machining time s (LinuxCNC 2.9 planner, our model of it)", tp.get("time_s")),
            ("machining time s (eq 2.9)", tp.get("time_eq29_s")),
            ("machining time s (with accelerations)", tp.get("time_accel_s")),
            ("cut / link / rapid time s",
             "{} / {} / {}".format(tp.get("cut_time_s"), tp.get("link_time_s"), tp.get("rapid_time_s"))
             if "cut_time_s" in tp else None),
            ("mean feed mm/s", tp.get("feed_mean_mm_s")),
            ("lead deg min / median / max (inclined cutter)", _stats_text(ax.get("lead_deg"))),
            ("tilt deg min / median / max (inclined cutter)", _stats_text(ax.get("tilt_deg"))),
            ("lower bound of the cutting time s (floor / time)",
             f"{tp['time_floor_s']} ({tp.get('floor_ratio')})" if tp.get("time_floor_s") else None)]
    return [{"item": k, "value": v} for k, v in rows if v is not None]


def _figures_by_section(figures: Iterable[tuple[str, str, Path | str]]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for section, caption, p in figures:
        if p and Path(p).exists():
            out.setdefault(section, []).append(_img_tag(Path(p), caption))
    return out


def build_report(summary: Mapping, *, V: FloatArray | None = None, F: IntArray | None = None,
                 cc: FloatArray | None = None, link: np.ndarray | None = None,
                 feed_mm_s: FloatArray | None = None, axis: FloatArray | None = None,
                 images: Mapping[str, Path | str] | None = None,
                 figures: Sequence[tuple[str, str, Path | str]] = (),
                 compare: Sequence[Mapping] | None = None, verify=None,
                 title: str = "ofdpath report",
                 warnings: Sequence[str] = (),
                 max_faces: int = MAX_DISPLAY_FACES, max_points: int = MAX_DISPLAY_POINTS) -> str:
    """HTML text of the report (one self-contained page).

    Parameters
    ----------
    summary : the plan.json dictionary (keys used when present: mesh, machine, pattern,
        strategy, toolpath, verify, params, timings_s, notes).
    V, F : (n, 3) float, (m, 3) int, optional
        Design surface, part coordinates, mm.
    cc, axis : (N, 3) float, optional
        CC points (mm) and unit tool axes.
    link : (N,) int8
        Arrival kind per point (0 cut, 1 fed link, 2 retract/rapid/plunge).
    feed_mm_s : (N,) float
        Feed into each point, mm/s (colours the path).
    images : caption -> PNG path, embedded in a "Plots" section.
    figures : (section, caption, PNG path) triples; sections as :data:`SECTIONS`.
    compare : rows of compare.json: a table and a bar chart.
    verify : VerifyResult, optional
        Its samples go into the 3D view (residual heights, gouges).
    title : page title.
    warnings : lines shown prominently at the top (e.g. a plot that failed).
    max_faces, max_points : display limits (decimation).

    Returns
    -------
    str
    """
    import plotly.offline as po

    from ofdpath import __version__

    arrays = _Arrays()
    notes: list[str] = []
    traces: list[dict] = []
    ext = 1.0
    if V is not None and F is not None and len(F):
        V = np.asarray(V, dtype=float)
        Vd, Fd, mesh_dec = decimate_mesh(V, np.asarray(F, np.int64), max_faces)
        ext = float(np.ptp(V, axis=0).max()) or 1.0
        traces.append({"type": "mesh3d", "name": "design surface", "showlegend": True,
                       "x": arrays.add(Vd[:, 0]), "y": arrays.add(Vd[:, 1]), "z": arrays.add(Vd[:, 2]),
                       "i": arrays.add_int(Fd[:, 0]), "j": arrays.add_int(Fd[:, 1]),
                       "k": arrays.add_int(Fd[:, 2]), "hoverinfo": "skip",
                       "color": "#b8c0cc", "opacity": 0.9, "flatshading": False,
                       "lighting": {"ambient": 0.55, "diffuse": 0.7, "specular": 0.15}})
        if mesh_dec:
            notes.append(f"Display only: the surface is drawn decimated (vertex clustering) to "
                         f"{len(Fd):,} of {len(F):,} triangles; surface.stl holds the full mesh.")
    path_info = None
    if cc is not None and len(cc):
        cc = np.asarray(cc, dtype=float)
        if V is None:
            ext = float(np.ptp(cc, axis=0).max()) or 1.0
        n = len(cc)
        link_a = np.zeros(n, np.int8) if link is None else np.asarray(link)
        feed_a = np.zeros(n) if feed_mm_s is None else np.asarray(feed_mm_s, dtype=float)
        axis_a = np.tile([0.0, 0.0, 1.0], (n, 1)) if axis is None else np.asarray(axis, dtype=float)
        ptr, path_info = path_traces(cc, link_a, feed_a, axis_a, axis_len_mm=0.06 * ext,
                                     arrays=arrays, max_points=max_points)
        traces += ptr
        if path_info["stride"] > 1:
            notes.append(f"Display only: the toolpath is drawn at every {path_info['stride']}th of "
                         f"{n:,} CC points ({path_info['shown_points']:,} drawn; every link and "
                         f"retract is kept exact); toolpath.nc and cc.csv hold every point.")
        notes.append(f"Tool axes are drawn at about every {path_info['axes_stride']}th point; "
                     "retract, rapid and plunge moves are drawn schematically (dashed red: up "
                     "the tool axis, across, down the next axis), not at the program's safe height.")
    if verify is not None and traces:
        vtr, vinfo = scallop_traces(verify, arrays=arrays)
        traces += vtr
        if vinfo["shown"]:
            notes.append(f"The scallop map (residual height of {vinfo['shown']:,} of "
                         f"{vinfo['samples']:,} simulated samples) can be switched on in the "
                         "legend of the 3D view" + (f"; {vinfo['gouges']} gouging samples are "
                                                     "marked red." if vinfo["gouges"] else "."))
    layout = {"scene": {"aspectmode": "data", "xaxis": {"title": {"text": "X mm"}},
                        "yaxis": {"title": {"text": "Y mm"}}, "zaxis": {"title": {"text": "Z mm"}},
                        "camera": {"eye": {"x": 1.2, "y": -1.5, "z": 1.1}}},
              "margin": {"l": 0, "r": 0, "t": 10, "b": 0}, "height": 700,
              "legend": {"x": 0, "y": 1, "bgcolor": "rgba(255,255,255,0.7)"},
              "paper_bgcolor": "#ffffff"}

    s = summary
    parts = [f"<h1>{html.escape(title)}</h1>",
             f'<p class="meta">ofdpath {html.escape(__version__)} · units mm, s, degrees · '
             "this page works offline (everything is embedded; large plots are embedded as "
             "256-colour copies of the PNG files beside it)</p>"]
    for w in warnings:
        parts.append(f'<p class="warn">{html.escape(w)}</p>')
    rows = _summary_rows(s)
    if rows:
        parts.append("<h2>Summary</h2>" + table(rows, ["item", "value"], "summary"))
    for note in s.get("notes") or []:
        parts.append(f'<p class="note">{html.escape(str(note))}</p>')
    by_section = _figures_by_section(figures)
    if images:
        by_section.setdefault("Plots", []).extend(
            _img_tag(Path(p), cap) for cap, p in images.items() if p and Path(p).exists())
    if traces:
        parts.append('<h2>3D view</h2><div id="viewer" class="plot"></div>')
        parts.append('<div id="decimation">' + "".join(
            f'<p class="note">{html.escape(t)}</p>' for t in notes) + "</div>")
    if by_section.get("Toolpath"):
        parts.append("<h2>Toolpath</h2>" + "".join(by_section.pop("Toolpath")))
    if by_section.get("Orientation field and pattern detection") or s.get("pattern"):
        pat = s.get("pattern") or {}
        parts.append("<h2>Orientation field and pattern detection</h2>")
        if pat.get("distances"):
            drow = {"pattern": pat.get("name"), "alpha_deg": pat.get("alpha_deg"),
                    "beta_deg": pat.get("beta_deg"),
                    **{f"d({k})": v for k, v in pat["distances"].items()}}
            parts.append(table([drow], list(drow.keys()), "pattern"))
        parts += by_section.pop("Orientation field and pattern detection", [])
    ver = s.get("verify")
    if ver or by_section.get("Cut simulation"):
        parts.append("<h2>Cut simulation</h2>")
        if ver:
            parts.append(table(_verify_rows(ver), ["quantity", "value", "quality bar"], "verify"))
        parts += by_section.pop("Cut simulation", [])
    compare_js = ""
    if compare:
        tools = all(r.get("tool") for r in compare)
        cols = [c for c in COMPARE_COLUMNS if any(c in r for r in compare)
                and (tools or c not in TOOL_COLUMNS)]
        cols += sorted({k for r in compare for k in r} - set(cols))
        parts.append(f"<h2>{'Cutters' if tools else 'Strategies'} compared</h2>"
                     + table(list(compare), cols, "compare"))
        parts.append('<div id="compare-chart" class="plot2d"></div>')
        parts += by_section.pop("Strategies compared", [])
        names = [f"{r['tool']} ({r.get('strategy')})" if tools else str(r.get("strategy"))
                 for r in compare]
        bars = [{"type": "bar", "name": "time s (LinuxCNC 2.9 planner, model)", "x": names,
                 "y": [r.get("time_s") for r in compare]}]
        if any("time_eq29_s" in r for r in compare):
            bars.append({"type": "bar", "name": "time s (eq 2.9)", "x": names,
                         "y": [r.get("time_eq29_s") for r in compare]})
        clay = {"barmode": "group", "height": 380, "margin": {"t": 30},
                "yaxis": {"title": {"text": "machining time (s)"}},
                "xaxis": {"title": {"text": "cutter (strategy)" if tools else "strategy"}}}
        compare_js = ("Plotly.newPlot('compare-chart'," + _js(bars) + "," + _js(clay) +
                      ",{displaylogo:false}).catch(function(e){console.error(e);});")
    for sec in SECTIONS:
        if by_section.get(sec):
            parts.append(f"<h2>{html.escape(sec)}</h2>" + "".join(by_section.pop(sec)))
    for sec, imgs in by_section.items():
        parts.append(f"<h2>{html.escape(sec)}</h2>" + "".join(imgs))
    cands = s.get("candidates") or []
    if cands:
        cols = list(dict.fromkeys(k for r in cands for k in r))
        parts.append("<h2>Candidates considered</h2><p class=\"note\">Toolpaths planned for the "
                     "detected pattern; the chosen one is the program.</p>"
                     + table(cands, cols, "candidates"))
    if s.get("regions"):
        regs = list(s["regions"])
        parts.append("<h2>Regions</h2>" + table(regs, list(dict.fromkeys(k for r in regs for k in r)),
                                                 "regions"))
    details = {k: s[k] for k in ("flatten", "feed_directions", "tool_axis") if s.get(k)}
    if (s.get("mesh") or {}).get("intake"):
        details["intake"] = s["mesh"]["intake"]
    if details:
        parts.append("<h2>Stage details</h2>" + table(flatten_params(details), ["parameter", "value"],
                                                      "details", none="null"))
    params = s.get("params")
    if params:
        prm = flatten_params(params)
        parts.append("<h2>Parameters</h2><p class=\"note\">The fully resolved configuration of this "
                     "run (plan.json \"params\"): rerun with the same values to repeat it.</p>"
                     + table(prm, ["parameter", "value"], "params", none="null"))
    timings = s.get("timings_s")
    if timings:
        trows = [{"stage": k, "s": v} for k, v in timings.items()]
        trows.append({"stage": "total", "s": round(float(sum(timings.values())), 3)})
        parts.append("<h2>Stage timings</h2><p class=\"note\">Seconds spent in each stage, summed "
                     "over the planner's worker processes (which run side by side): the total can "
                     "exceed the wall time.</p>" + table(trows, ["stage", "s"], "timings"))

    body = _with_nav("\n".join(parts))
    script = ""
    if traces:
        fig = arrays.splice(_js({"data": traces, "layout": layout}))
        script = ("var fig=" + fig + ";Plotly.newPlot('viewer',fig.data,fig.layout,"
                  "{responsive:true,displaylogo:false}).then(function(){"
                  "document.body.setAttribute('data-viewer','ready');})"
                  ".catch(function(e){console.error(e);});")
    script = ("<script>(function(){" + script + compare_js +
              "document.body.setAttribute('data-loaded','yes');})();</script>")
    style = ("body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1250px;color:#222}"
             "h2{border-bottom:1px solid #ccc;margin-top:1.6em}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;"
             "padding:3px 8px;font-size:13px;text-align:left}th{background:#eee}"
             "figure{display:inline-block;margin:0.5em;vertical-align:top}"
             "img{max-width:600px}figcaption{font-size:13px;color:#444}"
             ".note{color:#555;font-style:italic;margin:0.3em 0}"
             ".warn{color:#a00;font-weight:bold}.meta{color:#666;font-size:13px}"
             "nav{font-size:14px;margin:0.5em 0 1em}nav a{color:#1f5fa8;text-decoration:none}"
             ".plot{width:100%;height:700px}.plot2d{width:100%;max-width:900px;height:380px}")
    return ("<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>" +
            html.escape(title) + "</title><style>" + style + "</style><script>" +
            po.get_plotlyjs() + "</script></head><body>" + body + script +
            "</body></html>")


def _with_nav(body: str) -> str:
    """Give every <h2> an id and put a table of contents (in-page links) after the <h1>."""
    import re

    heads: list[tuple[str, str]] = []

    def tag(m: "re.Match[str]") -> str:
        text = m.group(1)
        slug = re.sub(r"[^a-z0-9]+", "-", html.unescape(text).lower()).strip("-") or "s"
        if any(slug == h for h, _ in heads):
            slug += f"-{len(heads)}"
        heads.append((slug, text))
        return f'<h2 id="{slug}">{text}</h2>'

    body = re.sub(r"<h2>(.*?)</h2>", tag, body)
    nav = '<nav id="toc">' + " · ".join(f'<a href="#{s}">{t}</a>' for s, t in heads) + "</nav>"
    return body.replace("</h1>", "</h1>" + nav, 1) if heads else body


def _js(obj) -> str:
    """JSON for embedding in a <script> element (no ``</`` that could close it)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=True, default=_default).replace("</", "<\\/")


def _default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_report(path: str | Path, summary: Mapping, **kw) -> Path:
    """Write :func:`build_report` to ``path`` (UTF-8) and return it."""
    path = Path(path)
    path.write_text(build_report(summary, **kw), encoding="utf-8")
    return path
