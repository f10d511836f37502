"""Closest-point queries: libigl's AABB tree against our compiled face hierarchy.

Why ``ofdpath.surface.proximity`` keeps its own tree from ``BVH_MIN_FACES`` faces on: libigl
holds the GIL, so its queries use one core whatever the threads; the face hierarchy's kernel
(numba, parallel) uses every core. This prints, for the issue-20 height field
(z = 8 sin(x/9) cos(y/13) + 0.002 (x - 50)^2, 100 x 100 mm) at a few sizes, the build time
and the wall time of queries in track order (points 0.5 mm and 3 mm above the surface, as
cutter location asks them, and ball centres 2 mm along the normal) and in random order (the
verification's samples), for libigl, our tree on one thread and on all threads, our tree
without its oriented boxes (``OBB_LEVELS = 0``: axis-aligned boxes only) on one thread, and
the largest difference of the squared distances (ours with and without the oriented boxes
must agree to the bit).

Run: ``.venv/bin/python bench/bench_proximity.py [--faces 200000 1000000] [--points 200000]``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def _field(n_faces: int):
    from ofdpath.surface.builtin import height_field

    n = int(round(np.sqrt(n_faces / 2.0))) + 1
    return height_field(lambda x, y: 8 * np.sin(x / 9) * np.cos(y / 13) + 0.002 * (x - 50) ** 2,
                        (0.0, 100.0), (0.0, 100.0), n, n)


def _queries(k: int, height: float, ordered: bool, rng, *, along_normal: bool = False) -> np.ndarray:
    if ordered:
        # Along zigzag lines over the part, as tracks visit the surface.
        rows = max(1, int(np.sqrt(k / 10)))
        t = np.linspace(0.0, 100.0, k // rows)
        x = np.concatenate([t if r % 2 == 0 else t[::-1] for r in range(rows)])
        y = np.repeat(np.linspace(0.0, 100.0, rows), len(t))
    else:
        x, y = rng.uniform(0.0, 100.0, (2, k))
    z = 8 * np.sin(x / 9) * np.cos(y / 13) + 0.002 * (x - 50) ** 2
    if not along_normal:
        return np.column_stack([x, y, z + height])
    gx = 8 / 9 * np.cos(x / 9) * np.cos(y / 13) + 0.004 * (x - 50)
    gy = -8 / 13 * np.sin(x / 9) * np.sin(y / 13)
    n = np.column_stack([-gx, -gy, np.ones_like(x)])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.column_stack([x, y, z]) + height * n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[200_000, 1_000_000])
    ap.add_argument("--points", type=int, default=200_000)
    args = ap.parse_args()
    import igl
    import numba

    from ofdpath.surface import proximity
    from ofdpath.surface.proximity import bvh_closest, face_bvh

    rng = np.random.default_rng(0)
    threads = numba.config.NUMBA_NUM_THREADS
    print(f"cores {os.cpu_count()}, numba threads {threads}, load average "
          f"{os.getloadavg()[0]:.2f}")
    for nf in args.faces:
        V, F = _field(nf)
        t0 = time.perf_counter()
        tree = igl.AABB()
        tree.init(V, F)
        t_igl_build = time.perf_counter() - t0
        t0 = time.perf_counter()
        bvh = face_bvh(V, F)
        t_bvh_build = time.perf_counter() - t0
        bvh_closest(bvh, V, F, V[:10] + 1.0)     # compile (cached on disk) outside the timing
        levels, proximity.OBB_LEVELS = proximity.OBB_LEVELS, 0
        try:
            aabb = face_bvh(V, F)
        finally:
            proximity.OBB_LEVELS = levels
        print(f"\n{len(F)} faces: build libigl {t_igl_build:.2f} s, ours {t_bvh_build:.2f} s")
        print(f"{'queries':34s} {'libigl s':>9s} {'ours 1 thr s':>13s} {'ours s':>8s} "
              f"{'AABB only 1 thr s':>18s} {'max |d2 diff|':>14s} {'same bits':>9s}")
        for label, height, ordered, normal in (
                ("track order, 0.5 mm above", 0.5, True, False),
                ("track order, 3 mm above", 3.0, True, False),
                ("track order, 2 mm along normal", 2.0, True, True),
                ("random order, 0.5 mm above", 0.5, False, False)):
            Q = _queries(args.points, height, ordered, rng, along_normal=normal)
            t0 = time.perf_counter()
            d2_igl, _, _ = tree.squared_distance(V, F, Q)
            t_igl = time.perf_counter() - t0
            numba.set_num_threads(1)
            t0 = time.perf_counter()
            one = bvh_closest(bvh, V, F, Q)
            t_one = time.perf_counter() - t0
            t0 = time.perf_counter()
            plain = bvh_closest(aabb, V, F, Q)
            t_plain = time.perf_counter() - t0
            same = all(np.array_equal(a, b) for a, b in zip(one, plain))
            numba.set_num_threads(threads)
            t0 = time.perf_counter()
            d2, _, _ = bvh_closest(bvh, V, F, Q)
            t_all = time.perf_counter() - t0
            diff = float(np.max(np.abs(np.ravel(d2_igl) - d2)))
            print(f"{label:34s} {t_igl:9.2f} {t_one:13.2f} {t_all:8.2f} {t_plain:18.2f} "
                  f"{diff:14.2e} {str(same):>9s}")


if __name__ == "__main__":
    main()
