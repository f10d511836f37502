"""Iso-scallop rings: fast marching, the weighted distance and the whole track stage.

Run: ``.venv/bin/python bench/bench_isoscallop.py [--sizes 20000 200000 1000000]``

On the demo-like height field of ``bench_plan.py`` at each size: ``weighted_distance`` from the
boundary (plain, cost 1; the kernel compiled before timing), its error against the exact
geodesic distance to the boundary of a sphere cap of the same size (R 50 mm, 60°, whose
~52 mm-deep rings converge on the pole),
``isoscallop_phi`` (two solves and the strip widths in 8 + 1 directions) and
``isoscallop_tracks`` (level sets, ordering, linking).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ofdpath.paths import isoscallop as S
from ofdpath.config import ToolConfig
from ofdpath.surface.curvature import principal_curvature
from ofdpath.surface.locate import SurfaceMap
from ofdpath.surface.harmonic import harmonic
from ofdpath.surface.intake import from_arrays
from ofdpath.surface.builtin import sphere_cap
from ofdpath.paths.width import WidthModel

from bench_plan import demo_like


def cap_error(n_faces: int) -> tuple[float, float]:
    """Largest and mean |d - exact| (mm) of the distance to the boundary of a sphere cap
    (R 50 mm, 60 deg) with about ``n_faces`` triangles: exactly R (θ_max - θ)."""
    R, half = 50.0, np.radians(60.0)
    V, F = sphere_cap(radius=R, half_angle_deg=60.0, n_rings=max(int(np.sqrt(n_faces / 6.0)), 4))
    P = V - np.array([0.0, 0.0, V[:, 2].max() - R])
    theta = np.arccos(np.clip(P[:, 2] / np.linalg.norm(P, axis=1), -1, 1))
    exact = R * (half - theta)
    b = np.flatnonzero(exact < 1e-9)
    err = np.abs(S.weighted_distance(V, F, b) - exact)
    return float(err.max()), float(err.mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[20_000, 200_000, 1_000_000])
    args = ap.parse_args()
    tool = ToolConfig(radius_mm=2.0, scallop_mm=0.1)
    V0, F0 = demo_like(2000)
    S.weighted_distance(V0, F0, [0])                     # compile the kernel once
    print("| triangles | fmm s | cap error max / mean mm | phi s (2 solves + widths) | tracks s | rings | length mm |")
    print("|---|---|---|---|---|---|---|")
    for size in args.sizes:
        mesh = from_arrays(*demo_like(size), name=f"demo-{size}")
        V, F, N = mesh.V, mesh.F, mesh.vertex_normals
        loop = mesh.boundary_loops[0]
        t = time.perf_counter()
        S.weighted_distance(V, F, loop)
        t_fmm = time.perf_counter() - t
        emax, emean = cap_error(size)
        fl = harmonic(V, F, loop, boundary="circle")
        curv = principal_curvature(V, F, N)
        smap = SurfaceMap(V, F, fl.uv, N, loops=mesh.boundary_loops)
        width = WidthModel(tool, curv, F)
        t = time.perf_counter()
        S.isoscallop_phi(smap, width)
        t_phi = time.perf_counter() - t
        t = time.perf_counter()
        tp = S.isoscallop_tracks(smap, width)
        t_tr = time.perf_counter() - t
        print(f"| {len(F)} | {t_fmm:.2f} | {emax:.3f} / {emean:.3f} | {t_phi:.2f} | {t_tr:.2f} | {tp.n_tracks} "
              f"| {tp.length_mm:.0f} |")


if __name__ == "__main__":
    main()
