"""graph.py's compiled path (hash table, union-find) against its numpy/scipy path.

Both paths must return identical arrays: ``group`` numbers groups by first occurrence,
``components`` numbers components as scipy's ``connected_components`` does. Each input runs
once with the compiled kernels forced (``_jit.NUMBA_MIN = 1``) and once with numpy forced.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ofdpath import _jit
from ofdpath.surface.builtin import plane
from ofdpath.surface.graph import components, group
from ofdpath.surface.read import read_file

from helpers import shared_mesh



def _both(monkeypatch, fn, *args):
    """``fn(*args)`` on the numpy path and on the compiled path."""
    monkeypatch.setattr(_jit, "NUMBA_MIN", 10**12)
    a = fn(*args)
    monkeypatch.setattr(_jit, "NUMBA_MIN", 1)
    b = fn(*args)
    return a, b


def _check_group(key, inv, first):
    assert inv.dtype == np.int64 and first.dtype == np.int64
    assert np.array_equal(key[first][inv], key)                 # every key finds its group
    assert len(np.unique(key[first])) == len(first)             # one group per distinct key
    assert np.all(np.diff(first) > 0)                           # numbered by first occurrence
    assert np.array_equal(inv[first], np.arange(len(first)))


def _scipy_components(u, v, n):
    g = sp.coo_matrix((np.ones(len(u)), (u, v)), shape=(n, n))
    count, lab = connected_components(g, directed=False)
    return count, lab.astype(np.int64)


def _weld_keys(V: np.ndarray, bits: int = 21) -> np.ndarray:
    """One key per vertex position on a 2**bits grid over the largest extent, as intake welds."""
    lo = V.min(axis=0)
    q = np.rint((V - lo) * (((1 << bits) - 1) / float((V.max(axis=0) - lo).max())))
    q = q.astype(np.int64)
    return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]


@pytest.mark.parametrize("n, high", [(0, 5), (1, 5), (300, 40), (50_000, 1000), (50_000, 2**62)])
def test_group_random_keys_agree(monkeypatch, n, high):
    rng = np.random.default_rng(n + 7)
    key = rng.integers(-high, high, n, dtype=np.int64)
    (i0, f0), (i1, f1) = _both(monkeypatch, group, key)
    assert np.array_equal(i0, i1) and np.array_equal(f0, f1)
    if n:
        _check_group(key, i1, f1)


@pytest.mark.parametrize("name", ["19.stl", "beetle.off"])
def test_group_weld_keys_of_a_real_soup_agree(monkeypatch, name):
    path = shared_mesh(name)
    V, F, _ = read_file(path, name)
    # A triangle soup: three corners per face, so welding really merges vertices.
    soup = V[F.ravel()]
    key = _weld_keys(soup)
    (i0, f0), (i1, f1) = _both(monkeypatch, group, key)
    assert np.array_equal(i0, i1) and np.array_equal(f0, f1)
    _check_group(key, i1, f1)
    assert len(f1) < len(key)


@pytest.mark.parametrize("n, m", [(1, 0), (10, 3), (2_000, 1_500), (60_000, 50_000)])
def test_components_random_graphs_agree_with_scipy(monkeypatch, n, m):
    rng = np.random.default_rng(n)
    u = rng.integers(0, n, m)
    v = rng.integers(0, n, m)
    v[: m // 10] = u[: m // 10]                                  # self loops
    u, v = np.r_[u, u[:5]], np.r_[v, v[:5]]                      # duplicate edges
    (c0, l0), (c1, l1) = _both(monkeypatch, components, u, v, n)
    cs, ls = _scipy_components(u, v, n)
    assert c0 == c1 == cs
    assert np.array_equal(l0, ls) and np.array_equal(l1, ls)


def test_components_of_no_nodes():
    count, lab = components(np.zeros(0, np.int64), np.zeros(0, np.int64), 0)
    assert count == 0 and len(lab) == 0


@pytest.mark.parametrize("name", ["19.stl", "nefertiti.off", "beetle.off"])
def test_components_of_real_meshes_agree_with_scipy(monkeypatch, name):
    path = shared_mesh(name)
    V, F, _ = read_file(path, name)
    inv, first = group(_weld_keys(V))
    F = inv[F]
    n = len(first)
    # Vertices joined along the face edges, and the corners of several separate copies.
    graphs = [(F.ravel(), np.roll(F, -1, axis=1).ravel(), n),
              (np.r_[F.ravel(), F.ravel() + n], np.r_[np.roll(F, -1, 1).ravel(),
                                                     np.roll(F, -1, 1).ravel() + n], 3 * n)]
    for u, v, k in graphs:
        (c0, l0), (c1, l1) = _both(monkeypatch, components, u, v, k)
        cs, ls = _scipy_components(u, v, k)
        assert c0 == c1 == cs
        assert np.array_equal(l0, ls) and np.array_equal(l1, ls)


def test_components_of_a_plane_split_in_two(monkeypatch):
    V, F = plane(10.0, 60)
    c = V[F].mean(axis=1)
    F = F[np.abs(c[:, 0]) > 0.5]                                 # a gap down the middle
    u, v = F.ravel(), np.roll(F, -1, axis=1).ravel()
    (c0, l0), (c1, l1) = _both(monkeypatch, components, u, v, len(V))
    assert np.array_equal(l0, l1)
    used = np.unique(F)
    assert len(np.unique(l1[used])) == 2
