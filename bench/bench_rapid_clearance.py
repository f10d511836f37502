"""How close the rapids of real programs come to the whole surface (held-out wavy height field).

Plans z = 3 sin(x/4) cos(y/5) on 40 x 40 mm (a surface no test plans otherwise) with each
strategy, and measures every rapid (G0) of each program with the verifier's own simulation
(:func:`ofdpath.check.verify.rapid_clearance`: the ball and the shank moved joint-linearly,
exact distances to every triangle, past the lift-off of a retract). Prints per program the
number of rapids, the least clearance, the move (line) where it happens and what kind of rapid
that is; the README states the guaranteed value (``ofdpath.machine.cutter.RAPID_CLEARANCE_MM``).

Run: .venv/bin/python bench/bench_rapid_clearance.py [--strategies zigzag contour ...]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

STRATEGIES = ("auto", "zigzag", "contour", "spiral", "radial", "iso-u", "iso-v", "iso-planar",
              "sfc", "offset", "iso-scallop")


def wavy_field(n: int = 81):
    from ofdpath.surface import builtin as surfaces
    from ofdpath.surface.intake import from_arrays

    V, F = surfaces.height_field(lambda x, y: 3 * np.sin(x / 4) * np.cos(y / 5),
                                 (-20, 20), (-20, 20), n, n)
    return from_arrays(V, F, name="wavy")


def kind_of(moves, i: int) -> str:
    """What rapid move ``i`` is in the writer's layout."""
    j = moves.joints
    if i + 1 < len(j) and not moves.rapid[i + 1]:
        return "approach (down to 2 mm above the next point)"
    if i > 0 and not moves.rapid[i - 1]:
        return "retract (up from the point left)"
    return "traverse (over to the next point)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strategies", nargs="+", default=list(STRATEGIES))
    ap.add_argument("--samples", type=int, default=20000, help="verify samples of each plan")
    ap.add_argument("--tool-radius", type=float, default=2.0)
    args = ap.parse_args()

    from ofdpath.check.verify import rapid_clearance
    from ofdpath.config import PlanConfig, ToolConfig
    from ofdpath.machine.gcode import read_program
    from ofdpath.plan import plan

    mesh = wavy_field()
    worst = np.inf
    print(f"{'strategy':<12} {'kept':<12} {'rapids':>6} {'least mm':>9} {'line':>6}  kind")
    for s in args.strategies:
        t0 = time.perf_counter()
        res = plan(mesh, PlanConfig(tool=ToolConfig(radius_mm=args.tool_radius), strategy=s,
                                    verify_samples=args.samples))
        prog = res.program
        machine = res.analysis.machine
        moves = read_program(prog.gcode, machine)
        clear = rapid_clearance(res.analysis.mesh, moves, tool=res.analysis.config.tool,
                                machine=machine, part=res.analysis.part)
        rap = np.flatnonzero(moves.rapid)
        i = int(rap[np.nanargmin(clear[rap])])
        worst = min(worst, float(clear[i]))
        print(f"{s:<12} {prog.strategy:<12} {len(rap):>6} {clear[i]:>9.4f} {moves.line[i]:>6}  "
              f"{kind_of(moves, i)}   ({time.perf_counter() - t0:.1f} s)")
    print(f"least clearance of any rapid of any program: {worst:.4f} mm")


if __name__ == "__main__":
    main()
