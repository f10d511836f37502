"""`ofdpath compare MESH`: auto and every baseline on identical settings (the paper's Tables 3, 5);
with several ``--tool``, one row per cutter, each with auto's strategy for it (issue 18).

The rows come from the planner (:func:`ofdpath.plan.compare.compare`,
:func:`ofdpath.plan.compare.compare_tools`); this command writes one program per row, the table
(compare.json, compare.md), the plot and the report.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ofdpath.cli import load_mesh_from_args, tool_config
from ofdpath.commands.plan import add_plan_options, config_from_args, progress_printer
from ofdpath.config import AXIS_MODES, BASELINES, ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.outputs import Outputs, check_out_dir

# The CLI imports every command module to build its parser: the planner and the report
# (numba, scipy, trimesh, matplotlib: 1.5 s of imports, measured with -X importtime) are
# imported where the command runs, so that `ofdpath --help` and the other commands do not pay
# for them.

ROW_KEYS = ("strategy", "n_cc", "length_mm", "time_s", "max_scallop_mm", "scallop_ok_fraction",
            "max_gouge_mm", "improvement_pct")


def table_markdown(rows: list[dict]) -> str:
    """The compare rows as a markdown table."""
    head = ("| strategy | axis | n_cc | length mm | time s (LinuxCNC model) | time s (eq 2.9) "
            "| max scallop mm | scallop ok % | max gouge mm | max tilt deg | rotary travel deg "
            "| improvement % | improvement % (eq 2.9) |")
    lines = [head, "|" + "---|" * 13]

    def f(v, fmt):
        return "–" if v is None else format(v, fmt)

    for r in rows:
        name = r["strategy"] + (f" ({r['auto_strategy']})" if r.get("auto_strategy") else "")
        ok = r.get("scallop_ok_fraction")
        lines.append(
            f"| {name} | {r.get('axis_mode', '–')} | {r['n_cc']} | {f(r['length_mm'], '.1f')} | "
            f"{f(r['time_s'], '.1f')} | "
            f"{f(r.get('time_eq29_s'), '.1f')} | {f(r['max_scallop_mm'], '.3f')} | "
            f"{f(None if ok is None else 100 * ok, '.2f')} | {f(r['max_gouge_mm'], '.3f')} | "
            f"{f(r.get('max_tilt_deg'), '.1f')} | {f(r.get('rotary_travel_deg'), '.0f')} | "
            f"{f(r['improvement_pct'], '.1f')} | {f(r.get('improvement_eq29_pct'), '.1f')} |")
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


#: The keys of a row of a comparison of cutters the table shows (beside ROW_KEYS).
TOOL_ROW_KEYS = ("tool", "strategy", "axis_mode", "time_s", "time_eq29_s", "scallop_ok_fraction",
                 "max_gouge_mm", "lead_min_deg", "lead_max_deg", "time_ratio")


def tools_markdown(rows: list[dict]) -> str:
    """The rows of a comparison of cutters as a markdown table."""
    head = ("| tool | strategy | axis | time s (LinuxCNC model) | time s (eq 2.9) | scallop ok % "
            "| max gouge mm | lead deg |")
    lines = [head, "|" + "---|" * 8]

    def f(v, fmt):
        return "–" if v is None else format(v, fmt)

    for r in rows:
        name = r["strategy"] + (f" {r['angle_deg']:g}°" if r.get("angle_deg") is not None else "")
        ok = r.get("scallop_ok_fraction")
        lead = ("–" if r.get("lead_min_deg") is None
                else f"{r['lead_min_deg']:.1f}–{r['lead_max_deg']:.1f}")
        lines.append(
            f"| {r['tool']} | {name} | {r.get('axis_mode', '–')} | {f(r['time_s'], '.1f')} | "
            f"{f(r.get('time_eq29_s'), '.1f')} | {f(None if ok is None else 100 * ok, '.2f')} | "
            f"{f(r['max_gouge_mm'], '.4f')} | {lead} |")
    first = rows[0]
    if len(rows) > 1:
        lines += ["", f"Time against {first['tool']} (the first --tool): " + ", ".join(
            f"{r['tool']} {f(r.get('time_ratio'), '.3f')} (LinuxCNC model), "
            f"{f(r.get('time_eq29_ratio'), '.3f')} (eq 2.9)" for r in rows[1:]) + "."]
    miss = [f"{r['tool']} ({100 * r['scallop_ok_fraction']:.2f} % within h, gouge "
            f"{r['max_gouge_mm']:.4f} mm)" for r in rows
            if r.get("ok") is False and r.get("scallop_ok_fraction") is not None]
    if miss:
        lines += ["", "Missing a bar after the repairs (the planner's notes say where): "
                  + ", ".join(miss) + "."]
    lines += ["", "Each row is `plan`'s program for its cutter (auto's strategy, settled and "
              "verified with the cutter's own simulation). The lead is the tool axis's "
              "inclination to the surface in the feed direction along the path (a ball's cut "
              "does not depend on it: –). Lower bound of the cutting time (eq 2.2, each "
              "cutter's strip width): " + ", ".join(
                  f"{r['tool']} {r['time_floor_s']:.1f} s" for r in rows
                  if r.get("time_floor_s") is not None) + "."]
    return "\n".join(lines) + "\n"


def write_compare_outputs(result, progs, rows, out_dir) -> Path:
    """``<strategy>.nc`` per row, surface.stl, compare.json, compare.md, compare.png."""
    from ofdpath.report.outputs import write_compare_report
    from ofdpath.surface.read import write_stl

    out_dir = Path(out_dir)
    with Outputs(out_dir) as out:
        for p, r in zip(progs, rows):
            out.path(f"{r['strategy']}.nc").write_text(p.gcode)
        write_stl(result.analysis.mesh, out.path("surface.stl"))
        out.path("compare.json").write_text(json.dumps(rows, indent=2) + "\n")
        out.path("compare.md").write_text(table_markdown(rows))
        write_compare_report(rows, out, plan=result, title=f"ofdpath compare: {result.analysis.mesh.path}")
    return out_dir


def write_tools_outputs(plans, rows, out_dir) -> Path:
    """``<tool>.nc`` per cutter (``bullnose-5-1.nc``), surface.stl, compare.json, compare.md,
    compare.png and the report (the first cutter's plan, every inclined cutter's lead)."""
    from ofdpath.report.outputs import file_label, write_compare_report
    from ofdpath.surface.read import write_stl

    out_dir = Path(out_dir)
    first = plans[0]
    with Outputs(out_dir) as out:
        for p, r in zip(plans, rows):
            out.path(f"{file_label(r['tool'])}.nc").write_text(p.program.gcode)
        write_stl(first.analysis.mesh, out.path("surface.stl"))
        out.path("compare.json").write_text(json.dumps(rows, indent=2) + "\n")
        out.path("compare.md").write_text(tools_markdown(rows))
        write_compare_report(rows, out, plan=first,
                             others=[(r["tool"], p) for p, r in zip(plans[1:], rows[1:])],
                             title=f"ofdpath compare (cutters): {first.analysis.mesh.path}")
    return out_dir


def tools_from_args(args: argparse.Namespace) -> list[ToolConfig]:
    """The cutters of several ``--tool`` options, each checked as ``plan --tool`` checks it
    (with the other tool options), in order; one-line errors for a cutter given twice and for
    the options a comparison of cutters does not take."""
    if args.tool_radius is not None:
        raise ConfigError(f"--tool-radius {args.tool_radius:g} with several --tool: give each "
                          "cutter as --tool SHAPE:R[:RC] (a ball as ball:R)")
    if args.strategies is not None:
        raise ConfigError("--strategies with several --tool: the cutters are compared on auto's "
                          "strategy for each (or --strategy); compare the baselines with one "
                          "--tool")
    if args.axis_modes is not None:
        raise ConfigError("--axis-modes with several --tool: each cutter's row has its own "
                          "tool axis; compare the axis modes with one --tool")
    tools: list[ToolConfig] = []
    given: dict[str, str] = {}
    for spec in args.tool:
        one = argparse.Namespace(**{**vars(args), "tool": spec})
        try:
            tool = tool_config(one)
        except ConfigError as exc:
            if spec in str(exc):
                raise
            raise ConfigError(f"--tool {spec}: {exc}") from None
        label = tool.label()
        if label in given:
            raise ConfigError(f"--tool {spec}: the cutter {label} is given twice "
                              f"(--tool {given[label]} and --tool {spec})")
        given[label] = spec
        tools.append(tool)
    return tools


def run(args: argparse.Namespace) -> int:
    from ofdpath.plan.compare import compare, compare_tools
    from ofdpath.surface.builtin import demo_surface
    from ofdpath.surface.intake import from_arrays

    several = args.tool is not None and len(args.tool) > 1
    tools = tools_from_args(args) if several else None
    if not several:
        args.tool = args.tool[0] if args.tool else None
    strategies = list(dict.fromkeys(BASELINES if args.strategies is None else args.strategies))
    bad = [s for s in strategies if s not in BASELINES]
    if bad:
        raise ConfigError(f"--strategies: unknown {bad[0]!r} (choose from {', '.join(BASELINES)})")
    axis_modes = AXIS_MODES if args.axis_modes is None else tuple(args.axis_modes)
    config = config_from_args(argparse.Namespace(**{**vars(args), "tool": args.tool[0]})
                              if several else args)
    check_out_dir(args.out)
    if args.mesh == "demo" and not Path(args.mesh).exists():
        V, F = demo_surface()
        mesh = from_arrays(V, F, name="<built-in demo surface>", units=args.units,
                           scale=args.scale, fit_mm=args.fit, tool_side=args.tool_side)
    else:
        mesh = load_mesh_from_args(args, args.mesh)
    if several:
        plans, rows = compare_tools(mesh, config, tools, progress=progress_printer(args))
        out_dir = write_tools_outputs(plans, rows, args.out)
        if args.json:
            print(json.dumps(rows, indent=2))
        else:
            for p, r in zip(plans, rows):
                kept = p.program
                print(f"{r['tool']}: pattern {p.analysis.detection.pattern}; auto = "
                      f"{kept.strategy}" + (f" at {kept.alpha_deg:.2f} deg"
                                            if kept.alpha_deg is not None else ""))
            print(tools_markdown(rows), end="")
            from ofdpath.report.outputs import file_label

            print(f"written   {out_dir}/compare.json, compare.md, compare.png, surface.stl, "
                  + ", ".join(f"{file_label(r['tool'])}.nc" for r in rows))
        return 0
    result, progs, rows = compare(mesh, config, strategies, progress=progress_printer(args),
                                  axis_modes=axis_modes)
    out_dir = write_compare_outputs(result, progs, rows, args.out)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        kept = result.program
        print(f"pattern {result.analysis.detection.pattern}; auto = {kept.strategy}"
              + (f" at {kept.alpha_deg:.2f} deg" if kept.alpha_deg is not None else ""))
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
    p = sub.add_parser("compare", help="auto and every baseline on identical settings",
                       description="Plan MESH with auto and with every baseline strategy on the "
                                   "same settings; write one program per strategy and the "
                                   "comparison table (units: mm, s, deg). With several --tool "
                                   "(--tool ball:2 --tool bullnose:5:1): one row per cutter, "
                                   "each planned as `plan --tool` plans it.")
    p.add_argument("mesh", metavar="MESH",
                   help="STL, OBJ, PLY or OFF file of an open surface, or 'demo' for the "
                        "built-in demo surface of `ofdpath demo`")
    # Unset (None) means all: several --tool refuse them when given.
    p.add_argument("--strategies", nargs="+", default=None, metavar="NAME",
                   help=f"baselines to compare ({', '.join(BASELINES)}; default: all)")
    p.add_argument("--axis-modes", nargs="*", default=None, metavar="MODE",
                   choices=list(AXIS_MODES),
                   help="tool-axis modes to add as rows on auto's tracks (default: all of "
                        f"{', '.join(AXIS_MODES)}; none with an empty list)")
    add_plan_options(p, several_tools=True)
    p.set_defaults(func=run, out="out/compare")
