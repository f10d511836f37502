"""Level-set contouring: our marching triangles (``baselines.level_contours``) against
matplotlib's ``tricontour``, on the flattened demo-like height field of ``bench_plan.py``.

Run: ``.venv/bin/python bench/bench_contours.py [--sizes 20000 200000 1000000] [--levels 80]``

Per size: the wall time of one call of each (ours after a first call that builds the edge
table and compiles the chaining walk, as in a plan, which contours several candidates on
one map), the number of polylines of each, and the largest distance from one of our points
to the nearest of tricontour's.
"""

from __future__ import annotations

import argparse
import time

import matplotlib.tri as mtri
import numpy as np
from matplotlib.figure import Figure
from scipy.spatial import cKDTree

from ofdpath.paths.baselines import level_contours
from ofdpath.surface.locate import SurfaceMap
from ofdpath.surface.harmonic import harmonic
from ofdpath.surface.intake import from_arrays

from bench_plan import demo_like


def tricontour(smap, phi, levels):
    tri = mtri.Triangulation(smap.UV[:, 0], smap.UV[:, 1], smap.F)
    cs = Figure().add_subplot().tricontour(tri, phi, levels=levels)
    out = []
    for path in cs.get_paths():
        v, codes = np.asarray(path.vertices), path.codes
        if codes is None:
            codes = np.full(len(v), 2, np.uint8)
            codes[:1] = 1
        start = np.flatnonzero(codes == 1)
        out.append([v[a:b] for a, b in zip(start, np.append(start[1:], len(v))) if b - a >= 2])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[20_000, 200_000, 1_000_000])
    ap.add_argument("--levels", type=int, default=80)
    args = ap.parse_args()
    print("| triangles | levels | ours s | tricontour s | polylines ours / tricontour | max point distance |")
    print("|---|---|---|---|---|---|")
    for size in args.sizes:
        mesh = from_arrays(*demo_like(size), name=f"demo-{size}")
        V, F = mesh.V, mesh.F
        fl = harmonic(V, F, mesh.boundary_loops[0], boundary="circle")
        smap = SurfaceMap(V, F, fl.uv, mesh.vertex_normals, loops=mesh.boundary_loops)
        phi = smap.V @ np.array([np.cos(0.5), np.sin(0.5), 0.0])
        levels = np.linspace(phi.min(), phi.max(), args.levels + 2)[1:-1]
        level_contours(smap, phi + 1.0, levels + 1.0)       # edge table, compiled walk
        t0 = time.perf_counter()
        ours = level_contours(smap, phi, levels)
        t1 = time.perf_counter()
        ref = tricontour(smap, phi, levels)
        t2 = time.perf_counter()
        a = np.vstack([p for ps in ours for p in ps])
        b = np.vstack([p for ps in ref for p in ps])
        d = float(cKDTree(b).query(a)[0].max())
        print(f"| {len(F)} | {len(levels)} | {t1 - t0:.3f} | {t2 - t1:.3f} | "
              f"{sum(map(len, ours))} / {sum(map(len, ref))} | {d:.1e} |", flush=True)


if __name__ == "__main__":
    main()
