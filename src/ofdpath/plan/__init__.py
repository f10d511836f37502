"""The planner: the stage products (``Analysis`` -> ``Toolpath`` -> ``Program``, and the run's
``Plan``), the analysis, realising tracks into programs, settling and the candidate search.
The only place where stages meet: a track generator returns tracks, and only the planner makes
programs.

Modules, in pipeline order::

    products.py    Analysis, Program, Plan (frozen)
    analyse.py     analyse(mesh, config, machine) -> Analysis
    candidates.py  auto's candidates; make_tracks(analysis, strategy, angle) -> Toolpath
    realise.py     realise(analysis, toolpath, ...) -> Program
    settle.py      settle_spacing(analysis, program, ...) -> (Program, notes)
    planner.py     plan(mesh, config) -> Plan; prepare(mesh, config) -> Analysis
    compare.py     compare(mesh, config, strategies) -> (Plan, programs, rows)
    stages.py      the stage timer
    workers.py     fork_map: independent work in forked worker processes (OFDPATH_JOBS)
"""

from ofdpath.plan.analyse import choose_flatten
from ofdpath.plan.planner import plan, prepare, tracks_for
from ofdpath.plan.products import Analysis, Plan, Program

__all__ = ["plan", "prepare", "tracks_for", "choose_flatten", "Analysis", "Plan", "Program"]
