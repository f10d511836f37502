"""Helpers shared by the test modules of every folder: ``from helpers import ...``.

``tests/`` is on ``sys.path`` (``tests/conftest.py`` puts it there), so this module imports the
same way from ``tests/paths/test_tracks.py`` run alone, from the whole suite and from xdist
workers. The conftest registers it for pytest's assertion rewriting.

The real meshes of ``shared/data`` are not part of the repository: they sit in
``<repo>/../shared/data`` (CI clones the repository into a folder with a copy of ``shared/``
beside it). ``OFDPATH_DATA`` names another folder; in a git worktree the folder beside the main
checkout is used when the worktree has none beside it. A test that needs a mesh skips, and says
which, when it is absent.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ofdpath import cli
from ofdpath.surface.intake import from_arrays
from ofdpath.surface.read import write_stl

if TYPE_CHECKING:
    from ofdpath.paths.toolpath import Toolpath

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


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """Run the CLI in this process; (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    return rc, out.getvalue(), err.getvalue()


def write_mesh(path: Path, V, F) -> Path:
    """``V, F`` written to ``path`` as a binary STL (named after the file); the path."""
    write_stl(from_arrays(V, F, name=path.name), path)
    return path


def flat_strip(width: float = 2.0, length: float = 30.0):
    """A flat strip ``length`` x ``width`` mm at z = 0 (61 x 5 vertices): V, F, normals up."""
    xs = np.linspace(-length / 2, length / 2, 61)
    ys = np.linspace(-width / 2, width / 2, 5)
    X, Y = np.meshgrid(xs, ys)
    V = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    n = len(xs)
    F = np.array([f for j in range(len(ys) - 1) for i in range(n - 1)
                  for f in ([j * n + i, j * n + i + 1, (j + 1) * n + i + 1],
                            [j * n + i, (j + 1) * n + i + 1, (j + 1) * n + i])])
    return V, F, np.tile([0.0, 0.0, 1.0], (len(V), 1))


def shared_mesh(name: str) -> Path:
    """Path of the shared test mesh ``name`` (e.g. ``"19.stl"``); skips the test if absent."""
    path = DATA / name
    if not path.is_file():
        pytest.skip(f"shared test mesh {name} not present in {DATA}")
    return path


# -- toolpath checks (tests/paths/test_tracks.py, test_regions.py) ---------------------------

def cut_polyline(tp: Toolpath, step: float):
    """Dense points on the cutting segments (arrivals with link 0) and their widths."""
    a = np.flatnonzero(tp.link[1:] == 0)
    p0, p1 = tp.cc[a], tp.cc[a + 1]
    n = np.maximum(np.ceil(np.linalg.norm(p1 - p0, axis=1) / step).astype(int), 1)
    rep = np.repeat(np.arange(len(a)), n)
    f = (np.arange(rep.size) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    pts = p0[rep] + f[:, None] * (p1[rep] - p0[rep])
    w = np.minimum(tp.width_mm[a], tp.width_mm[a + 1])[rep]
    return np.vstack([pts, tp.cc[-1:]]), np.append(w, tp.width_mm[-1])


def coverage_ratio(tp: Toolpath, smap, r: float, n_samples: int = 20000, seed: int = 0):
    """Worst (distance to the cutting path) / (w/2) over surface samples farther than r from
    the boundary."""
    rng = np.random.default_rng(seed)
    V, F = smap.V, smap.F
    f = rng.integers(0, len(F), n_samples)
    b = rng.dirichlet(np.ones(3), n_samples)
    X = np.einsum("ij,ijk->ik", b, V[F[f]])
    bv = np.unique(np.concatenate(smap.boundary_loops))
    far = cKDTree(V[bv]).query(X)[0] > r
    # The boundary polygon is sampled at its vertices only; add a margin of the edge length.
    pts, w = cut_polyline(tp, 0.02)
    d, j = cKDTree(pts).query(X[far])
    return float(np.max(d / (0.5 * w[j]))), int(far.sum())


def check_toolpath(tp: Toolpath, smap):
    N = tp.n_cc
    assert tp.cc.shape == (N, 3) and tp.normal.shape == (N, 3) and tp.uv.shape == (N, 2)
    assert tp.link[0] == 2 and tp.link.dtype == np.int8
    assert np.all(np.diff(tp.track) >= 0)
    assert np.allclose(np.linalg.norm(tp.normal, axis=1), 1.0, atol=1e-12)
    assert np.all(tp.face >= 0) and np.all(tp.width_mm > 0)
    # Every CC point is the surface point of its UV point.
    P, face, _, inside = smap.to_3d(tp.uv)
    assert inside.all() and np.allclose(P, tp.cc, atol=1e-9)
    seg = np.linalg.norm(np.diff(tp.cc, axis=0), axis=1)
    assert tp.length_mm == pytest.approx(seg[tp.link[1:] == 0].sum())
