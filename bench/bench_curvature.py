"""Curvature: ours (``curvature.principal_curvature``) against libigl's ``principal_curvature``.

Run: ``.venv/bin/python bench/bench_curvature.py [--sizes 200000 1000000]``

Speed on height-field grids of the given triangle counts (wall and CPU seconds; the first call
of ours in the process also loads its compiled kernels, so a warm-up call on a small mesh
runs first), and accuracy on a sphere cap of radius 20 mm seen from outside (k1 = k2 = -0.05
/mm): the 95th percentile and the maximum relative error over interior vertices.
"""

from __future__ import annotations

import argparse
import time

import igl
import numpy as np

from ofdpath.surface.builtin import height_field, sphere_cap
from ofdpath.surface.curvature import principal_curvature
from ofdpath.surface.intake import from_arrays


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def grid(n_tri: int):
    n = int(round(np.sqrt(n_tri / 2))) + 1
    return height_field(lambda x, y: 3 * np.sin(x / 9) * np.cos(y / 13) + 0.002 * (x - 50) ** 2,
                        (0, 100), (0, 100), n, n)


def ours(V, F):
    c = principal_curvature(V, F)
    return c.k1, c.k2


def libigl(V, F, radius: int = 5):
    _, _, pv1, pv2, _ = igl.principal_curvature(V, np.asarray(F, np.int64), radius)
    # libigl's sign follows its own normal; compare magnitudes on the sphere.
    return np.maximum(pv1, pv2), np.minimum(pv1, pv2)


def sphere_errors(fn) -> tuple[float, float]:
    V, F = sphere_cap(radius=20.0, n_rings=60)
    m = from_arrays(V, F, name="cap")
    k1, k2 = fn(m.V, m.F)
    inner = ~m.boundary_vertex
    rel = np.abs(np.concatenate([np.abs(k1[inner]), np.abs(k2[inner])]) - 0.05) / 0.05
    return float(np.percentile(rel, 95)), float(rel.max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[200_000, 1_000_000])
    args = ap.parse_args()
    ours(*grid(2000))                                   # load the compiled kernels
    print("sphere cap R 20 mm, relative error of |k| over interior vertices (p95 / max):")
    for name, fn in (("ours", ours), ("libigl r5", libigl)):
        p95, mx = sphere_errors(fn)
        print(f"  {name:10s} {100 * p95:8.3f} % / {100 * mx:8.3f} %")
    print(f"{'triangles':>10} {'ours wall s':>12} {'ours cpu s':>11} {'libigl wall s':>14} "
          f"{'libigl cpu s':>13}")
    for n in args.sizes:
        V, F = grid(n)
        _, wo, co = _timed(lambda: ours(V, F))
        _, wl, cl = _timed(lambda: libigl(V, F))
        print(f"{len(F):>10} {wo:>12.2f} {co:>11.2f} {wl:>14.2f} {cl:>13.2f}")


if __name__ == "__main__":
    main()
