"""Region decomposition on a trough-and-dome surface (100 x 60 mm): regions found, time of
segment + plan_regions, and the region program against the single-strategy auto program
(eq 2.9 machining time, scallop and gouge from the simulation).

Run: .venv/bin/python bench/bench_regions.py
"""

from __future__ import annotations

import time

import numpy as np

from ofdpath.config import PlanConfig
from ofdpath.field.regions import segment
from ofdpath.paths.regions import plan_regions
from ofdpath.plan.planner import plan, prepare
from ofdpath.plan.realise import realise
from ofdpath.plan.stages import StageTimer
from ofdpath.surface import builtin as surfaces
from ofdpath.surface.intake import from_arrays


def trough_dome(x, y):
    s = np.clip((x + 5.0) / 10.0, 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    return (1.0 - s) * 0.01 * (x + 25.0) ** 2 + s * (16.25 - 0.5 * np.sqrt((x - 25.0) ** 2 + y ** 2 + 25.0))


def main() -> None:
    V, F = surfaces.height_field(trough_dome, (-50.0, 50.0), (-30.0, 30.0), 101, 61)
    raw = from_arrays(V, F, name="trough-dome")
    cfg = PlanConfig(verify_samples=50_000)
    res = prepare(raw, cfg)
    print(f"mesh {len(V)} vertices, {len(F)} faces; whole-field pattern {res.detection.pattern}")
    t0 = time.perf_counter()
    regs = segment(res.field, res.detection)
    t1 = time.perf_counter()
    tp = plan_regions(res, regs)
    t2 = time.perf_counter()
    print(f"segment {t1 - t0:.3f} s, plan_regions {t2 - t1:.3f} s, {len(regs)} regions:")
    for r, info in zip(regs, sorted(tp.meta["regions"], key=lambda d: -d["area_frac"])):
        a = f" alpha {r.alpha_deg:.1f}" if r.alpha_deg is not None else ""
        c = f" centre ({r.centre_uv[0]:.3f}, {r.centre_uv[1]:.3f})" if r.centre_uv else ""
        print(f"  {r.pattern:6s} area {100 * r.area_frac:5.1f} %{a}{c} -> {info['strategy']}, "
              f"{info['faces']} faces (+{info['faces_planned'] - info['faces']} band), "
              f"{info['tracks']} tracks")
    t3 = time.perf_counter()
    prog = realise(res, tp, "regions", None, StageTimer(), verify=True)
    t4 = time.perf_counter()
    print(f"realise + verify regions {t4 - t3:.1f} s")
    t5 = time.perf_counter()
    auto = plan(raw, cfg)
    t6 = time.perf_counter()
    print(f"plan auto {t6 - t5:.1f} s")
    rows = [prog.row(), auto.program.row()]
    keys = ("strategy", "angle_deg", "n_cc", "n_tracks", "length_mm", "time_s", "retracts",
            "max_scallop_mm", "scallop_ok_fraction", "max_gouge_mm")
    print(" | ".join(keys))
    for row in rows:
        print(" | ".join(str(row.get(k)) for k in keys))
    tr, ta = rows[0]["time_s"], rows[1]["time_s"]
    print(f"regions vs auto ({rows[1]['strategy']}): {100 * (ta - tr) / ta:+.1f} % time "
          f"({'regions faster' if tr < ta else 'auto faster'})")


if __name__ == "__main__":
    main()
