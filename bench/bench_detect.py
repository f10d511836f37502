"""Pattern detection: speed (512² map, 256² classification) and Table 1 rates vs σ and grid size,
with the small-window set (16-24 cells across at σ 0.8) and each table's pure-noise
false-positive rate.

Run: .venv/bin/python bench/bench_detect.py [--samples N]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from ofdpath.commands.detect_bench import format_table, run_bench
from ofdpath.field.moments import detect, detection_map, kernels_hat, synthetic_field


def _best_of(fn, repeat):
    """Best and median wall time, and the best CPU time (all threads) of ``repeat`` calls."""
    ts, cs = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return min(ts), float(np.median(ts)), min(cs)


def _load() -> str:
    try:
        return f"load average {open('/proc/loadavg').read().split()[0]} on {os.cpu_count()} cores"
    except OSError:
        return "load unknown"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=50)
    ap.add_argument("--speed-only", action="store_true", help="skip the detection-rate tables")
    args = ap.parse_args()

    vx, vy, m = synthetic_field("spiral", 512, sigma=0.3, rng=0, mask="disk", beta_deg=35)
    detection_map(vx, vy, m)                                  # warm the kernel cache once
    vx, vy, m = synthetic_field("curl", 512, sigma=0.3, rng=1, mask="disk")
    print(_load())
    best, med, cpu = _best_of(lambda: detection_map(vx, vy, m), 5)
    # first call at a new size includes the kernel FFTs
    kernels_hat.cache_clear()
    t0 = time.perf_counter()
    detection_map(vx, vy, m)
    cold = time.perf_counter() - t0
    print(f"detection map 512x512: best {best * 1e3:.0f} ms, median {med * 1e3:.0f} ms, "
          f"CPU {cpu * 1e3:.0f} ms, cold (kernel FFTs included) {cold * 1e3:.0f} ms"
          "   (target <= 1000 ms)")

    vx, vy, m = synthetic_field("shear", 256, sigma=0.3, rng=2, alpha_deg=30)
    kernels_hat.cache_clear()
    t0 = time.perf_counter()
    detect(vx, vy, m)
    cold = time.perf_counter() - t0
    best, med, cpu = _best_of(lambda: detect(vx, vy, m), 9)
    print(f"classification 256x256: best {best * 1e3:.0f} ms, median {med * 1e3:.0f} ms, "
          f"CPU {cpu * 1e3:.0f} ms, cold {cold * 1e3:.0f} ms   (target <= 200 ms)")
    print()
    if args.speed_only:
        return

    res = run_bench(samples=args.samples, sigmas=(0.2, 0.3, 0.4, 0.6, 0.8, 1.0), size=128)
    print(format_table(res))
    print()
    for size in (64, 32):
        res = run_bench(samples=args.samples, sigmas=(0.2, 0.3, 0.4, 0.6, 0.8, 1.0), size=size)
        print(format_table(res))
        print()
    res = run_bench(samples=args.samples, sigmas=(1.2, 1.5, 2.0), size=128)
    print(format_table(res))
    print()
    res = run_bench(samples=args.samples, sigmas=(0.6, 0.8, 1.0), size=(16, 24))
    print(format_table(res))


if __name__ == "__main__":
    main()
