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

import sys
from pathlib import Path

import pytest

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
