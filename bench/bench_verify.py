"""Benchmark of the cut verification: 1M samples on a 100 x 100 mm plane zigzag (~80 passes).

Run: .venv/bin/python bench/bench_verify.py [--samples 1000000] [--passes 80]
Prints the time per stage (target: <= 20 s in total for 1M samples) and the scallop found
against the analytic value r - sqrt(r^2 - (s/2)^2).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np


def zigzag_joints(size: float, passes: int, radius: float, step_mm: float = 1.0):
    """Vertical-axis zigzag over a plane z = 0 (tip on the plane), points every ``step_mm``."""
    half = size / 2 + radius
    ys = np.linspace(-half, half, passes)
    xs = np.arange(-half, half + 1e-9, step_mm)
    rows = []
    for k, y in enumerate(ys):
        x = xs if k % 2 == 0 else xs[::-1]
        rows.append(np.column_stack([x, np.full_like(x, y), np.zeros((len(x), 3))]))
    J = np.concatenate(rows)
    rapid = np.zeros(len(J), bool)
    rapid[0] = True
    return J, rapid, ys[1] - ys[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--passes", type=int, default=80)
    ap.add_argument("--machine", default="haas-vf2tr")
    args = ap.parse_args()

    from ofdpath.config import ToolConfig
    from ofdpath.machine.machines import load_machine
    from ofdpath.surface.builtin import plane
    from ofdpath.check.verify import verify_moves

    tool = ToolConfig(radius_mm=2.0, scallop_mm=0.1)
    machine = load_machine(args.machine)
    t0 = time.perf_counter()
    V, F = plane(100.0, 101)
    N = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    J, rapid, s = zigzag_joints(100.0, args.passes, tool.radius_mm)
    t_setup = time.perf_counter() - t0

    # Compile (or load from numba's cache) once, outside the measured run.
    t0 = time.perf_counter()
    verify_moves(V, F, N, J[:50], rapid[:50], tool=tool, machine=machine, samples=100)
    t_jit = time.perf_counter() - t0

    t0 = time.perf_counter()
    res = verify_moves(V, F, N, J, rapid, tool=tool, machine=machine, samples=args.samples)
    total = time.perf_counter() - t0

    r = tool.radius_mm
    exact = r - math.sqrt(r * r - (s / 2) ** 2)
    print(f"mesh: {len(F)} faces; program: {len(J)} points, {args.passes} passes, s = {s:.4f} mm")
    print(f"setup {t_setup:.3f} s, numba compile/cache load {t_jit:.3f} s")
    for k, v in res.timings_s.items():
        print(f"  {k:<13s} {v:8.3f} s")
    print(f"verify_moves total {total:.3f} s for {res.samples} samples")
    print(f"max scallop {res.max_scallop_mm:.5f} mm, analytic {exact:.5f} mm "
          f"({100 * (res.max_scallop_mm / exact - 1):+.2f} %)")
    print(res.to_json())


if __name__ == "__main__":
    main()
