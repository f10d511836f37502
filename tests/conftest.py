"""Shared test fixtures, for the tests of every folder below ``tests/``.

The test folders mirror the package: ``tests/surface/`` tests ``ofdpath.surface``,
``tests/paths/`` tests ``ofdpath.paths`` and so on; ``tests/app/`` the command line, batch runs
and reports. Helpers more than one test module uses live in ``tests/helpers.py``: this conftest
puts ``tests/`` on ``sys.path`` (whatever pytest's import mode, and in every xdist worker) so
that ``from helpers import ...`` works from any folder, and lets pytest rewrite the asserts in it.

The real meshes are found as ``helpers.DATA`` says (``<repo>/../shared/data`` or
``OFDPATH_DATA``); a test that needs one skips, and says which, when it is absent.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

# The planner plans in this process in the tests (two xdist workers already use both cores):
# set before anything launches a compiled kernel, which fixes numba's threading layer. The
# worker processes are tested in plan/test_workers.py, in interpreters of their own.
os.environ.setdefault("OFDPATH_JOBS", "1")

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))
pytest.register_assert_rewrite("helpers")

from helpers import DATA, shared_mesh  # noqa: E402,F401  (shared_mesh re-exported)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of shared test meshes; skips the test when it is absent."""
    if not DATA.is_dir():
        pytest.skip(f"shared test meshes not present in {DATA}")
    return DATA


#: Test files that run first, in this order; every other file follows in pytest's own order.
#: Measured CPU per file (s, warm numba cache): the planner's end-to-end runs ~80, the batch
#: ~70 and the cluster batch ~60 (worker processes), the browser ~40, plan_part, compare and
#: inclined cutters ~25 each, tracks, regions, flatten and axis modes ~15 each; everything
#: else a few seconds. `make test` hands out whole files (``--dist loadfile``, so a module's
#: fixtures are computed once) in this order, which does two things on two workers:
#: - the in-process end-to-end files compile the numba kernels first (on a fresh clone the
#:   disk cache is empty); the files that start worker processes (batch, cluster batch, the
#:   demo command) come after them and load the kernels from the cache instead of compiling
#:   every kernel again in each process;
#: - the long files start early and the many short ones fill the end, so that neither
#:   worker waits long for the other at the end.
RUN_FIRST = ("plan/test_planner.py", "plan/test_compare.py", "plan/test_inclined_cutters.py",
             "app/test_plan_part.py", "paths/test_tracks.py", "paths/test_regions.py",
             "surface/test_flatten.py", "machine/test_axis_modes.py",
             "app/test_batch.py", "app/test_batch_cluster.py", "app/test_browser.py",
             "app/test_report.py", "paths/test_isoscallop.py", "paths/test_rest.py",
             "app/test_inspect.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Put the files of :data:`RUN_FIRST` first (a stable sort: the order of the tests in a
    file, and so the sharing of its module fixtures, is pytest's)."""
    rank = {name: i for i, name in enumerate(RUN_FIRST)}

    def key(item: pytest.Item) -> int:
        try:
            rel = item.path.relative_to(TESTS).as_posix()
        except ValueError:
            return len(rank)
        return rank.get(rel, len(rank))

    items.sort(key=key)
