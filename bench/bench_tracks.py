"""Tracks on large meshes: time per stage (SurfaceMap, curvature, each strategy's tracks).

Run: .venv/bin/python bench/bench_tracks.py [--faces 1000000 200000] [--strategies ...]
Target: tracks for a 1M-triangle mesh in <= 10 s per strategy.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from ofdpath.surface import builtin as surfaces
from ofdpath.config import ToolConfig
from ofdpath.surface.curvature import principal_curvature
from ofdpath.surface.locate import SurfaceMap
from ofdpath.paths.strategies import plan_tracks


def _surface(n_faces: int):
    n = int(math.sqrt(n_faces / 2)) + 1
    a = np.radians(30.0)

    def z(x, y):  # the demo trough with a wave, on a 100 mm square
        u = (x - 50) * np.cos(a) + (y - 50) * np.sin(a)
        v = -(x - 50) * np.sin(a) + (y - 50) * np.cos(a)
        return 0.004 * v ** 2 + 2.0 * np.sin(u / 18.0)

    return surfaces.height_field(z, (0.0, 100.0), (0.0, 100.0), n, n)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--faces", type=int, nargs="+", default=[200_000, 1_000_000])
    ap.add_argument("--strategies", nargs="+", default=["zigzag", "contour", "spiral", "radial"])
    ap.add_argument("--tool-radius", type=float, default=2.0)
    ap.add_argument("--scallop", type=float, default=0.1)
    args = ap.parse_args(argv)


    tool = ToolConfig(radius_mm=args.tool_radius, scallop_mm=args.scallop)
    for nf in args.faces:
        t0 = time.perf_counter()
        V, F = _surface(nf)
        t1 = time.perf_counter()
        smap = SurfaceMap(V, F, V[:, :2])
        t2 = time.perf_counter()
        curv = principal_curvature(V, F, smap.N)
        t3 = time.perf_counter()
        print(f"mesh {len(F):>9,d} faces  build {t1 - t0:6.2f} s  SurfaceMap {t2 - t1:6.2f} s  "
              f"curvature {t3 - t2:6.2f} s")
        for st in args.strategies:
            t = time.perf_counter()
            tp = plan_tracks(smap, strategy=st, tool=tool, curv=curv, alpha_deg=30.0,
                             centre_uv=(50.0, 50.0))
            dt = time.perf_counter() - t
            s = tp.summary()
            print(f"  tracks {st:8s} {dt:6.2f} s  n_cc {s['n_cc']:>7,d}  tracks {s['n_tracks']:>4d}  "
                  f"cut {s['length_mm']:9.1f} mm  links {s['link_length_mm']:7.1f} mm  "
                  f"retracts {s['retracts']}")


if __name__ == "__main__":
    main()
