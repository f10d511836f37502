"""Tool-axis modes compared: machine time (eq 2.8 and with accelerations), verifier gouge and
scallop, max tilt from the normal, rotary travel, inserted points against the kinematic error.

Runs the pipeline's stages after the tracks exactly as ``pipeline.plan`` does with the
tool-axis edits of issue 9 (select -> ik with axis_tol -> refine_path -> time -> G-code ->
verify), for every axis mode, on the demo surface and, when present, on the shared meshes:

    .venv/bin/python bench/bench_axis.py [--samples 200000] [--only demo|19|nefertiti]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

DATA = Path("/work/shared/data")


def stages_after_tracks(plan_result, mode: str, *, axis_kw: dict | None = None, samples: int = 200_000,
                        verify: bool = True) -> dict:
    """``pipeline.realise`` with the issue-9 edits, for one axis mode; figures as a dict.

    Mirrors realise step by step: tool axes -> select (order, retracts) -> lift clear ->
    cutter refine -> ik with the axis tolerance -> refine_path (kinematic error) -> time ->
    G-code -> verify.
    """
    from ofdpath.cutter import lift_clear, refine_segments
    from ofdpath.gcode import write_program
    from ofdpath.kinematics import ik, refine_path, tool_axis
    from ofdpath.orient import AxisConfig, tool_axes
    from ofdpath.timing import machining_time
    from ofdpath.verify import verify_program

    res = plan_result
    cfg = res.config
    machine, mesh, tp = res.machine, res.mesh, res.toolpath
    r = cfg.tool.radius_mm
    acfg = AxisConfig(mode=mode, lead_deg=cfg.lead_deg, tilt_deg=cfg.tilt_deg,
                      collision_check=cfg.collision_check, **(axis_kw or {}))
    t0 = time.perf_counter()
    piece = np.cumsum(tp.link != 0)
    axes = tool_axes(tp.cc, tp.normal, piece, V=mesh.V, F=mesh.F, tool=cfg.tool, config=acfg,
                     tilt_limits_deg=tuple(machine.tilt_limits_deg))
    t_axis = time.perf_counter() - t0
    lifted = lift_clear(tp.cc + r * tp.normal, axes.axis, res.distance, r)
    axes = dataclasses.replace(axes, reachable=axes.reachable & lifted.ok)
    sel, link = axes.select(tp.link)
    cc, normal, axis = tp.cc[sel], tp.normal[sel], axes.axis[sel]
    centre, track = lifted.centre[sel], tp.track[sel]
    pos, centre, axis, contact, cnormal = refine_segments(centre, axis, link, res.distance, r)
    inserted = pos != np.floor(pos)
    prev_i, next_i = np.floor(pos).astype(np.int64), np.ceil(pos).astype(np.int64)
    cc = np.where(inserted[:, None], contact, cc[prev_i])
    normal = np.where(inserted[:, None], cnormal, normal[prev_i])
    track = track[prev_i]
    link = np.where(inserted, link[next_i], link[prev_i]).astype(np.int8)
    step = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    keep = np.concatenate([[True], (step > 1e-6) | (link[1:] == 2)])
    cc, normal, axis, centre, track, link = (cc[keep], normal[keep], axis[keep], centre[keep],
                                             track[keep], link[keep])
    t0 = time.perf_counter()
    joints = ik(machine, centre - r * axis, axis, tool_radius_mm=r,
                axis_tol_deg=acfg.axis_tol_deg, link=link)
    ref = refine_path(machine, joints, link, tool_radius_mm=r, centres=centre)
    joints = ref.joints
    cc, normal, centre = ref.take(cc), ref.take(normal, unit=True), ref.take(centre)
    track, link = ref.take_int(track), ref.take_link(link)
    axis = tool_axis(machine, joints)
    t_kin = time.perf_counter() - t0
    pivot = np.asarray(machine.pivot_offset_mm, float)
    safe_z = float(np.linalg.norm(mesh.V - pivot, axis=1).max() + pivot[2]) + 2 * r + 12.0
    l_cc = np.linalg.norm(np.diff(cc, axis=0), axis=1)
    l_c = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    length = np.where(l_cc > 0.05 * l_c, l_cc, l_c)
    try:
        timing = machining_time(machine, cc, joints, cfg.tool.feed_mm_s, link, safe_z_mm=safe_z,
                                length_mm=length)
    except TypeError:  # an older timing module without length_mm
        timing = machining_time(machine, cc, joints, cfg.tool.feed_mm_s, link, safe_z_mm=safe_z)
    feed_in = np.concatenate([[cfg.tool.feed_mm_s], timing.feed_mm_s])
    program = write_program(joints, feed_in, link, machine=machine, safe_z_mm=safe_z)
    out = {
        "mode": mode, "n_cc": int(len(cc)), "inserted": ref.n_inserted,
        "unreachable": int(len(tp.cc) - len(sel)), "retracts": int(np.sum(link == 2)),
        "time_s": timing.time_s, "time_accel_s": timing.time_accel_s,
        "max_tilt_deg": float(np.degrees(np.arccos(np.clip(np.sum(axis * normal, 1), -1, 1))).max()),
        "max_abs_a_deg": float(np.abs(joints[:, 3]).max()),
        "a_travel_deg": float(np.abs(np.diff(joints[:, 3])).sum()),
        "c_travel_deg": float(np.abs(np.diff(joints[:, 4])).sum()),
        "kin_dev_mm": ref.max_dev_mm, "t_axis_s": t_axis, "t_kin_s": t_kin,
        "program": program,
    }
    if verify:
        v = verify_program(mesh, program, tool=cfg.tool, machine=machine, samples=samples, seed=0)
        out.update(max_gouge_mm=v.max_gouge_mm, max_scallop_mm=v.max_scallop_mm,
                   scallop_ok=v.scallop_ok_fraction, reachable=v.reachable_fraction)
    return out


def tracks_only(mesh, **plan_kw):
    """The pipeline up to the tracks (a normal-axis plan without verification)."""
    from ofdpath.config import PlanConfig
    from ofdpath.pipeline import plan

    return plan(mesh, PlanConfig(verify=False, **plan_kw))  # result.toolpath: the chosen tracks


def _meshes(only: str | None):
    from ofdpath.mesh import from_arrays, load_mesh
    from ofdpath.surfaces import demo_surface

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
    from ofdpath.orient import AXIS_MODES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--only", default=None)
    ap.add_argument("--modes", nargs="*", default=list(AXIS_MODES))
    ap.add_argument("--max-tilt", type=float, nargs="*", default=[40.0, 60.0],
                    help="min-rotation max tilt(s) from the normal, deg (each one a row)")
    args = ap.parse_args(argv)
    cols = ("mode", "time_s", "time_accel_s", "max_gouge_mm", "max_scallop_mm", "scallop_ok",
            "max_tilt_deg", "max_abs_a_deg", "a_travel_deg", "c_travel_deg", "inserted",
            "kin_dev_mm", "unreachable", "retracts", "t_axis_s", "t_kin_s")
    for name, mesh, kw in _meshes(args.only):
        tool = dataclasses.replace(ToolConfig(), **kw.get("tool", {}))
        t0 = time.perf_counter()
        base = tracks_only(mesh, tool=tool, collision_check=True)
        print(f"\n## {name}: {len(base.toolpath.cc)} CC points, strategy {base.strategy} "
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
