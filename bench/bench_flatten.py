"""Flattening benchmark: linear solvers for the harmonic map, then the whole stage.

Run: ``.venv/bin/python bench/bench_flatten.py [--sizes 200000 1000000] [--points 1000000]``

Table 1 compares solvers on the same interior system L_II X = -L_IB U_B (two right-hand sides)
of a height-field grid and of a sphere cap (Delaunay, irregular vertex order): scipy ``spsolve``
(SuperLU), cholespy (CHOLMOD), libigl ``min_quad_with_fixed`` on the reduced system (Eigen's
sparse Cholesky), libigl ``harmonic`` (which builds its own Laplacian) and ours,
``ofdpath.surface.cholesky`` (nested dissection + multifrontal, what ``harmonic`` uses from 20k
unknowns; its numba kernels are loaded once before timing). Table 2 times
``harmonic`` + ``SurfaceMap`` build + ``locate`` of random UV points.
"""

from __future__ import annotations

import argparse
import resource
import time

import igl
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from cholespy import CholeskySolverD, MatrixType

from ofdpath.geom import boundary_loops
from ofdpath.surface import cholesky
from ofdpath.surface.builtin import height_field, sphere_cap
from ofdpath.surface.harmonic import boundary_positions, harmonic
from ofdpath.surface.laplacian import cotan_laplacian
from ofdpath.surface.locate import SurfaceMap


def grid_mesh(n_tri: int):
    """Wavy height field with about ``n_tri`` triangles and its boundary loop (CCW)."""
    n = int(round(np.sqrt(n_tri / 2))) + 1
    V, F = height_field(lambda x, y: 3 * np.sin(x / 9) * np.cos(y / 13), (0, 100), (0, 100), n, n)
    i = np.arange(n)
    loop = np.concatenate([i[:-1], (n - 1) + n * i[:-1], n * n - 1 - i[:-1], n * (n - 1 - i[:-1])])
    return V, F, loop.astype(np.int64)


def timed(fn, *a, **k):
    """(result, wall s, cpu s of this process)."""
    t, c = time.perf_counter(), time.process_time()
    out = fn(*a, **k)
    return out, time.perf_counter() - t, time.process_time() - c


def cap_mesh(n_tri: int):
    """Sphere cap (Delaunay rings, irregular ordering) with about ``n_tri`` triangles."""
    rings = int(round(np.sqrt(n_tri / 6)))
    V, F = sphere_cap(50.0, 60.0, rings)
    return V, F, boundary_loops(F)[0]


def _tiny():
    return sp.csr_matrix(np.eye(3) * 2.0), np.zeros((3, 3))


def solver_table(sizes):
    print("Table 1: interior solve L_II X = B, 2 right-hand sides; wall / CPU seconds")
    print("(a shared machine: CPU time is the steadier figure)")
    print(f"{'mesh':>5} {'triangles':>10} {'unknowns':>9} | {'laplacian':>11} | "
          f"{'scipy spsolve':>13} | {'cholespy':>11} | {'libigl mqwf':>11} | "
          f"{'igl.harmonic':>12} | {'multifrontal':>12} | {'max |dx|':>8}")
    cholesky.factor(*_tiny())   # numba: compile or load the cache, not part of any row
    for m in sizes:
        for kind, build in (("grid", grid_mesh), ("cap", cap_mesh)):
            V, F, loop = build(m)
            n = len(V)
            L, w_lap, c_lap = timed(cotan_laplacian, V, F)
            ub = boundary_positions(V, loop)
            free = np.setdiff1d(np.arange(n), loop)
            A = L[free][:, free].tocsr()
            b = -(L[free][:, loop] @ ub)
            x_sp, w_sp, c_sp = timed(lambda: spla.spsolve(A.tocsc(), b))

            def chol():
                coo = A.tocoo()
                ch = CholeskySolverD(len(free), coo.row.astype(np.int32),
                                     coo.col.astype(np.int32), coo.data, MatrixType.COO)
                x = np.zeros_like(b)
                ch.solve(b, x)
                return x

            x_ch, w_ch, c_ch = timed(chol)
            x_mq, w_mq, c_mq = timed(igl.min_quad_with_fixed, A.tocsc(), -b,
                                     np.zeros(0, dtype=np.int64), np.zeros((0, 2)), pd=True)
            z_h, w_h, c_h = timed(igl.harmonic, V, F, loop, ub, 1)
            x_mf, w_mf, c_mf = timed(lambda: cholesky.factor(A, V[free]).solve(b))
            dx = max(np.abs(x_ch - x_sp).max(), np.abs(x_mq - x_sp).max(),
                     np.abs(z_h[free] - x_sp).max(), np.abs(x_mf - x_sp).max())
            cell = "{:>5.2f}/{:<5.2f}"
            print(f"{kind:>5} {len(F):>10} {len(free):>9} | {cell.format(w_lap, c_lap):>11} | "
                  f"{cell.format(w_sp, c_sp):>13} | {cell.format(w_ch, c_ch):>11} | "
                  f"{cell.format(w_mq, c_mq):>11} | {cell.format(w_h, c_h):>12} | "
                  f"{cell.format(w_mf, c_mf):>12} | {dx:>8.1e}",
                  flush=True)


def stage_table(sizes, n_points):
    rng = np.random.default_rng(0)
    V, F, loop = grid_mesh(20_000)
    _, t_w, _ = timed(lambda: SurfaceMap(V, F, V[:, :2], engine="numba").locate(V[:5, :2]))
    print(f"\nnumba kernels, once per process (import + cache load or compile): {t_w:.2f} s")
    print(f"Table 2: flattening stage (s); locate of {n_points} random points in the UV bbox")
    print(f"{'triangles':>10} | {'harmonic':>8} {'(cpu)':>6} {'solver':>9} {'flips':>5} | "
          f"{'SurfaceMap':>10} | {'locate':>7} {'inside %':>8} | {'total':>6} | "
          f"{'peak RSS GB':>11}")
    for m in sizes:
        V, F, loop = grid_mesh(m)
        r, t_h, c_h = timed(harmonic, V, F, loop)
        sm, t_b, _ = timed(SurfaceMap, V, F, r.uv, loops=[loop])
        q = rng.uniform(-1.0, 1.0, (n_points, 2))
        sm.locate(q[:10])                                 # numba: compile or load the cache
        (face, _), t_l, _ = timed(sm.locate, q)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
        print(f"{len(F):>10} | {t_h:>8.2f} {c_h:>6.2f} {r.solver:>9} {r.flipped:>5} | "
              f"{t_b:>10.2f} | {t_l:>7.2f} {100 * np.mean(face >= 0):>8.1f} | "
              f"{t_h + t_b + t_l:>6.2f} | {rss:>11.2f}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[200_000, 1_000_000])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--skip-solvers", action="store_true")
    a = ap.parse_args()
    if not a.skip_solvers:
        solver_table(a.sizes)
    stage_table(a.sizes, a.points)


if __name__ == "__main__":
    main()
