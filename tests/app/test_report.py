"""report.html, the path plots, write_report_files and the progress display."""

from __future__ import annotations

import io
import json
import re
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ofdpath.report import html as rh
from ofdpath.surface.builtin import grid_faces


def sheet(n: int = 40, size: float = 50.0):
    x, y = np.meshgrid(np.linspace(-size, size, n), np.linspace(-size, size, n))
    z = 3 * np.sin(x / 10) * np.cos(y / 13)
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()]), grid_faces(n, n)


def zigzag(n_tracks: int = 10, per_track: int = 100, retract_every: int = 4):
    t = np.linspace(-45, 45, per_track)
    pts, link = [], []
    for k, yy in enumerate(np.linspace(-40, 40, n_tracks)):
        xs = t if k % 2 == 0 else t[::-1]
        pts.append(np.column_stack([xs, np.full_like(xs, yy), 3 * np.sin(xs / 10) * np.cos(yy / 13)]))
        first = 2 if k % retract_every == 0 else 1
        link.append(np.r_[first, np.zeros(per_track - 1)])
    cc = np.vstack(pts)
    return cc, np.concatenate(link).astype(np.int8)


class Tags(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.scripts: list[dict] = []
        self.srcs: list[str] = []
        self.links: list[dict] = []
        self.tables: dict[str, list[list[str]]] = {}
        self._table: str | None = None
        self._row: list[str] | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "script":
            self.scripts.append(a)
        if "src" in a:
            self.srcs.append(a["src"])
        if "href" in a:
            self.links.append(a)
        if tag == "table":
            self._table = a.get("id", "")
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.tables[self._table].append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def parse(text: str) -> Tags:
    t = Tags()
    t.feed(text)
    return t


COMPARE = [{"strategy": s, "n_cc": 100 * (i + 1), "length_mm": 10.0 * (i + 1), "time_s": 50.0 + 10 * i,
            "max_scallop_mm": 0.1, "scallop_ok_fraction": 0.998, "max_gouge_mm": 0.0,
            "improvement_pct": 100 * 10 * i / (50 + 10 * i)}
           for i, s in enumerate(["auto", "iso-u", "iso-v", "iso-planar", "zigzag"])]

SUMMARY = {"version": 1, "mesh": {"path": "part.stl", "vertices": 1600, "faces": 3042, "bbox_mm": [100, 100, 6]},
           "machine": "haas-vf2tr", "pattern": {"name": "shear", "alpha_deg": 12.5,
                                                "distances": {"curl": 1.0, "star": 1.1, "spiral": 0.9, "shear": 0.02}},
           "strategy": "zigzag", "toolpath": {"n_cc": 1000, "n_tracks": 10, "length_mm": 900.0, "time_s": 30.0,
                                            "time_floor_s": 24.0, "floor_ratio": 0.8},
           "verify": {"max_scallop_mm": 0.098, "scallop_ok_fraction": 0.999, "samples": 1000},
           "params": {"tool": {"radius_mm": 2.0, "scallop_mm": 0.1, "feed_mm_s": 35.0},
                      "strategy": "auto", "angle_deg": None, "intake": {"units": "mm"}},
           "timings_s": {"curvature": 0.12, "tracks": 0.5},
           "candidates": [{"strategy": "zigzag", "angle_deg": 30.0, "time_s": 10.0, "chosen": True},
                          {"strategy": "zigzag", "angle_deg": -60.0, "time_s": 12.0, "chosen": False}],
           "flatten": {"method": "harmonic", "flipped": 0},
           "tool_axis": {"mode": "normal", "unreachable_points": 0}}


@pytest.fixture(scope="module")
def page():
    V, F = sheet()
    cc, link = zigzag()
    feed = 20 + 10 * np.abs(np.sin(cc[:, 0] / 7))
    axis = np.tile([0.0, 0.0, 1.0], (len(cc), 1))
    text = rh.build_report(SUMMARY, V=V, F=F, cc=cc, link=link, feed_mm_s=feed, axis=axis,
                           compare=COMPARE, title="t <x>")
    return text, parse(text)


def test_self_contained(page):
    text, tags = page
    # The plotly bundle is inlined, and nothing is fetched: no src/href to a network address.
    assert "plotly.js v" in text[:200_000] or "Plotly" in text
    assert all("src" not in s for s in tags.scripts), tags.scripts
    assert not [s for s in tags.srcs if not s.startswith("data:")]
    assert not [a for a in tags.links if re.match(r"(https?:)?//", a.get("href", ""))]
    assert not re.search(r"<link[^>]+stylesheet", text)
    assert "<x>" not in text.split("<body>", 1)[1][:2000]  # the title is escaped


def test_tables_list_what_they_should(page):
    _, tags = page
    rows = tags.tables["compare"]
    assert rows[0][0] == "strategy"
    assert [r[0] for r in rows[1:]] == [r["strategy"] for r in COMPARE]
    params = {r[0]: r[1] for r in tags.tables["params"][1:]}
    assert params["tool.radius_mm"] == "2"
    assert params["tool.feed_mm_s"] == "35"
    assert params["angle_deg"] == "null"
    assert params["intake.units"] == "mm"
    timings = {r[0]: r[1] for r in tags.tables["timings"][1:]}
    assert set(timings) == {"curvature", "tracks", "total"}
    assert float(timings["total"]) == pytest.approx(0.62)
    ver = {r[0]: r[1] for r in tags.tables["verify"][1:]}
    assert ver["max_scallop_mm"] == "0.098"
    assert "shear" in "".join(sum(tags.tables["pattern"], []))
    assert [r[1] for r in tags.tables["candidates"][1:]] == ["30", "-60"]
    summary = {r[0]: r[1] for r in tags.tables["summary"][1:]}
    assert summary["lower bound of the cutting time s (floor / time)"] == "24.0 (0.8)"
    details = {r[0]: r[1] for r in tags.tables["details"][1:]}
    assert details["flatten.method"] == "harmonic" and details["tool_axis.unreachable_points"] == "0"


def figure_of(text: str) -> dict:
    m = re.search(r"var fig=(\{.*?\});Plotly\.newPlot\('viewer'", text, re.S)
    # The page embeds JS literals: NaN never appears (gaps are null), so it parses as JSON.
    return json.loads(m.group(1))


def test_traces_distinguish_cut_links_rapids(page):
    text, _ = page
    data = figure_of(text)["data"]
    names = [d["name"] for d in data]
    assert names[0] == "design surface"
    cut = data[1]
    cc, link = zigzag()
    # Every piece of the cut line starts where a link or retract arrives: 10 tracks, 9 gaps.
    xs = cut["x"]
    assert sum(v is None for v in xs) == 9
    assert len(xs) - 9 == len(cc)  # small path: no stride
    rapid = next(d for d in data if d["name"].startswith("retract"))
    links = next(d for d in data if d["name"].startswith("fed links"))
    n2 = int(np.sum(link[1:] == 2))
    n1 = int(np.sum(link[1:] == 1))
    assert len(rapid["x"]) == 5 * n2 and len(links["x"]) == 3 * n1
    rz = np.array([np.nan if v is None else v for v in rapid["z"]]).reshape(-1, 5)
    assert np.all(rz[:, 1] > rz[:, 0]) and np.all(rz[:, 2] > rz[:, 3])  # up, over, down
    axes = next(d for d in data if d["name"].startswith("tool axis"))
    z = np.array([np.nan if v is None else v for v in axes["z"]]).reshape(-1, 3)
    assert np.allclose(z[:, 1] - z[:, 0], 0.06 * 100.0, atol=1e-3)  # 6 % of the 100 mm extent


def test_display_indices_keep_links_exact():
    rng = np.random.default_rng(1)
    link = np.zeros(100_000, np.int8)
    link[rng.choice(100_000, 300, replace=False)] = rng.integers(1, 3, 300)
    link[0] = 2
    idx, stride = rh.display_indices(link, 5000)
    assert stride == 20
    assert np.all(np.diff(idx) > 0) and idx[-1] == len(link) - 1
    j = np.flatnonzero(link != 0)
    assert np.isin(j, idx).all() and np.isin(j[j > 0] - 1, idx).all()
    assert len(idx) <= 5000 + 2 * 300 + 1


def test_gapped_inserts_breaks():
    P = np.arange(10, dtype=float)[:, None]
    start = np.zeros(10, bool)
    start[[0, 3, 7]] = True
    out = rh._gapped(P, start)
    assert len(out) == 12
    assert np.isnan(out[[3, 8], 0]).all()
    assert np.array_equal(out[~np.isnan(out[:, 0]), 0], P[:, 0])


def test_decimation_keeps_file_small_and_says_so():
    V, F = sheet(400)  # 318 402 triangles
    cc, link = zigzag(n_tracks=100, per_track=3000)  # 300 000 points
    feed = np.full(len(cc), 30.0)
    axis = np.tile([0.0, 0.0, 1.0], (len(cc), 1))
    text = rh.build_report(SUMMARY, V=V, F=F, cc=cc, link=link, feed_mm_s=feed, axis=axis)
    import plotly.offline as po

    overhead = len(text.encode()) - len(po.get_plotlyjs())
    assert overhead < 6e6, overhead
    fig = figure_of(text)
    surf = fig["data"][0]
    assert len(surf["i"]) <= rh.MAX_DISPLAY_FACES
    assert len(surf["i"]) > rh.MAX_DISPLAY_FACES / 4  # still a surface, not a handful of faces
    assert len(fig["data"][1]["x"]) < rh.MAX_DISPLAY_POINTS * 1.1
    note = re.search(r'<div id="decimation">(.*?)</div>', text, re.S).group(1)
    assert "Display only" in note and "318,402" in note and "300,000" in note


def test_decimate_mesh_preserves_shape():
    V, F = sheet(200)
    Vd, Fd, dec = rh.decimate_mesh(V, F, 5000)
    assert dec and len(Fd) <= 5000 and Fd.max() < len(Vd)
    # Cluster means stay on the (smooth) sheet and span its extent.
    assert np.abs(Vd[:, 2] - 3 * np.sin(Vd[:, 0] / 10) * np.cos(Vd[:, 1] / 13)).max() < 0.5
    assert np.allclose(Vd[:, :2].min(0), V[:, :2].min(0), atol=3) and np.allclose(
        Vd[:, :2].max(0), V[:, :2].max(0), atol=3)
    same = rh.decimate_mesh(V, F, len(F))
    assert same[2] is False and same[1] is F or np.array_equal(same[1], F)


def test_compare_only_report():
    text = rh.build_report({"params": {"a": 1}}, compare=COMPARE, title="compare")
    tags = parse(text)
    assert [r[0] for r in tags.tables["compare"][1:]] == [r["strategy"] for r in COMPARE]
    assert "compare-chart" in text and "viewer" not in text.split("<body>", 1)[1]


def test_plots_write_pngs(tmp_path):
    from ofdpath.report.plot_path import plot_compare, plot_feed_along, plot_toolpath_feed

    cc, link = zigzag()
    feed = 20 + 10 * np.abs(np.sin(cc[:, 0] / 7))
    uv = (cc[:, :2] + 50) / 100
    la = np.where(link[1:] == 2, -2, np.where(feed[1:] < 25, 4, -1))
    outs = [plot_toolpath_feed(cc, link, feed, tmp_path / "a.png", uv=uv,
                               boundary_uv=[np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])]),
            plot_toolpath_feed(cc, link, feed, tmp_path / "b.png"),
            plot_feed_along(cc, link, feed, tmp_path / "c.png", feed0_mm_s=30, limiting_axis=la),
            plot_compare(COMPARE, tmp_path / "d.png")]
    import matplotlib.image as mpimg

    for p in outs:
        img = mpimg.imread(p)
        assert img.shape[0] > 200 and img[..., :3].std() > 0.05


def fake_plan():
    """A Plan-like object with just what write_report_files reads (no pipeline): an analysis
    without a field or a detection (those plots are reported as failed) and a program."""
    V, F = sheet(30)
    cc, link = zigzag()
    n = len(cc)
    feed_seg = np.full(n - 1, 30.0)
    mesh = SimpleNamespace(V=V, F=F, path="fake.stl", boundary_loops=[])
    summary = dict(SUMMARY)
    analysis = SimpleNamespace(
        mesh=mesh, config=SimpleNamespace(tool=SimpleNamespace(feed_mm_s=35.0, is_ball=True)),
        machine=SimpleNamespace(axis_names=("X", "Y", "Z", "A", "C")),
        smap=SimpleNamespace(boundary_uv=[]), feed=None, field=None, detection=None,
        flattening=SimpleNamespace(uv=None))
    program = SimpleNamespace(
        cc=cc, link=link, axis=np.tile([0.0, 0.0, 1.0], (n, 1)), normal=None,
        timing=SimpleNamespace(feed_mm_s=feed_seg, limiting_axis=np.full(n - 1, -1), capped_s=None),
        toolpath=SimpleNamespace(uv=(cc[:, :2] + 50) / 100),
        axes=SimpleNamespace(reachable=np.ones(n, bool)), verify=None, strategy="zigzag")
    return SimpleNamespace(analysis=analysis, program=program, summary=lambda: summary)


def test_write_report_files(tmp_path):
    from ofdpath.outputs import Outputs
    from ofdpath.report.outputs import write_compare_report, write_report_files

    with Outputs(tmp_path / "run") as out:
        p = write_report_files(fake_plan(), out, compare=COMPARE)
        assert not (tmp_path / "run").exists() or not (tmp_path / "run" / "report.html").exists()
    files = {f.name for f in (tmp_path / "run").iterdir()}
    assert {"report.html", "toolpath_feed.png", "feed.png", "compare.png", "mesh.png"} <= files
    text = (tmp_path / "run" / "report.html").read_text()
    body = text.split("</head>", 1)[1]  # (the plotly bundle has data URIs of its own)
    assert body.count('src="data:image/png;base64,') == len([f for f in files if f.endswith(".png")])
    assert any(r[0] == "plots" for r in parse(text).tables["timings"])
    q = write_compare_report(COMPARE, tmp_path / "cmp", summary={"params": {"x": 1}})
    assert q.name == "report.html" and (tmp_path / "cmp" / "compare.png").exists()
    assert [r[0] for r in parse(q.read_text()).tables["compare"][1:]][:2] == ["auto", "iso-u"]


def test_failing_plot_is_reported_not_fatal(tmp_path, capsys):
    from ofdpath.report.outputs import write_report_files

    bad = fake_plan()
    bad.analysis.flattening = SimpleNamespace(uv=np.zeros((3, 2)))  # wrong shape: mesh.png fails
    p = write_report_files(bad, tmp_path)
    text = p.read_text()
    assert 'class="warn"' in text and "mesh.png failed" in text
    assert "mesh.png failed" in capsys.readouterr().err


def test_progress_silent_unless_terminal():
    from ofdpath.progress import stage_progress

    buf = io.StringIO()
    with stage_progress(stream=buf) as p:
        p("curvature")
        p("tracks")
    assert buf.getvalue() == "" and not p.enabled
    buf = io.StringIO()
    with stage_progress(stream=buf, force_terminal=True, quiet=True) as p:
        p("curvature")
    assert buf.getvalue() == ""
    buf = io.StringIO()
    with stage_progress(stream=buf, force_terminal=True) as p:
        p("curvature")
        with p.bar(5, "samples") as advance:
            for _ in range(5):
                advance(1)
        p("tracks")
    out = buf.getvalue()
    assert "curvature" in out and "tracks" in out and "done" in out
    assert set(p.times_s) == {"curvature", "tracks"}


def test_embedded_png_keeps_rare_colours(tmp_path):
    """The 256-colour copy of a large plot keeps a few saturated markers among gradients."""
    import matplotlib.image as mpimg
    from PIL import Image

    rng = np.random.default_rng(0)
    h, w = 700, 900
    g = np.linspace(0, 1, w)[None, :] * np.linspace(0.2, 1, h)[:, None]
    img = np.stack([g, g ** 2, 1 - g], axis=-1)
    img += rng.normal(0, 0.02, img.shape)  # noise: a big PNG
    img = np.clip(img, 0, 1)
    ys, xs = rng.integers(0, h - 3, 40), rng.integers(0, w - 3, 40)
    for y, x in zip(ys, xs):
        img[y:y + 3, x:x + 3] = [1.0, 0.0, 0.0]
    p = tmp_path / "big.png"
    mpimg.imsave(p, img)
    assert p.stat().st_size > rh.EMBED_QUANTIZE_BYTES
    data = rh.embedded_png(p)
    assert len(data) < p.stat().st_size
    import io as _io

    q = np.asarray(Image.open(_io.BytesIO(data)).convert("RGB")).astype(int)
    orig = (img * 255).round().astype(int)
    assert np.all(q[ys + 1, xs + 1] == [255, 0, 0])
    assert np.abs(q - orig).max(axis=-1).mean() < 8
