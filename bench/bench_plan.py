"""End-to-end `ofdpath plan` on generated height fields: wall time against the floor, stage
timings, peak memory and the growth with size.

Usage: python bench/bench_plan.py [--surface freeform|demo] [--sizes 20000 200000 1000000
       2000000] [--no-verify] [--profile DIR] [--tool SHAPE:R[:RC] ...]

The default surface is the freeform height field of issue 20: 100 x 100 mm,
z = 8 sin(x/9) cos(y/13) + 0.002 (x - 50)^2 (``demo`` is the old demo-like field). For every
size the mesh is written as a binary STL, then two child processes run, one after the other:

* the floor: read the STL, the cotangent Laplacian, one harmonic solve (circle boundary) with
  SciPy's SuperLU, the least any planner that flattens the surface must pay;
* ``ofdpath plan FILE.stl`` with the default tool and options.

Each child is waited for with ``os.wait4``, whose resource use is that child's (with the
worker processes it forked and waited for): its CPU time and its own peak resident set
(ru_maxrss); the memory of the plan and its workers together is their summed proportional set
size (shared pages counted once), sampled every 0.2 s. Printed per size: the wall times, their
ratio, the plan's CPU share, the peak memory of both, the stage timings of plan.json (summed
over the workers, so they may add up to more than the wall time) and the strategy kept; then the growth exponents ``log(t2/t1) / log(n2/n1)`` of plan and floor between
successive sizes and from the smallest size >= 200k to the largest.
``--profile DIR`` runs the plan children under cProfile (DIR/plan-<size>.prof).

``--tool ball:2 --tool bullnose:5:1`` plans each size once per cutter (``plan --tool``), one
child after the other, and prints each cutter's plan time as a ratio of the first's (issue 18:
a bull-nose plan at most 1.5 x the ball's on the 200k mesh), with the load average of the
machine (1 min, from ``os.getloadavg``) at the start and end of each child: on a shared
machine the wall times follow the other processes' load.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ofdpath.surface.builtin import grid_faces


def freeform(n_faces: int):
    """Issue 20's freeform height field with about ``n_faces`` triangles."""
    n = int(round(np.sqrt(n_faces / 2.0))) + 1
    x = np.linspace(0.0, 100.0, n)
    X, Y = np.meshgrid(x, x, indexing="xy")
    Z = 8.0 * np.sin(X / 9.0) * np.cos(Y / 13.0) + 0.002 * (X - 50.0) ** 2
    return np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]), grid_faces(n, n)


def demo_like(n_faces: int):
    n = int(round(np.sqrt(n_faces / 2.0))) + 1
    a = np.radians(30.0)
    x = np.linspace(0, 100, n)
    X, Y = np.meshgrid(x, x, indexing="xy")
    u = (X - 50) * np.cos(a) + (Y - 50) * np.sin(a)
    v = -(X - 50) * np.sin(a) + (Y - 50) * np.cos(a)
    Z = 0.004 * v**2 + 2.0 * np.sin(u / 18.0)
    return np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]), grid_faces(n, n)


SURFACES = {"freeform": freeform, "demo": demo_like}


def write_stl(V: np.ndarray, F: np.ndarray, path: Path) -> None:
    rec = np.zeros(len(F), dtype=[("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    T = V[F]
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    rec["normal"] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    rec["v"] = T
    with open(path, "wb") as fh:
        fh.write(b"bench_plan freeform".ljust(80, b" "))
        fh.write(np.uint32(len(F)).tobytes())
        fh.write(rec.tobytes())


def floor_child(path: str) -> None:
    """Read + cotangent Laplacian + one harmonic solve with SciPy; prints the seconds."""
    import scipy.sparse.linalg as spla

    from ofdpath.surface.harmonic import boundary_positions
    from ofdpath.surface.intake import load_mesh
    from ofdpath.surface.laplacian import cotan_laplacian, dirichlet_system

    t0 = time.perf_counter()
    mesh = load_mesh(Path(path))
    V, F = mesh.V, mesh.F
    L = cotan_laplacian(V, F)
    loop = mesh.boundary_loops[0]
    fixed_uv = boundary_positions(V, loop, boundary="circle")
    free = np.setdiff1d(np.arange(len(V)), loop)
    A, rhs = dirichlet_system(L, loop, fixed_uv, free)
    X = spla.spsolve(A.tocsc(), rhs)
    assert np.all(np.isfinite(X))
    print(json.dumps({"floor_s": time.perf_counter() - t0}))


def _tree_pss_mb(pid: int) -> float:
    """The proportional set size (MB) of process ``pid`` and all its descendants: the memory
    the plan and its forked workers hold together, pages they share counted once."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/smaps_rollup") as fh:
                for line in fh:
                    if line.startswith("Pss:"):
                        total += float(line.split()[1]) / 1024.0
                        break
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as fh:
                    todo.extend(int(c) for c in fh.read().split())
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return total


def run_child(cmd: list[str]) -> tuple[float, float, float, float, str]:
    """(wall s, CPU s, peak RSS MB of the child itself, peak PSS MB of the child and its
    workers together (sampled every 0.2 s), stdout) of one child process. The CPU seconds
    include the workers the child waited for."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True)
        peak_tree = 0.0
        while True:
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            peak_tree = max(peak_tree, _tree_pss_mb(proc.pid))
            time.sleep(0.2)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}): {err.read()[-2000:]}")
        peak = ru.ru_maxrss / 1024.0
        return wall, ru.ru_utime + ru.ru_stime, peak, max(peak_tree, peak), out.read()


def exponent(n1: float, t1: float, n2: float, t2: float) -> float:
    return math.log(t2 / t1) / math.log(n2 / n1)


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--floor-child":
        floor_child(sys.argv[2])
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--surface", choices=sorted(SURFACES), default="freeform")
    ap.add_argument("--sizes", type=int, nargs="+",
                    default=[20_000, 200_000, 1_000_000, 2_000_000])
    ap.add_argument("--no-verify", action="store_true")
    ap.add_argument("--profile", metavar="DIR", help="run the plan children under cProfile")
    ap.add_argument("--keep", metavar="DIR", help="keep the meshes and plan outputs in DIR")
    ap.add_argument("--tool", action="append", metavar="SHAPE:R[:RC]",
                    help="plan with this cutter (repeat: one plan per cutter, timed against "
                         "the first; default: plan's default tool)")
    args = ap.parse_args()
    tools = args.tool or [None]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.keep or tmp)
        work.mkdir(parents=True, exist_ok=True)
        for size in args.sizes:
            V, F = SURFACES[args.surface](size)
            stl = work / f"{args.surface}-{len(F)}.stl"
            write_stl(V, F, stl)
            del V
            fw, fcpu, fpeak, _, fout = run_child([sys.executable, __file__, "--floor-child", str(stl)])
            floor_s = json.loads(fout.strip().splitlines()[-1])["floor_s"]
            walls: list[tuple[str, float, float]] = []
            for tool in tools:
                name = tool or "default"
                tag = "" if tool is None else "-" + tool.replace(":", "-")
                out = work / f"plan-{len(F)}{tag}"
                cmd = [sys.executable]
                if args.profile:
                    Path(args.profile).mkdir(parents=True, exist_ok=True)
                    cmd += ["-m", "cProfile", "-o",
                            str(Path(args.profile) / f"plan-{len(F)}{tag}.prof")]
                cmd += ["-m", "ofdpath", "plan", str(stl), "--out", str(out), "--quiet"]
                if tool is not None:
                    cmd += ["--tool", tool]
                if args.no_verify:
                    cmd.append("--no-verify")
                load0 = os.getloadavg()[0]
                wall, cpu, peak, peak_all, _ = run_child(cmd)
                load1 = os.getloadavg()[0]
                walls.append((name, wall, cpu))
                summary = json.loads((out / "plan.json").read_text())
                st = summary.get("timings_s", {})
                tp = summary.get("toolpath", {})
                if tool is tools[0]:
                    rows.append((len(F), wall, floor_s))
                # On a shared machine the wall times follow the other processes' load; the CPU
                # seconds of both children (the plan's on every core it used) say what each cost.
                print(f"{len(F):>9} faces  {'' if tool is None else tool + '  '}plan {wall:7.1f} s  "
                      f"floor {floor_s:6.2f} s (child "
                      f"{fw:.1f} s)  ratio {wall / floor_s:5.2f}  CPU {100 * cpu / wall:4.0f} %  "
                      f"CPU s plan {cpu:.1f} floor child {fcpu:.1f}  "
                      f"peak {peak:6.0f} MB (with its workers {peak_all:.0f} MB; floor "
                      f"{fpeak:.0f} MB)  {summary.get('strategy')} "
                      f"n_cc {tp.get('n_cc')}  machine time {tp.get('time_s')} s  "
                      f"load {load0:.2f} -> {load1:.2f}", flush=True)
                print("           " + "  ".join(f"{k} {v:.2f}" for k, v in
                                                sorted(st.items(), key=lambda kv: -kv[1])),
                      flush=True)
            for name, wall, cpu in walls[1:]:
                print(f"{len(F):>9} faces  {name} / {walls[0][0]}: wall {wall / walls[0][1]:.2f} x"
                      f"  CPU {cpu / walls[0][2]:.2f} x", flush=True)
    if len(rows) >= 2:
        print("growth exponents (plan, floor):")
        for (n1, t1, f1), (n2, t2, f2) in zip(rows, rows[1:]):
            print(f"  {n1:>9} -> {n2:>9}  plan {exponent(n1, t1, n2, t2):.2f}  "
                  f"floor {exponent(n1, f1, n2, f2):.2f}")
        big = [r for r in rows if r[0] >= 190_000]
        if len(big) >= 2 and big[-1][0] > big[0][0]:
            (n1, t1, f1), (n2, t2, f2) = big[0], big[-1]
            print(f"  {n1:>9} -> {n2:>9}  plan {exponent(n1, t1, n2, t2):.2f}  "
                  f"floor {exponent(n1, f1, n2, f2):.2f}")


if __name__ == "__main__":
    main()
