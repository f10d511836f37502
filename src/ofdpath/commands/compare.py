"""`ofdpath compare MESH`: auto and every baseline on identical settings (the paper's Tables 3, 5).

Every row goes through the same stages (tracks -> tool axes -> kinematics -> time -> G-code ->
verification, :func:`ofdpath.plan.pipeline.realise`); a baseline that misses the scallop bar is
repaired the way ``plan`` repairs its own program (spacing tightened by
:data:`ofdpath.plan.pipeline.REPAIR_FACTORS`), so every row is compared at the same quality.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ofdpath.errors import ConfigError

ROW_KEYS = ("strategy", "n_cc", "length_mm", "time_s", "max_scallop_mm", "scallop_ok_fraction",
            "max_gouge_mm", "improvement_pct")


def improvement_pct(t_row: float, t_auto: float) -> float:
    """The paper's improvement of auto over a row: ``100 (T_row − T_auto) / T_row``."""
    return 100.0 * (t_row - t_auto) / t_row if t_row > 0 else 0.0


def run_baseline(result, strategy: str, *, verify: bool, timings: dict | None = None):
    """One baseline through :func:`pipeline.make_tracks` and :func:`pipeline.realise`.

    With ``verify`` the program is simulated and, if it misses the scallop bar, planned again
    with the spacing tightened (as ``plan`` does). Returns ``(Program, notes)``.
    """
    from ofdpath.plan.pipeline import _Stages, make_tracks, realise, settle_spacing

    stage = _Stages(timings if timings is not None else {}, None)
    with stage("tracks"):
        tp = make_tracks(result, strategy, None)
    prog = realise(result, tp, strategy, tp.meta.get("angle_deg"), stage, verify=verify)
    notes: list[str] = []
    if verify:
        prog, notes = settle_spacing(result, prog, stage, label=f"{strategy}: ")
    return prog, notes


def run_axis_mode(result, mode: str, *, verify: bool, timings: dict | None = None):
    """Auto's own tracks with another tool-axis mode (``normal``, ``fixed``, ``indexed``)."""
    from ofdpath.plan.pipeline import _Stages, realise

    auto = result.chosen
    stage = _Stages(timings if timings is not None else {}, None)
    return realise(result, auto.toolpath, auto.strategy, auto.alpha_deg, stage, verify=verify,
                   axis_mode=mode)


AXIS_ROWS = ("normal", "min-rotation", "fixed", "indexed")


def compare(mesh, config, strategies, *, progress=None, axis_modes=AXIS_ROWS) -> tuple:
    """Plan ``mesh`` (auto unless ``config.strategy``) and run every baseline in ``strategies``.

    Returns
    -------
    result : pipeline.Plan
    programs : list of pipeline.Program, the auto program first
    rows : list of dict, the compare.json rows (``improvement_pct`` of auto over each row)
    """
    from ofdpath.plan.pipeline import plan

    t0 = time.perf_counter()
    result = plan(mesh, config, progress=progress)
    auto = result.chosen
    progs = [auto]
    walls = [time.perf_counter() - t0]
    stage_times = [dict(result.timings_s)]
    notes = [[n for n in result.notes]]
    for s in strategies:
        if progress:
            progress(s)
        t0 = time.perf_counter()
        tm: dict = {}
        prog, nt = run_baseline(result, s, verify=config.verify, timings=tm)
        progs.append(prog)
        walls.append(time.perf_counter() - t0)
        stage_times.append(tm)
        notes.append(nt)
    names = ["auto"] + list(strategies)
    for mode in axis_modes:
        if mode == auto.axes.mode:
            continue
        if progress:
            progress(f"axis {mode}")
        t0 = time.perf_counter()
        tm = {}
        progs.append(run_axis_mode(result, mode, verify=config.verify, timings=tm))
        walls.append(time.perf_counter() - t0)
        stage_times.append(tm)
        notes.append([])
        names.append(f"auto-axis-{mode}")
    rows = []
    for i, (p, wall, tm, nt) in enumerate(zip(progs, walls, stage_times, notes)):
        row = p.row()
        row["strategy"] = names[i]
        if i == 0 or names[i].startswith("auto-axis-"):
            row["auto_strategy"] = p.strategy
        rows.append(row)
    # From the times as written, so that the file is consistent with itself (as the paper's).
    t_auto, ta_auto = rows[0]["time_s"], rows[0]["time_accel_s"]
    for row, p, wall, tm, nt in zip(rows, progs, walls, stage_times, notes):
        row["improvement_pct"] = round(improvement_pct(row["time_s"], t_auto), 2)
        row["improvement_accel_pct"] = round(improvement_pct(row["time_accel_s"], ta_auto), 2)
        v = p.verify.to_json() if p.verify is not None else {}
        row["reachable_fraction"] = v.get("reachable_fraction")
        row["width_factor"] = p.width_factor
        row["ok"] = p.verify is None or p.verify.passed
        row["time_floor_s"] = round(result.time_floor_s, 3)
        row["floor_ratio"] = round(result.time_floor_s / row["time_s"], 4) if row["time_s"] else None
        row["wall_s"] = round(wall, 3)
        row["stages_s"] = {k: round(v, 3) for k, v in tm.items()}
        row["notes"] = nt
    return result, progs, rows


def table_markdown(rows: list[dict]) -> str:
    """The compare rows as a markdown table."""
    head = ("| strategy | axis | n_cc | length mm | time s (eq 2.9) | time s (accel) | max scallop mm "
            "| scallop ok % | max gouge mm | max tilt deg | rotary travel deg | improvement % |")
    lines = [head, "|" + "---|" * 12]

    def f(v, fmt):
        return "–" if v is None else format(v, fmt)

    for r in rows:
        name = r["strategy"] + (f" ({r['auto_strategy']})" if r.get("auto_strategy") else "")
        ok = r.get("scallop_ok_fraction")
        lines.append(
            f"| {name} | {r.get('axis_mode', '–')} | {r['n_cc']} | {f(r['length_mm'], '.1f')} | "
            f"{f(r['time_s'], '.1f')} | "
            f"{f(r.get('time_accel_s'), '.1f')} | {f(r['max_scallop_mm'], '.3f')} | "
            f"{f(None if ok is None else 100 * ok, '.2f')} | {f(r['max_gouge_mm'], '.3f')} | "
            f"{f(r.get('max_tilt_deg'), '.1f')} | {f(r.get('rotary_travel_deg'), '.0f')} | "
            f"{f(r['improvement_pct'], '.1f')} |")
    extra = [r for r in rows if r["strategy"].startswith("auto-axis-")]
    if extra:
        miss = [f"{r['strategy']} ({100 * r['scallop_ok_fraction']:.2f} % within h, gouge "
                f"{r['max_gouge_mm']:.3f} mm)" for r in extra
                if r.get("ok") is False and r.get("scallop_ok_fraction") is not None]
        lines += ["", "The auto-axis rows cut auto's own tracks with another tool-axis mode, "
                  "as planned: their spacing is not settled again. "
                  + ("Missing a bar: " + ", ".join(miss) + "." if miss
                     else "Each meets both bars.")]
    floor = rows[0].get("time_floor_s") if rows else None
    if floor:
        lines += ["", f"Lower bound of the cutting time on this surface: {floor:.1f} s (every point "
                  "cut at its largest removal rate with eq 2.1's strip width, eq 2.2; links "
                  "excluded). A program keeping that width improves on a row by at most "
                  "100 (1 - bound / time) %: "
                  + ", ".join(f"{r['strategy']} {100 * (1 - floor / r['time_s']):.1f} %"
                              for r in rows if r['time_s']) + "."]
    return "\n".join(lines) + "\n"


def plot_times(rows: list[dict], path: Path) -> None:
    """Bar chart of the machining times (eq 2.9 and with accelerations)."""
    import numpy as np

    from ofdpath.report import new_figure, save_figure

    fig, ax = new_figure(7.0, 4.0)
    x = np.arange(len(rows))
    t = [r["time_s"] for r in rows]
    ta = [r.get("time_accel_s") or 0.0 for r in rows]
    ax.bar(x - 0.2, t, 0.4, label="eq 2.9", color="#3b75af")
    ax.bar(x + 0.2, ta, 0.4, label="with accelerations", color="#ef8636")
    ax.set_xticks(x, [r["strategy"] for r in rows])
    ax.set_ylabel("machining time, s")
    for xi, r in zip(x, rows):
        if r["strategy"] != "auto":
            ax.annotate(f"{r['improvement_pct']:.0f} %", (xi - 0.2, r["time_s"]), ha="center",
                        va="bottom", fontsize=8)
    ax.legend()
    ax.set_title("auto vs baselines (label: improvement of auto)")
    save_figure(fig, path)


def write_compare_outputs(result, progs, rows, out_dir) -> Path:
    """``<strategy>.nc`` per row, surface.stl, compare.json, compare.md, compare.png."""
    from ofdpath.surface.read import write_stl
    from ofdpath.outputs import Outputs

    out_dir = Path(out_dir)
    with Outputs(out_dir) as out:
        for p, r in zip(progs, rows):
            out.path(f"{r['strategy']}.nc").write_text(p.program)
        write_stl(result.mesh, out.path("surface.stl"))
        out.path("compare.json").write_text(json.dumps(rows, indent=2) + "\n")
        out.path("compare.md").write_text(table_markdown(rows))
        from ofdpath.report.outputs import write_compare_report

        write_compare_report(rows, out, plan=result, title=f"ofdpath compare: {result.mesh.path}")
        plot_times(rows, out.path("compare.png"))
    return out_dir


def run(args: argparse.Namespace) -> int:
    from ofdpath.paths.baselines import BASELINES
    from ofdpath.cli import load_mesh_from_args
    from ofdpath.commands.plan import config_from_args, progress_printer

    strategies = list(dict.fromkeys(args.strategies))
    bad = [s for s in strategies if s not in BASELINES]
    if bad:
        raise ConfigError(f"--strategies: unknown {bad[0]!r} (choose from {', '.join(BASELINES)})")
    config = config_from_args(args)
    from ofdpath.outputs import check_out_dir

    check_out_dir(args.out)
    if args.mesh == "demo" and not Path(args.mesh).exists():
        from ofdpath.surface.intake import from_arrays
        from ofdpath.surface.builtin import demo_surface

        V, F = demo_surface()
        mesh = from_arrays(V, F, name="<built-in demo surface>", units=args.units,
                           scale=args.scale, fit_mm=args.fit, tool_side=args.tool_side)
    else:
        mesh = load_mesh_from_args(args, args.mesh)
    result, progs, rows = compare(mesh, config, strategies, progress=progress_printer(args),
                                  axis_modes=tuple(args.axis_modes))
    out_dir = write_compare_outputs(result, progs, rows, args.out)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(f"pattern {result.detection.pattern}; auto = {result.strategy}"
              + (f" at {result.alpha_deg:.2f} deg" if result.alpha_deg is not None else ""))
        print(table_markdown(rows), end="")
        if len(rows) > 1:
            base = [r for r in rows[1:] if not r["strategy"].startswith("auto-axis-")]
            best = min(base or rows[1:], key=lambda r: r["time_s"])
            ratio = rows[0]["time_s"] / best["time_s"]
            print(f"auto / fastest baseline ({best['strategy']}): {ratio:.3f} "
                  f"(quality bar: at most 1.02)")
        print(f"written   {out_dir}/compare.json, compare.md, compare.png, surface.stl, "
              + ", ".join(f"{r['strategy']}.nc" for r in rows))
    return 0


def register(sub) -> None:
    from ofdpath.paths.baselines import BASELINES
    from ofdpath.commands.plan import add_plan_options

    p = sub.add_parser("compare", help="auto and every baseline on identical settings",
                       description="Plan MESH with auto and with every baseline strategy on the "
                                   "same settings; write one program per strategy and the "
                                   "comparison table (units: mm, s, deg).")
    p.add_argument("mesh", metavar="MESH",
                   help="STL, OBJ, PLY or OFF file of an open surface, or 'demo' for the "
                        "built-in demo surface of `ofdpath demo`")
    p.add_argument("--strategies", nargs="+", default=list(BASELINES), metavar="NAME",
                   help=f"baselines to compare ({', '.join(BASELINES)}; default: all)")
    p.add_argument("--axis-modes", nargs="*", default=list(AXIS_ROWS), metavar="MODE",
                   choices=list(AXIS_ROWS),
                   help="tool-axis modes to add as rows on auto's tracks (default: all of "
                        f"{', '.join(AXIS_ROWS)}; none with an empty list)")
    add_plan_options(p)
    p.set_defaults(func=run, out="out/compare")
