"""Benchmark: optimal feed directions + orientation field on 200k and 1M triangles, per stage.

Run:  .venv/bin/python bench/bench_ofd.py [--sizes 200000 1000000] [--kinematic]

The surface is the demo height field (surfaces.demo_surface) refined to the wanted triangle
count, mapped with UV = (x, y). Target: OFD + field on 1M triangles in at most 8 s.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def run(n_tri: int, *, kinematic: bool, size: int) -> dict[str, float]:
    from ofdpath.config import ToolConfig
    from ofdpath.surface.curvature import principal_curvature
    from ofdpath.field.raster import push_corners, rasterise
    from ofdpath.surface.locate import SurfaceMap
    from ofdpath.field.ofd import optimal_feed
    from ofdpath.surface.builtin import demo_surface

    n = int(round(np.sqrt(n_tri / 2.0))) + 1
    V, F = demo_surface(n)
    tool = ToolConfig()
    t: dict[str, float] = {}

    t0 = time.perf_counter()
    curv = principal_curvature(V, F)
    t["curvature (not this stage)"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    feed = optimal_feed(curv, tool=tool, mode="strip")
    t["ofd strip"] = time.perf_counter() - t0

    if kinematic:
        from ofdpath.machine.machines import load_machine

        machine = load_machine("haas-vf2tr")
        P = V - [50.0, 50.0, V[:, 2].min()]
        t0 = time.perf_counter()
        optimal_feed(curv, tool=tool, mode="kinematic", points=P, machine=machine)
        t["ofd kinematic"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    smap = SurfaceMap(V, F, V[:, :2], curv.normal)
    t["surface map (not this stage)"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    smap.jacobians  # cached by the surface map on first use; the field stage pays it once
    t["face jacobians (first use)"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    push_corners(smap, feed)
    t["push to uv (part of rasterise)"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    of = rasterise(smap, feed, size=size)
    t["field rasterise (with push)"] = time.perf_counter() - t0

    print(f"\n{len(F):,} triangles, {len(V):,} vertices, field {of.vx.shape[1]}x{of.vx.shape[0]}")
    for k, v in t.items():
        print(f"  {k:32s} {v:7.3f} s")
    own = t["ofd strip"] + t["face jacobians (first use)"] + t["field rasterise (with push)"]
    print(f"  {'OFD (strip) + jacobians + field':32s} {own:7.3f} s   (target 1M: <= 8 s)")
    return t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[200_000, 1_000_000])
    ap.add_argument("--kinematic", action="store_true", help="also time the kinematic mode")
    ap.add_argument("--field-size", type=int, default=256)
    a = ap.parse_args()
    for n in a.sizes:
        run(n, kinematic=a.kinematic, size=a.field_size)


if __name__ == "__main__":
    main()
