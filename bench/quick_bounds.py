"""The full / quick time ratios behind ``ofdpath.plan.planner.QUICK_FLOOR``.

Plans the shared meshes (demo, crown 19.stl --feed 10, nefertiti.off --fit 80,
inspired_mesh.obj --fit 80; ``--freeform N`` adds bench_plan.py's height field of N
triangles) with ``auto``, every bound at 0 so that every finalist and the other axis modes
are planned in full, and prints for each the quick estimate, the full time and their ratio,
then the smallest ratio per axis mode. The floors in the planner are these minima less a
safety margin; run this again after a change to the quick estimate or to the full stages.

Run: ``python bench/quick_bounds.py [--freeform 200000] [--jobs 2]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

DATA = Path(os.environ.get("OFDPATH_DATA")
            or Path(__file__).resolve().parents[2] / "shared" / "data")
RUNS = {
    "demo": ["demo"],
    "crown": ["plan", str(DATA / "19.stl"), "--feed", "10"],
    "nefertiti": ["plan", str(DATA / "nefertiti.off"), "--fit", "80"],
    "inspired": ["plan", str(DATA / "inspired_mesh.obj"), "--fit", "80"],
}


def child(args: list[str], trace: str) -> None:
    """Run the CLI with the bounds at 0, every full and quick realise of choose() logged."""
    import runpy

    import ofdpath.plan.planner as planner

    for k in planner.QUICK_FLOOR:
        planner.QUICK_FLOOR[k] = 0.0
    orig = planner.realise
    out = open(trace, "w")

    def traced(analysis, tp, strategy, alpha, stage, **kw):
        p = orig(analysis, tp, strategy, alpha, stage, **kw)
        out.write(json.dumps({"strategy": strategy, "alpha": alpha, "axis": p.axes.mode,
                              "quick": bool(kw.get("quick")), "time_s": p.time_s,
                              "tracks": id(tp)}) + "\n")
        out.flush()
        return p

    planner.realise = traced
    sys.argv = ["ofdpath", *args]
    runpy.run_module("ofdpath", run_name="__main__")


def pairs(trace: Path) -> list[tuple[str, str, float, float]]:
    """(strategy, axis mode, quick s, full s) of every program planned both ways."""
    rows = [json.loads(line) for line in trace.read_text().splitlines()]
    quick = {(r["tracks"], r["axis"]): r for r in rows if r["quick"]}
    out = []
    for r in rows:
        q = quick.get((r["tracks"], r["axis"]))
        if not r["quick"] and q is not None:
            out.append((r["strategy"], r["axis"], q["time_s"], r["time_s"]))
    return out


def main() -> None:
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        child(sys.argv[3:], sys.argv[2])
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--freeform", type=int, help="add bench_plan.py's height field of N faces")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        runs = dict(RUNS)
        if args.freeform:
            sys.path.insert(0, str(Path(__file__).parent))
            from bench_plan import freeform, write_stl

            stl = Path(tmp) / f"freeform-{args.freeform}.stl"
            write_stl(*freeform(args.freeform), stl)
            runs[f"freeform {args.freeform}"] = ["plan", str(stl)]

        def run(item):
            name, a = item
            trace = Path(tmp) / f"{name.replace(' ', '_')}.jsonl"
            cmd = [sys.executable, __file__, "--child", str(trace), *a,
                   "--out", str(Path(tmp) / name.replace(" ", "_")), "--quiet"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise SystemExit(f"{name}: {' '.join(a)} failed: {proc.stderr.strip()[-2000:]}")
            return name, pairs(trace)

        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            results = list(pool.map(run, runs.items()))
    lows: dict[str, float] = {}
    for name, rows in results:
        for strategy, axis, q, f in rows:
            print(f"{name:18s} {strategy:12s} {axis:13s} quick {q:9.2f} s  full {f:9.2f} s  "
                  f"full/quick {f / q:.4f}")
            lows[axis] = min(lows.get(axis, float("inf")), f / q)
    print("smallest full/quick per axis mode: "
          + "  ".join(f"{k} {v:.4f}" for k, v in sorted(lows.items())))


if __name__ == "__main__":
    main()
