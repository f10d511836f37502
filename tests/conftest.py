"""Shared test fixtures: the real meshes of ``shared/data``, found beside the repository.

The meshes are not part of the repository: they sit in ``<repo>/../shared/data`` (CI clones the
repository into a folder with a copy of ``shared/`` beside it). ``OFDPATH_DATA`` names another
folder; in a git worktree the folder beside the main checkout is used when the worktree has none
beside it. A test that needs a mesh skips, and says which, when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _git_main_checkout(repo: Path) -> Path | None:
    """The main checkout of ``repo`` when ``repo`` is a git worktree (``.git`` is a file)."""
    git = repo / ".git"
    if not git.is_file():
        return None
    text = git.read_text().strip()
    if not text.startswith("gitdir:"):
        return None
    gitdir = Path(text.removeprefix("gitdir:").strip())   # <main>/.git/worktrees/<name>
    return gitdir.parents[2] if gitdir.parent.name == "worktrees" else None


def _find_data() -> Path:
    if os.environ.get("OFDPATH_DATA"):
        return Path(os.environ["OFDPATH_DATA"])
    beside = REPO.parent / "shared" / "data"
    main = _git_main_checkout(REPO)
    if not beside.is_dir() and main is not None and (main.parent / "shared" / "data").is_dir():
        return main.parent / "shared" / "data"
    return beside


DATA = _find_data()


def shared_mesh(name: str) -> Path:
    """Path of the shared test mesh ``name`` (e.g. ``"19.stl"``); skips the test if absent."""
    path = DATA / name
    if not path.is_file():
        pytest.skip(f"shared test mesh {name} not present in {DATA}")
    return path


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of shared test meshes; skips the test when it is absent."""
    if not DATA.is_dir():
        pytest.skip(f"shared test meshes not present in {DATA}")
    return DATA
