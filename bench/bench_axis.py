"""Tool-axis modes compared: machine time (eq 2.9 and with accelerations), verifier gouge and
scallop, max tilt from the normal, rotary travel.

Runs ``plan.realise.realise`` (tool axes -> cutter location -> kinematics with the kinematic-error
refinement -> time -> G-code -> verify) on the tracks of an auto plan, for every axis mode, on
the demo surface and, when present, on the shared meshes:

    .venv/bin/python bench/bench_axis.py [--samples 200000] [--only demo|19|nefertiti]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"   # beside the repository


def stages_after_tracks(plan_result, mode: str, *, axis_kw: dict | None = None, samples: int = 200_000,
                        verify: bool = True) -> dict:
    """``plan.realise.realise`` of the plan's tracks with one axis mode; figures as a dict.

    ``axis_kw`` overrides axis fields of the plan's config (e.g. ``max_tilt_deg``).
    """
    from ofdpath.plan.stages import StageTimer as _Stages
    from ofdpath.plan.realise import realise

    kept = plan_result.program
    cfg = dataclasses.replace(plan_result.analysis.config, verify_samples=samples, **(axis_kw or {}))
    analysis = dataclasses.replace(plan_result.analysis, config=cfg)
    timings: dict = {}
    prog = realise(analysis, kept.toolpath, kept.strategy, kept.alpha_deg, _Stages(timings, None),
                   verify=verify, axis_mode=mode)
    j, normal, axis = prog.joints, prog.normal, prog.axis
    out = {
        "mode": mode, "n_cc": int(len(prog.cc)),
        "unreachable": prog.n_dropped, "retracts": int(np.sum(prog.link == 2)),
        "length_mm": prog.timing.length_mm,
        "time_s": prog.timing.time_s, "time_accel_s": prog.timing.time_accel_s,
        "max_tilt_deg": float(np.degrees(np.arccos(np.clip(np.sum(axis * normal, 1), -1, 1))).max()),
        "max_abs_a_deg": float(np.abs(j[:, 3]).max()),
        "a_travel_deg": float(np.abs(np.diff(j[:, 3])).sum()),
        "c_travel_deg": float(np.abs(np.diff(j[:, 4])).sum()),
        "t_axis_s": timings.get("tool_axis", 0.0), "t_kin_s": timings.get("kinematics", 0.0),
        "program": prog.gcode,
    }
    if verify:
        v = prog.verify
        out.update(max_gouge_mm=v.max_gouge_mm, max_scallop_mm=v.max_scallop_mm,
                   scallop_ok=v.scallop_ok_fraction, reachable=v.reachable_fraction,
                   uncut=v.uncut_fraction)
    return out


def tracks_only(mesh, **plan_kw):
    """The pipeline up to the tracks (a normal-axis plan without verification)."""
    from ofdpath.config import PlanConfig
    from ofdpath.plan import plan

    return plan(mesh, PlanConfig(verify=False, **plan_kw))  # .program.toolpath: the chosen tracks


def _meshes(only: str | None):
    from ofdpath.surface.intake import from_arrays, load_mesh
    from ofdpath.surface.builtin import demo_surface

    if only in (None, "demo"):
        V, F = demo_surface()
        yield "demo", from_arrays(V, F, name="demo"), {}
    for key, fname, kw, tool in (("19", "19.stl", {}, {"feed_mm_s": 10.0}),
                                 ("nefertiti", "nefertiti.off", {"fit_mm": 80.0}, {})):
        if only not in (None, key) or not (DATA / fname).exists():
            continue
        yield key, load_mesh(DATA / fname, **kw), {"tool": tool}


def main(argv=None) -> int:
    from ofdpath.config import ToolConfig
    from ofdpath.machine.axis import AXIS_MODES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--only", default=None)
    ap.add_argument("--modes", nargs="*", default=list(AXIS_MODES))
    ap.add_argument("--max-tilt", type=float, nargs="*", default=[40.0, 60.0],
                    help="min-rotation max tilt(s) from the normal, deg (each one a row)")
    args = ap.parse_args(argv)
    cols = ("mode", "time_s", "time_accel_s", "max_gouge_mm", "max_scallop_mm", "scallop_ok",
            "max_tilt_deg", "max_abs_a_deg", "a_travel_deg", "c_travel_deg",
            "unreachable", "retracts", "t_axis_s", "t_kin_s")
    for name, mesh, kw in _meshes(args.only):
        tool = dataclasses.replace(ToolConfig(), **kw.get("tool", {}))
        t0 = time.perf_counter()
        base = tracks_only(mesh, tool=tool, collision_check=True)
        print(f"\n## {name}: {len(base.program.toolpath.cc)} CC points, strategy {base.program.strategy} "
              f"(tracks etc. {time.perf_counter() - t0:.1f} s)")
        print("| " + " | ".join(cols) + " |")
        print("|" + "---|" * len(cols))
        runs = [(m, {}) for m in args.modes if m != "min-rotation"]
        if "min-rotation" in args.modes:
            runs[1:1] = [("min-rotation", {"max_tilt_deg": t}) for t in args.max_tilt]
        for mode, kw in runs:
            try:
                row = stages_after_tracks(base, mode, axis_kw=kw, samples=args.samples)
                if kw:
                    row["mode"] = f"{mode} {kw['max_tilt_deg']:g}"
            except Exception as exc:  # a mode that cannot make a program is reported, not fatal
                print(f"| {mode} | failed: {type(exc).__name__}: {str(exc)[:120]} |")
                continue
            cells = [row.get(c, "") for c in cols]
            print("| " + " | ".join(f"{c:.4g}" if isinstance(c, float) else str(c) for c in cells) + " |")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
