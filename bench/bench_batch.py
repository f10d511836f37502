"""Throughput of `ofdpath batch`: the same 8 parts with --jobs 1 and --jobs 2.

Usage: python bench/bench_batch.py [--jobs 1 2] [--verify-samples 50000] [--no-data]

Parts: six demo surfaces (100 x 100 mm patch scaled to 60-100 mm and turned about Z), the
dental crown 19.stl and nefertiti.off fitted to 80 mm (from ../shared/data, written as STL
into a temporary directory; --no-data uses eight demo variants instead). Every part is planned
with identical settings and written as `ofdpath plan` writes it. Prints, per job count, the wall
time, the parts per hour, the sum of the per-part wall times and the speed-up over the first
job count.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ofdpath.batch import run_batch
from ofdpath.commands.plan import write_plan_outputs
from ofdpath.config import PlanConfig
from ofdpath.surface.intake import from_arrays, load_mesh
from ofdpath.surface.read import write_stl
from ofdpath.surface.builtin import demo_surface

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"   # beside the repository
# (size mm, rotation about Z deg, vertices per side)
DEMO_VARIANTS = [(100, 0, 101), (100, 35, 101), (80, 70, 81), (80, 0, 81), (60, 20, 61),
                 (60, 90, 61), (90, 50, 91), (70, 10, 71)]


def demo_part(size_mm: float, rot_deg: float, n: int):
    V, F = demo_surface(n)
    V = V - np.array([50.0, 50.0, 0.0])
    V[:, :2] *= size_mm / 100.0
    a = np.radians(rot_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    V[:, :2] = V[:, :2] @ R.T
    return V, F


def write_parts(d: Path, *, with_data: bool) -> list[Path]:
    paths = []
    variants = DEMO_VARIANTS[:6] if with_data else DEMO_VARIANTS
    for size, rot, n in variants:
        p = d / f"demo-{size}mm-{rot}deg.stl"
        V, F = demo_part(size, rot, n)
        write_stl(from_arrays(V, F, name=p.name), p)
        paths.append(p)
    if with_data:
        paths.append(DATA / "19.stl")
        p = d / "nefertiti-80mm.stl"
        write_stl(load_mesh(DATA / "nefertiti.off", fit_mm=80.0), p)
        paths.append(p)
    return paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--verify-samples", type=int, default=50_000)
    ap.add_argument("--no-data", action="store_true", help="eight demo variants, no data files")
    args = ap.parse_args()
    config = PlanConfig(verify_samples=args.verify_samples)
    with tempfile.TemporaryDirectory(prefix="bench_batch.") as tmp:
        tmp = Path(tmp)
        parts = write_parts(tmp, with_data=not args.no_data and (DATA / "19.stl").exists())
        print(f"{len(parts)} parts, verify samples {args.verify_samples}, "
              f"{len(os.sched_getaffinity(0))} cores, load average {os.getloadavg()[0]:.1f}")
        results = []
        for jobs in args.jobs:
            t0 = time.perf_counter()
            res = run_batch(parts, tmp / f"out-{jobs}", config, write=write_plan_outputs, jobs=jobs)
            wall = time.perf_counter() - t0
            part_sum = sum(r["wall_s"] for r in res.rows)
            results.append((jobs, wall, res))
            speed = results[0][1] / wall
            print(f"--jobs {jobs}: wall {wall:7.1f} s  {res.parts_per_hour:7.0f} parts/h  "
                  f"sum of part walls {part_sum:7.1f} s  ok {res.counts['ok']}/{len(res.rows)}  "
                  f"speed-up {speed:4.2f}x", flush=True)
        print()
        print(f"{'part':<22} " + "  ".join(f"wall s j{j:<3}" for j, _, _ in results) + "  n_cc  time_s")
        for k, row in enumerate(results[0][2].rows):
            walls = "  ".join(f"{res.rows[k]['wall_s']:>10.1f}" for _, _, res in results)
            same = all(res.rows[k]["time_s"] == row["time_s"] for _, _, res in results)
            print(f"{row['part']:<22} {walls}  {row['n_cc'] or '-':>5}  {row['time_s'] or '-':>7}"
                  + ("" if same else "  (differs between job counts!)"))


if __name__ == "__main__":
    main()
