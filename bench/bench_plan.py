"""End-to-end `plan` on height-field meshes of the demo surface: per-stage wall time.

Usage: python bench/bench_plan.py [--sizes 20000 200000 1000000] [--no-verify]
Prints one row per mesh size with the time of every pipeline stage and the toolpath figures.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from ofdpath.config import PlanConfig
from ofdpath.surface.intake import from_arrays
from ofdpath.plan.planner import plan
from ofdpath.surface.builtin import grid_faces


def demo_like(n_faces: int):
    n = int(round(np.sqrt(n_faces / 2.0))) + 1
    a = np.radians(30.0)
    x = np.linspace(0, 100, n)
    X, Y = np.meshgrid(x, x, indexing="xy")
    u = (X - 50) * np.cos(a) + (Y - 50) * np.sin(a)
    v = -(X - 50) * np.sin(a) + (Y - 50) * np.cos(a)
    Z = 0.004 * v**2 + 2.0 * np.sin(u / 18.0)
    V = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    return V, grid_faces(n, n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[20_000, 200_000, 1_000_000])
    ap.add_argument("--no-verify", action="store_true")
    args = ap.parse_args()
    rows = []
    for size in args.sizes:
        V, F = demo_like(size)
        t0 = time.perf_counter()
        mesh = from_arrays(V, F, name=f"demo-{size}")
        t_in = time.perf_counter() - t0
        res = plan(mesh, PlanConfig(verify=not args.no_verify))
        total = time.perf_counter() - t0
        st = dict(res.timings_s)
        st["intake"] = t_in
        rows.append((len(F), total, st, res.summary()["toolpath"]))
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{len(F):>9} faces  total {total:6.2f} s  peak RSS {peak:7.0f} MB  "
              f"n_cc {res.summary()['toolpath']['n_cc']}  time {res.summary()['toolpath']['time_s']:.1f} s",
              flush=True)
        print("           " + "  ".join(f"{k} {v:.2f}" for k, v in st.items()), flush=True)


if __name__ == "__main__":
    main()
