"""Grouping of equal keys and connected components, compiled for large inputs.

The mesh intake groups millions of keys (welding a triangle soup, finding duplicate faces and
shared edges) and labels connected components of half-edge and face graphs. Sorting and
``scipy.sparse.csgraph`` do both, but at a million triangles the sorts and the sparse-matrix
round trips were most of the intake time. From ``_jit.NUMBA_MIN`` elements the same results
come from one hash-table pass (grouping) and a union-find pass (components), compiled with
numba; below it, and without numba, the numpy/scipy path runs. Both paths return identical
arrays (tests/surface/test_graph.py).
"""

from __future__ import annotations

import numpy as np

from ofdpath import _jit
from ofdpath._types import IntArray


def group(key: IntArray) -> tuple[IntArray, IntArray]:
    """Group equal int64 keys: ``(inverse, first)``.

    ``inverse[i]`` is the group of ``key[i]``; groups are numbered in the order of their first
    occurrence, and ``first[g]`` is the index of that occurrence (so ``key[first]`` are the
    distinct keys in input order, and no duplicates gives the identity).

    Examples
    --------
    >>> inv, first = group(np.array([7, 3, 7, 5, 3]))
    >>> inv.tolist(), first.tolist()
    ([0, 1, 0, 2, 1], [0, 1, 3])
    """
    key = np.ascontiguousarray(key, dtype=np.int64).ravel()
    if len(key) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    kern = _kernels() if len(key) >= _jit.NUMBA_MIN else None
    if kern is not None:
        return kern[0](key)
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    if len(first) == len(key):
        return np.arange(len(key)), np.arange(len(key))
    # np.unique numbers groups by key; renumber them by first occurrence.
    rank_order = np.argsort(first)
    rank = np.empty(len(first), dtype=np.int64)
    rank[rank_order] = np.arange(len(first))
    return rank[inverse.ravel()], first[rank_order]


def components(u: IntArray, v: IntArray, n: int) -> tuple[int, IntArray]:
    """Connected components of the undirected graph on nodes ``0..n-1`` with edges ``u - v``.

    Returns ``(count, labels)`` numbered as ``scipy.sparse.csgraph.connected_components``
    numbers them: by the smallest node of each component, in increasing order.

    Examples
    --------
    >>> components(np.array([3, 1]), np.array([0, 4]), 5)
    (3, array([0, 1, 2, 0, 1]))
    """
    u = np.ascontiguousarray(u, dtype=np.int64).ravel()
    v = np.ascontiguousarray(v, dtype=np.int64).ravel()
    if n == 0:
        return 0, np.zeros(0, dtype=np.int64)
    kern = _kernels() if max(n, len(u)) >= _jit.NUMBA_MIN else None
    if kern is not None:
        lab = np.empty(n, dtype=np.int64)
        count = kern[1](u, v, n, lab)
        return int(count), lab
    # Imported here: the CLI reads the intake's defaults to build its parser (intake -> geom ->
    # graph), and scipy.sparse would add 130 ms (python -X importtime) to every start-up.
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(len(u), dtype=np.int8), (u, v)), shape=(n, n))
    count, lab = connected_components(g, directed=False)
    return int(count), lab.astype(np.int64)


# ----------------------------------------------------------------------------- compiled


def _group_py(key):  # pragma: no cover - compiled by numba
    n = key.shape[0]
    bits = 1
    while (1 << bits) < 2 * n:
        bits += 1
    mask = (1 << bits) - 1
    table = np.full(1 << bits, -1, dtype=np.int64)
    inv = np.empty(n, dtype=np.int64)
    first = np.empty(n, dtype=np.int64)
    k = 0
    mult = np.uint64(0x9E3779B97F4A7C15)   # Fibonacci hashing: the top bits of key * 2^64/phi
    shift = np.uint64(64 - bits)
    for i in range(n):
        kk = key[i]
        h = np.int64((np.uint64(kk) * mult) >> shift)
        while True:  # linear probing
            g = table[h]
            if g < 0:
                table[h] = k
                first[k] = i
                inv[i] = k
                k += 1
                break
            if key[first[g]] == kk:
                inv[i] = g
                break
            h = (h + 1) & mask
    return inv, first[:k].copy()


def _components_py(u, v, n, lab):  # pragma: no cover - compiled by numba
    parent = np.arange(n)
    for e in range(u.shape[0]):
        a = u[e]
        while parent[a] != a:  # path halving
            parent[a] = parent[parent[a]]
            a = parent[a]
        b = v[e]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a < b:  # the root is always the smallest node of its set
            parent[b] = a
        elif b < a:
            parent[a] = b
    count = 0
    for i in range(n):
        r = i
        while parent[r] != r:
            r = parent[r]
        if r == i:
            lab[i] = count
            count += 1
        else:
            lab[i] = lab[r]
    return count


def _kernels():
    """(group, components) compiled with numba, or None when numba is not importable."""
    return _jit.compiled(globals(), ("_group_py", "_components_py"))
