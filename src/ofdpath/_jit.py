"""The one loader of the compiled (numba) kernels of every module.

Kernels are plain Python functions in their modules, so importing a module never imports
numba and each kernel reads like the numpy path it mirrors. :func:`compiled` compiles them
on first use (cached on disk). Helpers a kernel calls are referenced in the kernel through an
alias (``_rodrigues_jit`` for ``_rodrigues``, ...) that is rebound to the compiled, inlined
helper first; a parallel kernel's loop variable ``prange`` (or the module's own name for it)
is rebound to numba's. Without numba it returns None and the callers keep their numpy path.
"""

from __future__ import annotations

import os
from typing import Any, Mapping, Sequence

#: From this many elements (faces, vertices, points, keys) the modules use their compiled
#: kernels; below it numpy is as fast and no numba start-up is paid.
NUMBA_MIN = 20000

_DONE: dict[tuple[str, tuple[str, ...]], Any] = {}


def compiled(g: dict, names: Sequence[str], *, helpers: Mapping[str, str] | None = None,
             parallel: Sequence[str] = (), prange: str = "prange") -> tuple | None:
    """The functions ``g[name]`` of a module's globals ``g``, compiled once per process.

    Parameters
    ----------
    g : the module's ``globals()``
    names : kernels to compile, returned in this order
    helpers : ``{alias: function name}``; ``g[alias]`` becomes the compiled, inlined helper
    parallel : the kernels among ``names`` whose loops over ``g[prange]`` run on every core
    prange : the module's name of the parallel range
    """
    key = (g["__name__"], tuple(names))
    if key not in _DONE:
        try:
            import numba
        except ImportError:  # pragma: no cover - numba is a dependency
            _DONE[key] = None
        else:
            _threading_layer(numba)
            for alias, source in (helpers or {}).items():
                if not hasattr(g[alias], "py_func"):
                    g[alias] = _njit(numba, g[source], inline="always")
            if parallel:
                g[prange] = numba.prange
            _DONE[key] = tuple(_njit(numba, g[n], parallel=n in parallel) for n in names)
    return _DONE[key]


def _threading_layer(numba) -> None:
    """Numba's ``workqueue`` threads where the planner may fork worker processes
    (:mod:`ofdpath.plan.workers`; ``OFDPATH_JOBS`` unset or above 1): a process that ran GNU
    OpenMP threads cannot fork. ``OFDPATH_JOBS=1`` (every batch worker) keeps numba's default,
    which also allows parallel kernels from several threads at once (a multi-threaded dask
    worker); ``NUMBA_THREADING_LAYER`` is always obeyed. Set before the first parallel launch."""
    if os.environ.get("NUMBA_THREADING_LAYER") or os.environ.get("OFDPATH_JOBS", "").strip() == "1":
        return
    numba.config.THREADING_LAYER = "workqueue"


def _njit(numba, fn, **options):
    """``numba.njit(cache=True, **options)(fn)``; without the disk cache where numba has
    nowhere to write it (a read-only install and an unwritable HOME: numba refuses to cache
    with "no locator available"), so the kernel is compiled in each process instead."""
    try:
        return numba.njit(cache=True, **options)(fn)
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        return numba.njit(cache=False, **options)(fn)
