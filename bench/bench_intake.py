"""Benchmark: intake, curvature, flattening and point location on height fields.

For each size a freeform height field over 100 x 100 mm is written as binary STL (a triangle
soup, as CAD exports it) in a temporary directory; a fresh Python process then runs, and
times, each stage:

- read       parse the binary STL (3 soup vertices per triangle)
- intake     weld, clean, manifold/component/winding checks, orientation, boundary loops,
             vertex normals
- curvature  ``curvature.principal_curvature``
- flatten    ``harmonic.harmonic`` (cotangent weights, boundary on the circle)
- locate     ``locate.SurfaceMap`` build + ``to_3d`` of 1M random UV points in the disk

Peak memory is the process's ``ru_maxrss`` (the whole process, Python included), read after
the flattening and at the end. Target (issue 2): 1M triangles through read + intake +
curvature + flatten in <= 10 s with <= 3 GB peak; locating 1M points <= 1 s.

Usage::

    .venv/bin/python bench/bench_intake.py [--sizes 20000 200000 1000000 2000000]
                                           [--points N] [--verbose]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ofdpath.surface import builtin as surfaces
from ofdpath.surface.curvature import principal_curvature
from ofdpath.surface.harmonic import harmonic
from ofdpath.surface.intake import Mesh, from_arrays
from ofdpath.surface.locate import SurfaceMap
from ofdpath.surface.read import read_file, write_stl


def _grid_for(triangles: int) -> int:
    """Vertices per side of a square grid with about ``triangles`` triangles."""
    return int(round(math.sqrt(triangles / 2))) + 1


def _generate(path: str, n: int) -> None:
    def z(x, y):
        return 5.0 * np.sin(x / 15.0) * np.cos(y / 20.0) + 0.002 * x * y

    V, F = surfaces.height_field(z, (0.0, 100.0), (0.0, 100.0), n, n)
    write_stl(Mesh(V, F, path), path)


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


class _Clock:
    """Wall and CPU seconds (all threads of the process) of each stage."""

    def __init__(self, out: dict) -> None:
        self.out = out

    def __call__(self, name: str):
        @contextlib.contextmanager
        def stage():
            w, c = time.perf_counter(), time.process_time()
            yield
            self.out[name] = time.perf_counter() - w
            self.out[name + "_cpu"] = time.process_time() - c

        return stage()


def _run(path: str, points: int) -> dict:
    out: dict = {}
    clock = _Clock(out)
    name = os.path.basename(path)
    with clock("read"):
        V, F, fmt = read_file(Path(path), name)
    with clock("intake"):
        m = from_arrays(V, F, name=name)
        loops = m.boundary_loops
        N = m.vertex_normals
    del V, F
    out.update(vertices=len(m.V), faces=len(m.F))
    with clock("curvature"):
        c = principal_curvature(m.V, m.F, N)
    del c
    with clock("flatten"):
        fl = harmonic(m.V, m.F, loops[0], boundary="circle")
    out["flipped"] = int(fl.flipped)
    out["solver"] = fl.solver
    out["rss_pipeline_mb"] = _rss_mb()
    rng = np.random.default_rng(1)
    r = 0.99 * np.sqrt(rng.random(points))
    a = 2 * np.pi * rng.random(points)
    uv = np.column_stack([r * np.cos(a), r * np.sin(a)])
    with clock("map_build"):
        smap = SurfaceMap(m.V, m.F, fl.uv, N, loops=loops)
    with clock("locate"):
        P, face, bary, inside = smap.to_3d(uv)
    out["inside"] = float(inside.mean())
    out["rss_peak_mb"] = _rss_mb()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[20_000, 200_000, 1_000_000, 2_000_000],
                    help="approximate triangle counts")
    ap.add_argument("--points", type=int, default=1_000_000, help="UV points to locate")
    ap.add_argument("--verbose", action="store_true", help="also print every measured figure")
    ap.add_argument("--child", nargs=2, metavar=("MODE", "PATH"), help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        mode, path = args.child
        if mode == "gen":
            _generate(path, args.n)
        else:
            print(json.dumps(_run(path, args.points)))
        return 0

    stages = ("read", "intake", "curvature", "flatten")
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs "
          "(wall times grow with other load; CPU times less so)")
    print(f"{'triangles':>10} {'read s':>7} {'intake s':>8} {'curv s':>7} {'flat s':>7} "
          f"{'total s':>8} {'(cpu s)':>8} {'map s':>6} {'loc s':>6} {'RSS MB':>7} "
          f"{'peak MB':>7}  solver")
    with tempfile.TemporaryDirectory(prefix="ofdpath-bench-") as tmp:
        for size in args.sizes:
            n = _grid_for(size)
            path = os.path.join(tmp, f"hf_{size}.stl")
            subprocess.run([sys.executable, __file__, "--child", "gen", path, "--n", str(n)],
                           check=True)
            res = subprocess.run([sys.executable, __file__, "--child", "run", path,
                                  "--points", str(args.points)],
                                 check=True, capture_output=True, text=True)
            r = json.loads(res.stdout.strip().splitlines()[-1])
            os.unlink(path)
            r["total"] = sum(r.get(k, 0.0) for k in stages)
            r["total_cpu"] = sum(r.get(k + "_cpu", 0.0) for k in stages)

            def f(k, w, p=2):
                v = r.get(k)
                return f"{'-':>{w}}" if v is None else f"{v:>{w}.{p}f}"

            print(f"{r['faces']:>10} {f('read', 7)} {f('intake', 8)} {f('curvature', 7)} "
                  f"{f('flatten', 7)} {f('total', 8)} {f('total_cpu', 8)} {f('map_build', 6)} "
                  f"{f('locate', 6)} {f('rss_pipeline_mb', 7, 0)} {f('rss_peak_mb', 7, 0)}  "
                  f"{r.get('solver', '')}", flush=True)
            if args.verbose:
                print("   ", json.dumps({k: round(v, 3) if isinstance(v, float) else v
                                         for k, v in r.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
