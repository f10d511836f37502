"""The hash grid of the compiled neighbour searches (the verifier's capsules, the swept
cutter's positions, the drop-cutter's triangles): points binned into cubic cells of side
``cs``, cell keys packed into one int64 (2^20 cells per axis, offset by 2^19), the points
sorted by key, and the run of each occupied cell found by binary search in a kernel."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ofdpath._types import FloatArray, IntArray

#: Key packing: cells per axis and the offset that makes cell indices non-negative.
W = 1 << 20
OFF = 1 << 19


@dataclass(frozen=True)
class HashGrid:
    """``order`` sorts the points by cell key; the occupied keys ``ukeys`` and the start of
    each one's run in ``order`` (``starts``, one more than ``ukeys``)."""

    origin: FloatArray
    cs: float
    order: IntArray
    ukeys: IntArray
    starts: IntArray


def hash_grid(points: FloatArray, cs: float, origin: FloatArray, span: float) -> HashGrid:
    """Bin ``points (k, 3)`` into cells of side ``cs`` from ``origin``; where ``span`` (the
    largest extent the searches reach from the origin) needs more than 2^19 cells, the cells
    grow to fit."""
    if span / cs >= OFF - 8:
        cs = span / (OFF - 8)
    ijk = np.floor((points - origin) / cs).astype(np.int64)
    keys = (ijk[:, 0] + OFF) + W * ((ijk[:, 1] + OFF) + W * (ijk[:, 2] + OFF))
    order = np.argsort(keys, kind="stable").astype(np.int64)
    ukeys, first = np.unique(keys[order], return_index=True)
    starts = np.append(first, len(keys)).astype(np.int64)
    return HashGrid(origin=np.asarray(origin, float), cs=float(cs), order=order,
                    ukeys=ukeys.astype(np.int64), starts=starts)


def cell_box(cx, cy, cz, reach, origin, cs):
    """``(i0, i1, j0, j1, k0, k1)``: the cells (inclusive ranges) of a grid of cell size ``cs``
    from ``origin`` that a box of half-width ``reach`` round ``(cx, cy, cz)`` touches. Plain
    scalar Python, compiled into the kernels that call it."""
    i0 = int(math.floor((cx - reach - origin[0]) / cs))
    i1 = int(math.floor((cx + reach - origin[0]) / cs))
    j0 = int(math.floor((cy - reach - origin[1]) / cs))
    j1 = int(math.floor((cy + reach - origin[1]) / cs))
    k0 = int(math.floor((cz - reach - origin[2]) / cs))
    k1 = int(math.floor((cz + reach - origin[2]) / cs))
    return i0, i1, j0, j1, k0, k1


def cell_run(ukeys, starts, ci, cj, ck):
    """``(start, end)`` in the grid's ``order`` of the points of cell ``(ci, cj, ck)``, empty
    when the cell holds none. Plain scalar Python, compiled into the kernels that call it."""
    key = (np.int64(ci) + OFF) + W * ((np.int64(cj) + OFF) + W * (np.int64(ck) + OFF))
    lo, hi = 0, ukeys.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if ukeys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    if lo >= ukeys.shape[0] or ukeys[lo] != key:
        return 0, 0
    return starts[lo], starts[lo + 1]
