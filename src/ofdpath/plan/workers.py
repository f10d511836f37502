"""The planner's independent pieces of work run side by side, in forked processes.

The candidates' tracks and quick programs, and the settling of the programs the planner
settles, do not depend on one another: :func:`fork_map` runs them in worker processes forked
from the planner, so each inherits the analysis (the mesh, its trees, the judged samples)
without copying or pickling it, and sends back only its result. The results are those of
running the pieces one after the other, in the same order: every piece is deterministic and
reads only what the planner computed before the fork.

How many workers: ``OFDPATH_JOBS`` (``ofdpath plan --jobs``), else every core this process
may run on. One worker, a daemonic process (a batch worker) or no ``fork`` runs the pieces
in this process. Each worker's compiled kernels run on one thread, so two workers on two
cores do not oversubscribe them; ``ofdpath batch`` pins its workers to one job.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from ofdpath.errors import ConfigError
from ofdpath.plan.stages import StageTimer

__all__ = ["JOBS_ENV", "jobs", "fork_map"]

#: The environment variable that sets the number of worker processes (1: none).
JOBS_ENV = "OFDPATH_JOBS"

T = TypeVar("T")
R = TypeVar("R")

_TASK: tuple[Callable, Sequence] | None = None


def _cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def jobs() -> int:
    """The number of worker processes the planner may use (:data:`JOBS_ENV`, else the cores).

    Raises
    ------
    ConfigError
        ``OFDPATH_JOBS`` is not a whole number from 1 to 256.
    """
    raw = os.environ.get(JOBS_ENV, "").strip()
    if not raw:
        return _cores()
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if not 1 <= n <= 256:
        raise ConfigError(f"{JOBS_ENV}={raw!r}: the number of worker processes must be a whole "
                          "number from 1 to 256")
    return n


def _can_fork() -> bool:
    return "fork" in mp.get_all_start_methods() and not mp.current_process().daemon


def _child_init() -> None:
    # The pool ends its workers with SIGTERM: the default action, not the command's handler
    # (which the fork copied) that unwinds with a traceback; ^C is the planner's to handle.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Two workers on two cores: the compiled kernels of each run on one thread.
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        return
    numba.set_num_threads(1)


def _run(i: int):
    fn, items = _TASK
    timer = StageTimer()
    out = fn(items[i], timer)
    return out, timer.timings


def fork_map(fn: Callable[[T, StageTimer], R], items: Sequence[T], stage: StageTimer, *,
             cost: Callable[[T], float] | None = None, workers: int | None = None,
             meanwhile: Callable[[], Any] | None = None) -> list[R]:
    """``[fn(item, timer) for item in items]``, the items shared among worker processes.

    ``fn`` gets a :class:`StageTimer` for its stages: ``stage`` itself when the items run in
    this process, else a worker's own, whose seconds are added to ``stage``'s afterwards (the
    stage timings then sum the workers' seconds). The items are handed out one at a time, the
    costliest first by ``cost`` (an estimate; default their order), which keeps the workers
    busy to the end; the results come back in the order of ``items``. An exception in any of
    them is raised here. ``workers``: at most this many (default :func:`jobs`). ``meanwhile``:
    work of this process's own that the items do not need (e.g. what later workers will
    inherit), run here while the workers run them (before them when there are none).
    """
    global _TASK
    items = list(items)
    n = min(jobs() if workers is None else workers, len(items))
    if n <= 1 or not _can_fork() or _TASK is not None:
        # (A worker never forks again: it runs one thread.)
        if meanwhile is not None:
            meanwhile()
        return [fn(x, stage) for x in items]
    order = list(range(len(items)))
    if cost is not None:
        order.sort(key=lambda i: -cost(items[i]))
    _TASK = (fn, items)
    try:
        with mp.get_context("fork").Pool(n, initializer=_child_init) as pool:
            pending = pool.map_async(_run, order, chunksize=1)
            if meanwhile is not None:
                meanwhile()
            got = dict(zip(order, pending.get()))
    finally:
        _TASK = None
    out: list[Any] = []
    for i in range(len(items)):
        result, timings = got[i]
        for k, v in timings.items():
            stage.timings[k] = stage.timings.get(k, 0.0) + v
        out.append(result)
    return out
