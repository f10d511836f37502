"""The paper's comparison (Tables 3, 5): auto and every baseline on identical settings; and
the comparison of cutters (issue 18): one plan per cutter, each with auto's strategy for it.

Every row goes through the same stages as ``plan`` (tracks -> :func:`realise` -> verification
-> :func:`settle_spacing`), so a baseline that misses the scallop bar is repaired as ``plan``
repairs its own program and every row is compared at the same quality. A cutter's row is
:func:`~ofdpath.plan.planner.plan`'s program for that cutter, as ``plan --tool`` makes it.
"""

from __future__ import annotations

import dataclasses
import time

from ofdpath.config import AXIS_MODES, PlanConfig, ToolConfig
from ofdpath.errors import OfdpathError
from ofdpath.plan.planner import plan, tracks_for
from ofdpath.plan.products import Analysis, Plan, Program, rounded
from ofdpath.plan.realise import realise
from ofdpath.plan.settle import settle_spacing
from ofdpath.plan.stages import ProgressFn, StageTimer
from ofdpath.surface.intake import Mesh

__all__ = ["compare", "compare_tools", "tool_row", "baseline_program", "axis_mode_program",
           "improvement_pct", "AXIS_ROWS"]

#: Tool-axis modes that ``compare`` adds as rows on auto's tracks: every mode.
AXIS_ROWS = AXIS_MODES


def improvement_pct(t_row: float, t_auto: float) -> float:
    """The paper's improvement of auto over a row: ``100 (T_row − T_auto) / T_row``."""
    return 100.0 * (t_row - t_auto) / t_row if t_row > 0 else 0.0


def baseline_program(analysis: Analysis, strategy: str, *, verify: bool,
                     timings: dict | None = None) -> tuple[Program, list[str]]:
    """One baseline's program; with ``verify`` simulated and settled as ``plan`` settles its
    own. Returns ``(Program, notes)``."""
    stage = StageTimer(timings)
    alpha, tp = tracks_for(analysis, strategy, None, stage)
    alpha = alpha if alpha is not None else tp.meta.get("angle_deg")
    prog = realise(analysis, tp, strategy, alpha, stage, verify=verify)
    notes: list[str] = []
    if verify:
        prog, notes = settle_spacing(analysis, prog, stage, label=f"{strategy}: ")
    return prog, notes


def axis_mode_program(result: Plan, mode: str, *, verify: bool,
                      timings: dict | None = None) -> Program:
    """The kept program's tracks with another tool-axis mode (``normal``, ``fixed``,
    ``indexed``, ``min-rotation``)."""
    auto = result.program
    return realise(result.analysis, auto.toolpath, auto.strategy, auto.alpha_deg,
                   StageTimer(timings), verify=verify, axis_mode=mode)


def compare(mesh: Mesh, config: PlanConfig, strategies, *, progress: ProgressFn | None = None,
            axis_modes=AXIS_ROWS) -> tuple[Plan, list[Program], list[dict]]:
    """Plan ``mesh`` (auto unless ``config.strategy``) and run every baseline in ``strategies``.

    Returns
    -------
    result : the Plan of the first row
    programs : the programs of the rows, the plan's own first
    rows : the compare.json rows (``improvement_pct`` of auto over each row)
    """
    strategies = tuple(strategies)
    t0 = time.perf_counter()
    result = plan(mesh, config, progress=progress, also=strategies)
    auto = result.program
    progs = [auto]
    walls = [time.perf_counter() - t0]
    stage_times = [dict(result.timings_s)]
    notes = [list(result.notes)]
    for s in strategies:
        if progress:
            progress(s)
        t0 = time.perf_counter()
        tm: dict = {}
        prog, nt = baseline_program(result.analysis, s, verify=config.verify, timings=tm)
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
        progs.append(axis_mode_program(result, mode, verify=config.verify, timings=tm))
        walls.append(time.perf_counter() - t0)
        stage_times.append(tm)
        notes.append([])
        names.append(f"auto-axis-{mode}")
    rows = []
    for i, p in enumerate(progs):
        row = p.row()
        row["strategy"] = names[i]
        if i == 0 or names[i].startswith("auto-axis-"):
            row["auto_strategy"] = p.strategy
        rows.append(row)
    # From the times as written, so that the file is consistent with itself (as the paper's).
    t_auto, te_auto = rows[0]["time_s"], rows[0]["time_eq29_s"]
    floor = result.analysis.time_floor_s
    for row, p, wall, tm, nt in zip(rows, progs, walls, stage_times, notes):
        row["improvement_pct"] = round(improvement_pct(row["time_s"], t_auto), 2)
        row["improvement_eq29_pct"] = round(improvement_pct(row["time_eq29_s"], te_auto), 2)
        v = p.verify.to_json() if p.verify is not None else {}
        row["reachable_fraction"] = v.get("reachable_fraction")
        row["width_factor"] = p.width_factor
        row["ok"] = p.verify is None or p.verify.passed
        row["time_floor_s"] = round(floor, 3)
        row["floor_ratio"] = round(floor / row["time_s"], 4) if row["time_s"] else None
        row["wall_s"] = round(wall, 3)
        row["stages_s"] = {k: round(v, 3) for k, v in tm.items()}
        row["notes"] = nt
    return result, progs, rows


def tool_row(result: Plan) -> dict:
    """The compare.json row of one cutter's plan (without the figures against the first):
    ``tool`` (its ``--tool`` spelling), the program's row, and the lead of an inclined
    cutter along its path (``lead_min_deg``, ``lead_median_deg``, ``lead_max_deg`` and the
    tilt's range; None for a ball, whose cut does not depend on its lead)."""
    p, tool = result.program, result.analysis.config.tool
    row = {"tool": tool.label(), **p.row()}
    lt = None if tool.is_ball else p.lead_tilt_summary()
    for name in ("lead", "tilt"):
        st = lt[f"{name}_deg"] if lt else {}
        for k in ("min", "median", "max"):
            row[f"{name}_{k}_deg"] = st.get(k)
    v = p.verify.to_json() if p.verify is not None else {}
    row["reachable_fraction"] = v.get("reachable_fraction")
    row["width_factor"] = p.width_factor
    row["ok"] = p.verify is None or p.verify.passed
    floor = result.analysis.time_floor_s
    row["time_floor_s"] = round(floor, 3)
    row["floor_ratio"] = round(floor / row["time_s"], 4) if row["time_s"] else None
    return row


def compare_tools(mesh: Mesh, config: PlanConfig, tools: list[ToolConfig] | tuple[ToolConfig, ...],
                  *, progress: ProgressFn | None = None) -> tuple[list[Plan], list[dict]]:
    """One :func:`plan` per cutter of ``tools`` (``config`` with its ``tool`` replaced), each
    with auto's strategy for that cutter (or ``config.strategy``), settled and verified as
    ``plan`` settles and verifies.

    Returns
    -------
    plans : one Plan per cutter, in the order given
    rows : the compare.json rows (:func:`tool_row`), with ``time_ratio`` and
        ``time_eq29_ratio`` (the row's time over the first cutter's) and ``improvement_pct``
        (of the first cutter over the row, as auto's over a baseline)

    A planning error names the cutter it happened with (``--tool LABEL: ...``).
    """
    plans: list[Plan] = []
    rows: list[dict] = []
    for tool in tools:
        label = tool.label()
        tell = None if progress is None else (lambda s, label=label: progress(f"{label}: {s}"))
        t0 = time.perf_counter()
        try:
            result = plan(mesh, dataclasses.replace(config, tool=tool), progress=tell)
        except OfdpathError as exc:
            if label in str(exc):
                raise
            raise type(exc)(f"--tool {label}: {exc}") from None
        row = tool_row(result)
        row["wall_s"] = round(time.perf_counter() - t0, 3)
        row["stages_s"] = {k: round(v, 3) for k, v in result.timings_s.items()}
        row["notes"] = list(result.notes)
        plans.append(result)
        rows.append(row)
    t0, te0 = rows[0]["time_s"], rows[0]["time_eq29_s"]
    for row in rows:
        row["time_ratio"] = rounded(row["time_s"] / t0 if t0 else None, 4)
        row["time_eq29_ratio"] = rounded(row["time_eq29_s"] / te0 if te0 else None, 4)
        row["improvement_pct"] = round(improvement_pct(row["time_s"], t0), 2)
        row["improvement_eq29_pct"] = round(improvement_pct(row["time_eq29_s"], te0), 2)
    return plans, rows
