"""Every PNG of a run and its ``report.html``, written into an output staging area.

``write_report_files(result, out)`` is called by ``plan``/``demo`` (through
``commands.plan.write_plan_outputs``); ``write_compare_report(rows, out, ...)`` by ``compare``.
``out`` is an :class:`ofdpath.outputs.Outputs` (files land in its staging directory) or a plain
directory.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ofdpath.report.html import write_report
from ofdpath.report.plot_detect import plot_detection
from ofdpath.report.plot_field import plot_all
from ofdpath.report.plot_mesh import plot_mesh
from ofdpath.report.plot_path import (plot_compare, plot_feed_along, plot_lead_tilt,
                                      plot_toolpath_feed)
from ofdpath.report.plot_tracks import plot_tracks
from ofdpath.report.plot_verify import plot_verify

#: (section of the page, caption) per PNG file name, in page order.
CAPTIONS: dict[str, tuple[str, str]] = {
    "toolpath_feed.png": ("Toolpath", "toolpath coloured by feed (UV and 3D)"),
    "tracks.png": ("Toolpath", "planned tracks in cut order (UV and 3D), before cutter location"),
    "feed.png": ("Toolpath", "feed along the path (eq 2.8)"),
    "lead_tilt.png": ("Toolpath", "lead and tilt of the inclined cutter along the path"),
    "field_uv.png": ("Orientation field and pattern detection", "orientation field in UV"),
    "detection.png": ("Orientation field and pattern detection", "pattern detection map"),
    "ofd_3d.png": ("Orientation field and pattern detection", "optimal feed directions on the surface"),
    "strip_width.png": ("Orientation field and pattern detection", "strip width (eq 2.1)"),
    "scallop.png": ("Cut simulation", "scallop map (residual height)"),
    "compare.png": ("Strategies compared", "machining time per strategy"),
    "mesh.png": ("Surface", "surface and its UV layout"),
}


def _where(out: Any) -> Callable[[str], Path]:
    if hasattr(out, "path"):
        return out.path
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    return lambda name: d / name


def _feed_per_point(result) -> np.ndarray:
    """(N,) feed into each point: F0 at the first point, then eq 2.8 per segment."""
    prog = result.program
    f0 = float(result.analysis.config.tool.feed_mm_s)
    seg = np.asarray(prog.timing.feed_mm_s, dtype=float)
    feed = np.concatenate([[f0], seg])
    n = len(prog.cc)
    if len(feed) != n:  # be tolerant of a timing that does not match the kept points
        feed = np.resize(feed, n) if len(feed) else np.full(n, f0)
    return feed


def _kept_uv(prog) -> np.ndarray | None:
    """UV of the kept CC points of a program (realise drops unreachable ones)."""
    uv = prog.toolpath.uv
    if len(uv) == len(prog.cc):
        return np.asarray(uv)
    reach = prog.axes.reachable
    if len(reach) == len(uv) and int(np.sum(reach)) == len(prog.cc):
        return np.asarray(uv)[np.asarray(reach, bool)]
    return None


def _plot_jobs(result, where) -> list[tuple[str, Callable[[], Any]]]:
    """(file name, thunk) for every plot this plan supports."""

    jobs: list[tuple[str, Callable[[], Any]]] = []
    a, prog = result.analysis, result.program
    mesh = a.mesh
    V, F = mesh.V, mesh.F
    feed = _feed_per_point(result)

    def feed_path():
        plot_toolpath_feed(prog.cc, prog.link, feed, where("toolpath_feed.png"),
                           uv=_kept_uv(prog), boundary_uv=a.smap.boundary_uv,
                           title=f"{prog.strategy}: toolpath coloured by feed")

    def feed_along():
        plot_feed_along(prog.cc, prog.link, feed, where("feed.png"),
                        feed0_mm_s=float(a.config.tool.feed_mm_s),
                        limiting_axis=prog.timing.limiting_axis, capped_s=prog.timing.capped_s,
                        axis_names=tuple(a.machine.axis_names))

    def lead_tilt():
        lead_plot(result, where("lead_tilt.png"))

    def tracks():
        plot_tracks(prog.toolpath, a.smap, where("tracks.png"),
                    title="planned tracks, before cutter location and kinematic refinement")

    def field():
        plot_all(V, F, a.feed, a.field, _Named(where), loops=list(mesh.boundary_loops))

    def detection():
        fld = a.field
        plot_detection(fld.vx, fld.vy, fld.mask, a.detection, where("detection.png"))

    def scallop():
        plot_verify(prog.verify, where("scallop.png"))

    def mesh_plot():
        plot_mesh(V, F, where("mesh.png"), uv=a.flattening.uv, loops=list(mesh.boundary_loops))

    if len(prog.cc):
        jobs += [("toolpath_feed.png", feed_path), ("feed.png", feed_along)]
        if not a.config.tool.is_ball:
            jobs.append(("lead_tilt.png", lead_tilt))
    jobs += [("tracks.png", tracks), ("field_uv.png", field), ("detection.png", detection)]
    if prog.verify is not None and len(prog.verify.points):
        jobs.append(("scallop.png", scallop))
    jobs.append(("mesh.png", mesh_plot))
    return jobs


def lead_plot(result, path: Path) -> Path:
    """The lead and tilt along the kept program of a plan with an inclined cutter
    (:func:`ofdpath.report.plot_path.plot_lead_tilt`)."""
    prog, tool = result.program, result.analysis.config.tool
    lead, tilt = prog.lead_tilt_deg()
    return plot_lead_tilt(prog.cc, prog.link, lead, tilt, path,
                          lead_range_deg=(tool.lead_min_deg, tool.lead_max_deg),
                          title=f"{tool.label()}, {prog.strategy}: the tool axis along the path")


class _Named:
    """Adapter giving ``.path(name)`` to a ``where`` function (for plot_field.plot_all)."""

    def __init__(self, where: Callable[[str], Path]) -> None:
        self.path = where


#: What each plot costs against a simple one (the field's three figures, the mesh): the
#: worker processes draw the costliest first.
PLOT_COST = {"field_uv.png": 3.0, "mesh.png": 2.0, "toolpath_feed.png": 1.5, "scallop.png": 1.5}


def run_plots(jobs, progress: Callable[[str], None] | None) -> tuple[list[str], dict[str, float]]:
    """Run each plot, side by side in the planner's worker processes
    (:func:`ofdpath.plan.workers.fork_map`; each writes its own file); a failing plot is
    reported (stderr and the page), never fatal: the program and plan.json of a run are worth
    more than one of its pictures."""
    from ofdpath.plan.stages import StageTimer
    from ofdpath.plan.workers import fork_map

    def one(named, _timer) -> tuple[str | None, float]:
        name, job = named
        if progress is not None:
            progress(f"plot {name}")
        t0 = time.perf_counter()
        msg = None
        try:
            job()
        except Exception as exc:  # noqa: BLE001 - reported, see docstring
            msg = f"plot {name} failed: {type(exc).__name__}: {exc}".splitlines()[0]
            print(f"warning: {msg}", file=sys.stderr)
        return msg, time.perf_counter() - t0

    got = fork_map(one, list(jobs), StageTimer(), cost=lambda named: PLOT_COST.get(named[0], 1.0))
    warnings = [msg for msg, _ in got if msg is not None]
    times = {name: t for (name, _), (_, t) in zip(jobs, got)}
    return warnings, times


def _figures(where, names: Sequence[str],
             extra: Mapping[str, tuple[str, str]] | None = None) -> list[tuple[str, str, Path]]:
    figs = []
    captions = {**CAPTIONS, **(extra or {})}
    for name in captions:
        p = where(name)
        if name in names or p.exists():
            if p.exists():
                sec, cap = captions[name]
                figs.append((sec, cap, p))
    return figs


def write_report_files(result, out: Any, *, compare: Sequence[Mapping] | None = None,
                       progress: Callable[[str], None] | None = None,
                       title: str | None = None, others: Sequence[tuple[str, Any]] = ()) -> Path:
    """Render every PNG of a plan and ``report.html`` into ``out``.

    Parameters
    ----------
    result : ofdpath.plan.Plan
    out : Outputs or str or Path
        Staging area (``out.path(name)``) or a directory.
    compare : compare.json rows, optional (adds the compare table, chart and compare.png).
    progress : callable(stage_name), optional
        Called before each plot (e.g. :func:`ofdpath.progress.stage_progress`).
    title : str, optional
        Page title (default ``ofdpath plan: <mesh file name>``).
    others : ``(label, Plan)`` pairs, optional
        The other plans of a comparison of cutters: each inclined cutter's lead and tilt
        along its path (``lead_tilt_<label>.png``) joins the comparison.

    Returns
    -------
    Path
        The report.html written.

    Files: ``toolpath_feed.png``, ``feed.png``, ``tracks.png``, ``ofd_3d.png``,
    ``field_uv.png``, ``strip_width.png``, ``detection.png``, ``scallop.png`` (with a
    verification), ``mesh.png``, ``compare.png`` (with ``compare``), ``report.html``.
    """

    where = _where(out)
    jobs = _plot_jobs(result, where)
    if compare:
        jobs.append(("compare.png", lambda: plot_compare(compare, where("compare.png"))))
    extra: dict[str, tuple[str, str]] = {}
    for label, other in others:
        if other.analysis.config.tool.is_ball:
            continue
        name = f"lead_tilt_{file_label(label)}.png"
        extra[name] = ("Strategies compared", f"{label}: lead and tilt along its path")
        jobs.append((name, lambda other=other, name=name: lead_plot(other, where(name))))
    t0 = time.perf_counter()
    warnings, _ = run_plots(jobs, progress)
    summary = dict(result.summary())
    timings = dict(summary.get("timings_s") or {})
    timings["plots"] = round(time.perf_counter() - t0, 3)
    summary["timings_s"] = timings
    if progress is not None:
        progress("report.html")
    mesh, prog = result.analysis.mesh, result.program
    name = mesh.path or ""
    return write_report(
        where("report.html"), summary, V=mesh.V, F=mesh.F, cc=prog.cc,
        link=prog.link, feed_mm_s=_feed_per_point(result), axis=prog.axis,
        verify=prog.verify,
        figures=_figures(where, [n for n, _ in jobs], extra), compare=compare, warnings=warnings,
        title=title or f"ofdpath plan: {Path(str(name)).name or name}")


def file_label(label: str) -> str:
    """A cutter's ``--tool`` spelling as a file name part: ``bullnose:5:1`` -> ``bullnose-5-1``."""
    return label.replace(":", "-")


def write_compare_report(rows: Sequence[Mapping], out: Any, *, plan=None,
                         summary: Mapping | None = None, title: str = "ofdpath compare",
                         progress: Callable[[str], None] | None = None,
                         others: Sequence[tuple[str, Any]] = ()) -> Path:
    """``compare.png`` and a ``report.html`` with the compare table and chart.

    Parameters
    ----------
    rows : compare.json rows, one per strategy.
    out : Outputs or str or Path
    plan : ofdpath.plan.Plan, optional
        The auto plan: when given, the page also holds its 3D view and every plot of
        :func:`write_report_files`.
    summary : dict, optional
        Shown without a plan (e.g. ``{"mesh": ..., "params": ..., "timings_s": ...}``).
    title : str
    progress : callable(stage_name), optional
    others : ``(label, Plan)`` pairs of a comparison of cutters (``plan`` is the first's): the
        lead and tilt of each inclined one.

    Returns
    -------
    Path
        The report.html written.
    """

    rows = list(rows)
    if plan is not None:
        return write_report_files(plan, out, compare=rows, progress=progress, title=title,
                                  others=others)
    where = _where(out)
    warnings, _ = run_plots([("compare.png", lambda: plot_compare(rows, where("compare.png")))],
                             progress)
    return write_report(where("report.html"), dict(summary or {}), compare=rows,
                        figures=_figures(where, ["compare.png"]), warnings=warnings, title=title)
