"""The self-contained ``report.html``: a 3D toolpath viewer, the plots, the tables and every
parameter, in one file that works offline from file:// (plotly.js is embedded).

Large inputs are decimated for display only: the mesh by vertex clustering, the path by a
stride. The page states both.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import numpy as np

MAX_DISPLAY_FACES = 40_000
MAX_DISPLAY_POINTS = 60_000
MAX_AXES = 400


def decimate_mesh(V: np.ndarray, F: np.ndarray, max_faces: int = MAX_DISPLAY_FACES):
    """Vertex-clustering decimation for display: ``(V', F', decimated: bool)``."""
    if len(F) <= max_faces:
        return V, F, False
    ext = np.ptp(V, axis=0).max()
    cells = np.sqrt(max_faces / 2.0)
    for _ in range(8):
        h = ext / cells
        key = np.floor((V - V.min(0)) / h).astype(np.int64)
        _, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.ravel()
        Fc = inv[F]
        good = (Fc[:, 0] != Fc[:, 1]) & (Fc[:, 1] != Fc[:, 2]) & (Fc[:, 0] != Fc[:, 2])
        Fc = np.unique(np.sort(Fc[good], axis=1), axis=0, return_index=True)[1]
        Fkeep = inv[F][good][Fc]
        if len(Fkeep) <= max_faces:
            break
        cells /= 1.3
    nv = inv.max() + 1
    Vc = np.zeros((nv, 3))
    np.add.at(Vc, inv, V)
    Vc /= np.bincount(inv, minlength=nv)[:, None]
    return Vc, Fkeep, True


def _img_tag(path: Path, caption: str) -> str:
    data = base64.b64encode(Path(path).read_bytes()).decode()
    return (f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


def _table(rows: list[dict], cols: list[str], table_id: str = "") -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = []
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c)
            if isinstance(v, float):
                v = f"{v:.4g}"
            cells.append(f"<td>{html.escape('' if v is None else str(v))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    tid = f' id="{table_id}"' if table_id else ""
    return f"<table{tid}><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _kv_table(d: dict, prefix: str = "") -> list[dict]:
    rows = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            rows += _kv_table(v, key + ".")
        else:
            rows.append({"parameter": key, "value": json.dumps(v) if isinstance(v, (list, bool)) or v is None else v})
    return rows


def _path_traces(cc, link, feed, axis, stride: int, axis_len: float):
    idx = np.arange(0, len(cc), stride)
    if idx[-1] != len(cc) - 1:
        idx = np.append(idx, len(cc) - 1)
    # Break the cutting line before every retract so rapids are drawn apart.
    brk = np.zeros(len(cc), bool)
    brk[link == 2] = True
    brk_sel = np.maximum.reduceat(brk.astype(int), idx) > 0 if len(idx) else brk
    xs, ys, zs, cs = [], [], [], []
    rx, ry, rz = [], [], []
    prev = None
    for j, i in enumerate(idx):
        if brk_sel[j] and prev is not None:
            xs.append(None); ys.append(None); zs.append(None); cs.append(None)
            rx += [float(cc[prev, 0]), float(cc[i, 0]), None]
            ry += [float(cc[prev, 1]), float(cc[i, 1]), None]
            rz += [float(cc[prev, 2]), float(cc[i, 2]), None]
        xs.append(round(float(cc[i, 0]), 3)); ys.append(round(float(cc[i, 1]), 3))
        zs.append(round(float(cc[i, 2]), 3)); cs.append(round(float(feed[i]), 2))
        prev = i
    cut = {"type": "scatter3d", "mode": "lines", "name": "toolpath (colour: feed mm/s)",
           "x": xs, "y": ys, "z": zs,
           "line": {"color": [c if c is not None else 0 for c in cs], "colorscale": "Viridis",
                    "width": 4, "showscale": True, "colorbar": {"title": {"text": "feed mm/s"}}}}
    rapid = {"type": "scatter3d", "mode": "lines", "name": "retract + rapid (straight, not to scale)",
             "x": rx, "y": ry, "z": rz, "line": {"color": "#d62728", "width": 2, "dash": "dash"}}
    ai = np.linspace(0, len(cc) - 1, min(MAX_AXES, len(cc))).astype(int)
    ax, ay, az = [], [], []
    for i in ai:
        p, q = cc[i], cc[i] + axis_len * axis[i]
        ax += [round(float(p[0]), 3), round(float(q[0]), 3), None]
        ay += [round(float(p[1]), 3), round(float(q[1]), 3), None]
        az += [round(float(p[2]), 3), round(float(q[2]), 3), None]
    axes = {"type": "scatter3d", "mode": "lines", "name": f"tool axis (every {max(1, len(cc) // len(ai))}th point)",
            "x": ax, "y": ay, "z": az, "line": {"color": "#ff7f0e", "width": 2}, "visible": "legendonly"}
    return [cut, rapid, axes]


def build_report(summary: dict, *, V: np.ndarray, F: np.ndarray, cc: np.ndarray, link: np.ndarray,
                 feed_mm_s: np.ndarray, axis: np.ndarray, images: dict[str, Path] | None = None,
                 compare: list[dict] | None = None, title: str = "ofdpath report") -> str:
    """HTML text of the report.

    Parameters
    ----------
    summary : the plan.json dictionary (or a compare summary).
    V, F : design surface (part coordinates, mm).
    cc, axis : (N, 3) CC points and tool axes; link : (N,) int8; feed_mm_s : (N,) feed into
        each point.
    images : caption -> PNG path, embedded in the page.
    compare : rows of compare.json, shown as a table.
    """
    import plotly.offline as po

    Vd, Fd, mesh_dec = decimate_mesh(np.asarray(V, float), np.asarray(F, np.int64))
    n = len(cc)
    stride = max(1, int(np.ceil(n / MAX_DISPLAY_POINTS)))
    ext = float(np.ptp(V, axis=0).max()) if len(V) else 1.0
    surface = {"type": "mesh3d", "name": "design surface",
               "x": np.round(Vd[:, 0], 3).tolist(), "y": np.round(Vd[:, 1], 3).tolist(),
               "z": np.round(Vd[:, 2], 3).tolist(),
               "i": Fd[:, 0].tolist(), "j": Fd[:, 1].tolist(), "k": Fd[:, 2].tolist(),
               "color": "#b0b8c8", "opacity": 0.85, "flatshading": False, "showlegend": True,
               "lighting": {"ambient": 0.5, "diffuse": 0.7, "specular": 0.2}}
    traces = [surface]
    if n:
        traces += _path_traces(np.asarray(cc, float), np.asarray(link), np.asarray(feed_mm_s, float),
                               np.asarray(axis, float), stride, 0.08 * ext)
    layout = {"scene": {"aspectmode": "data", "xaxis": {"title": {"text": "X mm"}},
                        "yaxis": {"title": {"text": "Y mm"}}, "zaxis": {"title": {"text": "Z mm"}}},
              "margin": {"l": 0, "r": 0, "t": 30, "b": 0}, "height": 720,
              "legend": {"x": 0, "y": 1}}
    notes = []
    if mesh_dec:
        notes.append(f"The surface is shown decimated to {len(Fd)} of {len(F)} triangles (display only).")
    if stride > 1:
        notes.append(f"The toolpath is shown at every {stride}th of {n} CC points (display only).")

    parts = [f"<h1>{html.escape(title)}</h1>"]
    tp = summary.get("toolpath", {})
    pat = summary.get("pattern", {})
    if tp:
        parts.append("<h2>Summary</h2>" + _table([{
            "pattern": pat.get("name"), "strategy": summary.get("strategy"),
            "angle deg": summary.get("strategy_angle_deg"), "CC points": tp.get("n_cc"),
            "tracks": tp.get("n_tracks"), "length mm": tp.get("length_mm"),
            "time s (eq 2.8)": tp.get("time_s"), "time s (accel)": tp.get("time_accel_s"),
            "mean feed mm/s": tp.get("feed_mean_mm_s")}],
            ["pattern", "strategy", "angle deg", "CC points", "tracks", "length mm",
             "time s (eq 2.8)", "time s (accel)", "mean feed mm/s"], "summary"))
    ver = summary.get("verify")
    if ver:
        parts.append("<h2>Cut simulation</h2>" + _table([ver], list(ver.keys()), "verify"))
    parts.append('<h2>3D view</h2><div id="viewer" style="width:100%;height:720px"></div>')
    parts += [f'<p class="note">{html.escape(t)}</p>' for t in notes]
    if compare:
        cols = ["strategy", "n_cc", "length_mm", "time_s", "time_accel_s", "max_scallop_mm",
                "scallop_ok_fraction", "max_gouge_mm", "improvement_pct"]
        cols = [c for c in cols if any(c in r for r in compare)]
        parts.append("<h2>Strategies compared</h2>" + _table(compare, cols, "compare"))
    for cap, p in (images or {}).items():
        if p and Path(p).exists():
            parts.append(_img_tag(Path(p), cap))
    params = summary.get("params")
    if params:
        parts.append("<h2>Parameters</h2>" + _table(_kv_table(params), ["parameter", "value"], "params"))
    timings = summary.get("timings_s")
    if timings:
        parts.append("<h2>Stage timings</h2>" + _table(
            [{"stage": k, "s": v} for k, v in timings.items()], ["stage", "s"], "timings"))

    fig_json = json.dumps({"data": traces, "layout": layout}, separators=(",", ":"))
    script = (
        "<script>(function(){var fig=" + fig_json + ";"
        "Plotly.newPlot('viewer',fig.data,fig.layout,{responsive:true,displaylogo:false})"
        ".then(function(){document.body.setAttribute('data-viewer','ready');});})();</script>"
    )
    style = ("body{font-family:system-ui,sans-serif;margin:1.5em;max-width:1200px}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #ccc;padding:3px 8px;"
             "font-size:13px;text-align:right}th{background:#eee}figure{display:inline-block;margin:0.5em}"
             "img{max-width:560px}.note{color:#555;font-style:italic}")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>" + html.escape(title) +
            "</title><style>" + style + "</style><script>" + po.get_plotlyjs() + "</script></head><body>" +
            "\n".join(parts) + script + "</body></html>")


def write_report(path: Path, summary: dict, **kw) -> Path:
    """Write :func:`build_report` to ``path``."""
    path = Path(path)
    path.write_text(build_report(summary, **kw), encoding="utf-8")
    return path
