"""The comparison of ``ofdpath compare`` on the demo surface and the molar crown 19.stl.

Prints, per mesh, the compare table (time, length, n_cc, scallop, gouge, improvement of auto)
and the wall time of every stage of every row.

Run: .venv/bin/python bench/bench_compare.py [--meshes demo 19] [--verify-samples 200000]
Settings as docs/experiments.md: demo r 2, h 0.1, F0 35; crown r 2, h 0.1, F0 10.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
if not DATA.exists():
    DATA = Path(__file__).resolve().parents[2] / "shared" / "data"   # beside the repository


def _mesh(name: str):
    from ofdpath.surface.intake import from_arrays, load_mesh
    from ofdpath.surface.builtin import demo_surface

    if name == "demo":
        V, F = demo_surface()
        return from_arrays(V, F, name="<built-in demo surface>"), 35.0
    return load_mesh(DATA / f"{name}.stl"), 10.0


def main(argv=None) -> None:
    from ofdpath.paths.baselines import BASELINES
    from ofdpath.commands.compare import compare, table_markdown
    from ofdpath.config import PlanConfig, ToolConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="+", default=["demo", "19"])
    ap.add_argument("--strategies", nargs="+", default=list(BASELINES))
    ap.add_argument("--verify-samples", type=int, default=200_000)
    args = ap.parse_args(argv)
    for name in args.meshes:
        mesh, feed = _mesh(name)
        cfg = PlanConfig(tool=ToolConfig(radius_mm=2.0, scallop_mm=0.1, feed_mm_s=feed),
                         verify_samples=args.verify_samples)
        t0 = time.perf_counter()
        result, _, rows = compare(mesh, cfg, args.strategies)
        wall = time.perf_counter() - t0
        print(f"\n## {name}: {len(mesh.V)} vertices, {len(mesh.F)} faces, F0 {feed:g} mm/s; "
              f"pattern {result.analysis.detection.pattern}, auto = {result.program.strategy}; wall {wall:.1f} s\n")
        print(table_markdown(rows))
        stages = sorted({k for r in rows for k in r["stages_s"]})
        print("| row | wall s | " + " | ".join(stages) + " |")
        print("|---|---|" + "---|" * len(stages))
        for r in rows:
            cells = " | ".join(f"{r['stages_s'].get(k, 0.0):.2f}" for k in stages)
            print(f"| {r['strategy']} | {r['wall_s']:.2f} | {cells} |")
        best = min(rows[1:], key=lambda r: r["time_s"]) if len(rows) > 1 else None
        if best is not None:
            ratio = rows[0]["time_s"] / best["time_s"]
            print(f"\nauto / best baseline ({best['strategy']}): {ratio:.3f} "
                  f"({'within' if ratio <= 1.02 else 'MISSES'} the 1.02 bar of SPEC §5)")


if __name__ == "__main__":
    main()
