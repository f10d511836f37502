"""Report size and time for a large run: a synthetic 1M-point path on a 1M-triangle mesh.

    .venv/bin/python bench/bench_report.py [--points 1000000] [--faces 1000000]

Prints the time of each step and the size of report.html (limit: 15 MB), with and without
the PNGs a real run embeds.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def synthetic(points: int, faces: int):
    from ofdpath.surface.builtin import grid_faces

    n = int(np.sqrt(faces / 2)) + 1
    x, y = np.meshgrid(np.linspace(-60, 60, n), np.linspace(-60, 60, n))
    z = 8 * np.sin(x / 15) * np.cos(y / 19)
    V = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    F = grid_faces(n, n)
    n_tracks = 500
    per = points // n_tracks
    t = np.linspace(-58, 58, per)
    ys = np.linspace(-58, 58, n_tracks)
    X = np.where((np.arange(n_tracks) % 2 == 0)[:, None], t[None, :], t[::-1][None, :])
    Y = np.broadcast_to(ys[:, None], X.shape)
    cc = np.column_stack([X.ravel(), Y.ravel(), (8 * np.sin(X / 15) * np.cos(Y / 19)).ravel()])
    link = np.zeros(len(cc), np.int8)
    link[::per] = 1
    link[:: per * 25] = 2
    feed = 10 + 25 * np.abs(np.cos(cc[:, 0] / 11))
    axis = np.tile([0.0, 0.0, 1.0], (len(cc), 1))
    return V, F, cc, link, feed, axis


def fake_verify(V: np.ndarray, n: int):
    """A VerifyResult-like set of ``n`` samples with scallop-like residuals and a few gouges."""
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    P = V[rng.integers(0, len(V), n)]
    res = 0.1 * np.abs(np.sin(P[:, 1] * 2.0)) + rng.normal(0, 0.005, n)
    res[:50] = -0.03
    return SimpleNamespace(points=P, residual=res, reachable=np.ones(n, bool),
                           counted=np.ones(n, bool), scallop_mm=0.1, radius_mm=2.0,
                           max_scallop_mm=float(res.max()), scallop_ok_fraction=0.99,
                           reachable_fraction=1.0, max_gouge_mm=0.03)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--faces", type=int, default=1_000_000)
    args = ap.parse_args()

    from ofdpath.report.html import build_report
    from ofdpath.report.plot_mesh import plot_mesh
    from ofdpath.report.plot_path import plot_compare, plot_feed_along, plot_toolpath_feed
    from ofdpath.report.plot_verify import plot_verify

    t0 = time.perf_counter()
    V, F, cc, link, feed, axis = synthetic(args.points, args.faces)
    print(f"synthetic data: {len(cc):,} CC points, {len(F):,} triangles "
          f"({time.perf_counter() - t0:.2f} s)")
    verify = fake_verify(V, 200_000)
    summary = {"version": 1, "mesh": {"path": "synthetic", "vertices": len(V), "faces": len(F)},
               "params": {"tool": {"radius_mm": 2.0}}, "timings_s": {"tracks": 1.0}}
    rows = [{"strategy": s, "time_s": 100.0 + 10 * i, "improvement_pct": 10.0 * i}
            for i, s in enumerate(["auto", "iso-u", "iso-v", "zigzag"])]
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        t = time.perf_counter()
        pngs = [plot_toolpath_feed(cc, link, feed, d / "toolpath_feed.png", uv=(cc[:, :2] + 60) / 120),
                plot_feed_along(cc, link, feed, d / "feed.png", feed0_mm_s=35.0),
                plot_compare(rows, d / "compare.png"),
                plot_mesh(V, F, d / "mesh.png", uv=(V[:, :2] + 60) / 120),
                plot_verify(verify, d / "scallop.png")]
        t_png = time.perf_counter() - t
        print(f"PNG plots (toolpath_feed, feed, compare, mesh, scallop): {t_png:.2f} s, "
              f"{sum(p.stat().st_size for p in pngs) / 1e6:.2f} MB")
        for label, figs in (("without PNGs", ()), ("with those PNGs", pngs)):
            t = time.perf_counter()
            text = build_report(summary, V=V, F=F, cc=cc, link=link, feed_mm_s=feed, axis=axis,
                                compare=rows, verify=verify, figures=[("Toolpath", p.name, p) for p in figs])
            dt = time.perf_counter() - t
            size = len(text.encode())
            print(f"build_report {label}: {dt:.2f} s, report.html {size / 1e6:.2f} MB "
                  f"({'OK' if size <= 15e6 else 'OVER'} the 15 MB limit)")
    import plotly.offline as po

    print(f"of which the plotly.js bundle: {len(po.get_plotlyjs()) / 1e6:.2f} MB")
    # A real run also embeds the field, detection, scallop, tracks and mesh PNGs (~3.5 MB in
    # the demo); the headroom printed here is what remains for them.


if __name__ == "__main__":
    main()
