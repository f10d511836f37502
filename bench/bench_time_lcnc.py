"""Program time: the paper's eq 2.9, the acceleration estimate, the controller model and
LinuxCNC 2.9 itself, on the demo, crown and nefertiti programs (and the crown compare rows).

Prints per program: eq 2.9 time and time_accel (plan.json / compare.json), the model's time
(:func:`ofdpath.machine.controller_model.predict_time`) with its breakdown, LinuxCNC's time
(:func:`ofdpath.check.controller.controller_time`, skipped with --no-lcnc or when LinuxCNC is
missing), the model / LinuxCNC ratio and the model's wall time.

Run: .venv/bin/python bench/bench_time_lcnc.py --runs DIR [--compare] [--cutters] [--hold] [--no-lcnc]
DIR holds the outputs of (generated there when missing, a few minutes each)
    ofdpath demo --out DIR/d
    ofdpath plan ../shared/data/19.stl --feed 10 --tool-radius 1 --scallop 0.05 --out DIR/c
    ofdpath plan ../shared/data/nefertiti.off --fit 80 --out DIR/n
    ofdpath compare ../shared/data/19.stl --feed 10 --tool-radius 1 --scallop 0.05 --out DIR/cmp

Measured (LinuxCNC 2.9.0~pre1 uspace, K = 10; model wall time after compilation), programs of
the planner ranked by the model, --feed-mode mixed (G93 where the rotaries turn), G64 P0.005:

    program          eq2.9   accel   model    lcnc   ratio   wall
    demo             239.6   239.8   241.1   241.1  1.0000   0.1 s
    crown             71.7    77.4    76.0    76.0  1.0000   0.1 s  (iso-scallop, indexed)
    nefertiti        180.0   188.9   203.5   202.2  1.0063   0.2 s  (iso-scallop, indexed)
    crown iso-u      168.2   234.5   551.2   551.2  1.0000   0.3 s
    crown iso-v      185.3   265.2   605.4   605.4  1.0000   1.1 s
    crown iso-planar 140.2   182.9   406.7   406.7  1.0000   0.4 s
    crown sfc        122.1   146.8   273.7   273.7  1.0000   0.4 s
    crown offset     142.1   215.1   455.0   455.0  1.0000   0.7 s
    crown auto-axis-normal 109.6 195.2 466.9 466.9  1.0000   0.5 s
    crown auto-axis-min-rotation 69.8 111.2 249.5 249.5 1.0000 0.2 s
    crown auto-axis-fixed 37.3 39.0 37.1  37.1   0.9999   0.0 s  (misses the scallop bar)

Before (G94 throughout, F the contact point's eq 2.8 feed, no G64 P, ranked by eq 2.9):

    demo             239.6   239.8   240.0   240.5  0.9980
    crown             69.7   107.3   267.7   269.2  0.9944
    nefertiti        167.3   192.7   320.9   322.1  0.9962
    crown iso-u      168.3   235.5   668.3   669.9  0.9976
    crown iso-v      185.5   266.3   711.2   712.3  0.9985
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

DATA = Path(os.environ.get("OFDPATH_DATA",
                           Path(__file__).resolve().parents[2] / "shared" / "data"))

RUNS = {
    "demo": ("d", ["demo"]),
    "crown": ("c", ["plan", str(DATA / "19.stl"), "--feed", "10", "--tool-radius", "1",
                    "--scallop", "0.05"]),
    "nefertiti": ("n", ["plan", str(DATA / "nefertiti.off"), "--fit", "80"]),
}
#: With --cutters: the bull-nose programs of docs/experiments.md beside the ball's.
CUTTER_RUNS = {
    "demo bullnose:5:1": ("db", ["demo", "--tool", "bullnose:5:1"]),
    "crown bullnose:1:0.5": ("cb", ["plan", str(DATA / "19.stl"), "--tool", "bullnose:1:0.5",
                                    "--feed", "10", "--scallop", "0.05"]),
    "nefertiti bullnose:5:1": ("nb", ["plan", str(DATA / "nefertiti.off"), "--fit", "80",
                                      "--tool", "bullnose:5:1"]),
}
#: With --hold: min-rotation programs with the rotary axes turned at every point and held in
#: steps (--hold-tol, docs/experiments.md "Rotary axes held in steps").
_CROWN_MR = ["plan", str(DATA / "19.stl"), "--feed", "10", "--tool-radius", "1", "--scallop", "0.05",
             "--strategy", "iso-scallop", "--axis", "min-rotation", "--verify-samples", "50000"]
HOLD_RUNS = {
    "crown min-rotation hold 0": ("ch0", [*_CROWN_MR, "--hold-tol", "0"]),
    "crown min-rotation hold 1.5": ("ch15", [*_CROWN_MR, "--hold-tol", "1.5"]),
    "camelhead hold 0": ("mh0", ["plan", str(DATA / "camelhead.off"), "--fit", "60",
                                 "--hold-tol", "0"]),
    "camelhead hold 1.5": ("mh15", ["plan", str(DATA / "camelhead.off"), "--fit", "60"]),
}
COMPARE = ("cmp", ["compare", str(DATA / "19.stl"), "--feed", "10", "--tool-radius", "1",
                   "--scallop", "0.05"])


def _ensure(root: Path, sub: str, args: list[str], marker: str) -> Path:
    out = root / sub
    if not (out / marker).exists():
        print(f"generating {out} ...", flush=True)
        subprocess.run([sys.executable, "-m", "ofdpath", *args, "--out", str(out)], check=True,
                       stdout=subprocess.DEVNULL)
    return out


def _programs(root: Path, with_compare: bool, cutters: bool = False,
              hold: bool = False) -> list[tuple[str, Path, float, float]]:
    rows = []
    runs = {**RUNS, **(CUTTER_RUNS if cutters else {}), **(HOLD_RUNS if hold else {})}
    for name, (sub, args) in runs.items():
        out = _ensure(root, sub, args, "plan.json")
        tp = json.loads((out / "plan.json").read_text())["toolpath"]
        rows.append((name, out / "toolpath.nc", tp.get("time_eq29_s", tp["time_s"]),
                     tp["time_accel_s"]))
    if with_compare:
        out = _ensure(root, COMPARE[0], COMPARE[1], "compare.json")
        for r in json.loads((out / "compare.json").read_text()):
            nc = out / f"{r['strategy']}.nc"
            if nc.exists():
                rows.append((f"crown {r['strategy']}", nc, r.get("time_eq29_s", r["time_s"]),
                             r["time_accel_s"]))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--compare", action="store_true", help="also the crown compare rows")
    ap.add_argument("--no-lcnc", action="store_true", help="skip LinuxCNC")
    ap.add_argument("--cutters", action="store_true",
                    help="also the bull-nose programs (demo, crown, nefertiti)")
    ap.add_argument("--hold", action="store_true",
                    help="also min-rotation programs with and without --hold-tol (crown, camelhead)")
    a = ap.parse_args()
    from ofdpath.check.controller import controller_time, linuxcnc_missing, program_start
    from ofdpath.machine.controller_model import predict_time

    lcnc = not a.no_lcnc and linuxcnc_missing() is None
    predict_time("G1 X1 F600\nM2\n")  # compile the kernels outside the timings
    print(f"{'program':28s} {'eq2.9':>8s} {'accel':>8s} {'model':>8s} {'lcnc':>8s} "
          f"{'ratio':>7s} {'wall':>6s}   model breakdown (rapid / rotary / xyz s)", flush=True)
    for name, nc, t29, tacc in _programs(a.runs, a.compare, a.cutters, a.hold):
        text = nc.read_text()
        t0 = time.perf_counter()
        m = predict_time(text)
        wall = time.perf_counter() - t0
        # From the point above the first descent, as the model and eq 2.9 count.
        lt = controller_time(text, start=program_start(text)).time_s if lcnc else float("nan")
        print(f"{name:28s} {t29:8.1f} {tacc:8.1f} {m.time_s:8.1f} {lt:8.1f} "
              f"{m.time_s / lt:7.4f} {wall:6.2f}   {m.rapid_s:.1f} / {m.rotary_s:.1f} / "
              f"{m.xyz_s:.1f}  ({m.blocks} blocks, {m.arcs} arcs)", flush=True)


if __name__ == "__main__":
    main()
