"""How much wider a flat or bull-nose cutter's strips are than a ball's, from the analysis alone.

For each part this runs the planner's analysis (``ofdpath.plan.planner.prepare``: curvature,
the optimal feed direction and its strip width at every vertex, eq 2.1 generalised) for the
default 2 mm ball, the given cutter on its inclined axis (the default) and on a fixed vertical
axis (``--axis fixed``), and prints, weighted by each vertex's share of the area: the
quantiles of the cutter's width over the ball's, the share of the area where it is at least
2.5 x (what a program 0.4 x the ball's time needs from the strips), the share where no
direction fits (``no_fit``), and the time floors (``time_floor_s``: the least cutting time
any program keeping those widths can take). Issue 18: the strips of a bullnose:5:1 allow
0.31-0.34 x the ball's time on the demo surface, inspired_mesh and nefertiti; what keeps the
programs above it is in docs/experiments.md.

Run: ``.venv/bin/python bench/bench_cutter_widths.py [--tool bullnose:5:1] [--parts demo
inspired nefertiti]`` (meshes from ``$OFDPATH_DATA``, default ``../shared/data``, fitted to
80 mm as in the issue).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

PARTS = {"inspired": "inspired_mesh.obj", "nefertiti": "nefertiti.off"}


def _mesh(name: str):
    from ofdpath.surface.builtin import demo_surface
    from ofdpath.surface.intake import from_arrays, load_mesh

    if name == "demo":
        return from_arrays(*demo_surface(), name="demo")
    data = Path(os.environ.get("OFDPATH_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data"))
    return load_mesh(data / PARTS[name], fit_mm=80.0)


def _vertex_area(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    fa = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    area = np.zeros(len(V))
    np.add.at(area, F.ravel(), np.repeat(fa / 3.0, 3))
    return area


def _weighted_quantiles(x: np.ndarray, w: np.ndarray, qs) -> list[float]:
    o = np.argsort(x)
    c = np.cumsum(w[o]) / w.sum()
    return [float(np.interp(q, c, x[o])) for q in qs]


def main() -> None:
    from ofdpath.config import PlanConfig, ToolConfig, parse_tool
    from ofdpath.plan.planner import prepare

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tool", default="bullnose:5:1")
    ap.add_argument("--parts", nargs="+", default=["demo", "inspired", "nefertiti"],
                    choices=["demo", *PARTS])
    args = ap.parse_args()
    shape, R, rc = parse_tool(args.tool)
    cutter = ToolConfig(radius_mm=R, shape=shape, corner_radius_mm=rc)
    qs = (0.05, 0.25, 0.5, 0.75, 0.95)
    for name in args.parts:
        mesh = _mesh(name)
        ball = prepare(mesh, PlanConfig(tool=ToolConfig()))
        area = _vertex_area(ball.mesh.V, ball.mesh.F)
        print(f"{name}: {len(ball.mesh.F)} faces, {area.sum():.0f} mm^2; ball r 2 floor "
              f"{ball.time_floor_s:.1f} s")
        for axis in ("min-rotation", "fixed"):
            a = prepare(mesh, PlanConfig(tool=cutter, axis=axis))
            ratio = a.feed.w_mm / ball.feed.w_mm
            ok = np.isfinite(ratio)
            q = _weighted_quantiles(ratio[ok], area[ok], qs)
            wide = area[ok & (ratio >= 2.5)].sum() / area.sum()
            nofit = area[a.feed.no_fit].sum() / area.sum()
            label = "inclined" if axis == "min-rotation" else "fixed +Z"
            print(f"  {args.tool} {label:9s} width / ball's at 5/25/50/75/95 % of the area: "
                  + " ".join(f"{v:.2f}" for v in q)
                  + f"; >= 2.5 x on {100 * wide:.1f} %; no fit {100 * nofit:.2f} %; floor "
                  f"{a.time_floor_s:.1f} s ({a.time_floor_s / ball.time_floor_s:.2f} x the ball's)",
                  flush=True)


if __name__ == "__main__":
    main()
