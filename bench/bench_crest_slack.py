"""How much shorter a program's tracks could be if every scallop crest were exactly at h.

Run: ``.venv/bin/python bench/bench_crest_slack.py [MESH] [--feed 10] [--fit MM]``
(default: ../shared/data/19.stl at F0 10 mm/s, Example 2 of docs/experiments.md).

Plans the mesh as ``ofdpath plan`` does, then takes its own simulation: between two tracks
the scallop grows as the square of their distance, so where the highest residual within a
radius of a CC point is ``e``, the tracks there could be sqrt(h / e) times as far apart and
their length there sqrt(e / h) times as long. The sum over the cut moves (links left out) is
the length of the program whose every crest is at h, printed for radii of 0.5, 0.75 and 1
flat strip width.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ofdpath.config import PlanConfig, ToolConfig
from ofdpath.surface.intake import load_mesh
from ofdpath.plan.planner import plan
from ofdpath.field.ofd import flat_strip_width

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("mesh", nargs="?", default=str(DATA / "19.stl"))
    ap.add_argument("--feed", type=float, default=10.0)
    ap.add_argument("--fit", type=float, default=None)
    args = ap.parse_args()
    mesh = load_mesh(args.mesh, fit_mm=args.fit)
    tool = ToolConfig(feed_mm_s=args.feed)
    res = plan(mesh, PlanConfig(tool=tool))
    v = res.program.verify
    use = v.reachable & v.counted & np.isfinite(v.residual)
    tree = cKDTree(v.points[use])
    res_h = v.residual[use]
    cut = res.program.link[1:] == 0
    a, b = res.program.cc[:-1][cut], res.program.cc[1:][cut]
    seg = np.linalg.norm(b - a, axis=1)
    mid = 0.5 * (a + b)
    h = tool.scallop_mm
    print(f"{Path(args.mesh).name}: {res.program.strategy}, {res.program.timing.time_s:.1f} s (eq 2.9), "
          f"{100 * v.scallop_ok_fraction:.2f} % within h; cut moves {seg.sum():.1f} mm")
    for k in (0.5, 0.75, 1.0):
        near = tree.query_ball_point(mid, k * flat_strip_width(tool))
        e = np.array([res_h[i].max() if len(i) else h for i in near])
        f = np.sqrt(np.maximum(e, 1e-3 * h) / h)
        print(f"  within {k:g} strip ({k * flat_strip_width(tool):.2f} mm): every crest at h would "
              f"take {np.sum(seg * f):.1f} mm, {np.sum(seg * f) / seg.sum():.3f} of the length")


if __name__ == "__main__":
    main()
