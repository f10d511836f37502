"""The taut string through a tube of bounds over arc length, with its compiled funnel kernel:
the tool-axis stage (:mod:`ofdpath.machine.axis`) turns the table through its C tube with it.
"""

from __future__ import annotations

import numpy as np

from ofdpath import _jit
from ofdpath._types import FloatArray

__all__ = ["taut_string", "taut_vertices"]


def _taut_side(c, q, px, X, Y, head, tail, vx, vy, m):  # pragma: no cover - see _taut_py
    """Add the gate point ``(px, q)`` to chain ``c`` of :func:`_taut_py`'s funnel.

    Chain 0 holds upper bounds as y, chain 1 lower bounds as -y, so that both are the same
    convex chain seen from their own side. The point prunes its chain's tail; while it lies
    beyond the other chain's first edge from the apex, the string must pass that chain's next
    point, which becomes the apex (a vertex of the string, written to ``vx, vy``). Returns the
    vertex count."""
    o = 1 - c
    sign_o = -1.0 if c == 0 else 1.0     # y of chain o's values
    t = tail[c]
    while t - head[c] >= 2 and ((q - Y[c, t - 2]) * (X[c, t - 1] - X[c, t - 2])
                                <= (Y[c, t - 1] - Y[c, t - 2]) * (px - X[c, t - 2])):
        t -= 1
    h = head[o]
    moved = False
    while tail[o] - h >= 2 and ((-q - Y[o, h]) * (X[o, h + 1] - X[o, h])
                                >= (Y[o, h + 1] - Y[o, h]) * (px - X[o, h])):
        h += 1
        vx[m] = X[o, h]
        vy[m] = sign_o * Y[o, h]
        m += 1
        moved = True
    head[o] = h
    if moved:
        X[c, t] = X[o, h]
        Y[c, t] = -Y[o, h]
        head[c] = t
        t += 1
    X[c, t] = px
    Y[c, t] = q
    tail[c] = t + 1
    return m


def _taut_py(x, lo, hi, vx, vy):  # pragma: no cover - compiled by numba (tested through taut_string)
    """The taut string through the gates ``lo[k] <= y <= hi[k]`` at strictly increasing
    ``x[k]``, from ``(x[0], lo[0])`` to ``(x[-1], lo[-1])`` (the end gates are points).

    A funnel of two chains from the apex (:func:`_taut_side`): the upper bounds the string may
    touch and the lower ones. O(N) amortised. Writes the vertices into ``vx, vy`` and returns
    their count.
    """
    n = x.shape[0]
    cap = 3 * n + 3
    X = np.empty((2, cap))
    Y = np.empty((2, cap))
    head = np.zeros(2, np.int64)
    tail = np.ones(2, np.int64)
    X[0, 0] = X[1, 0] = x[0]
    Y[0, 0] = lo[0]
    Y[1, 0] = -lo[0]
    vx[0] = x[0]
    vy[0] = lo[0]
    m = 1
    for k in range(1, n):
        m = _taut_side_jit(0, hi[k], x[k], X, Y, head, tail, vx, vy, m)
        m = _taut_side_jit(1, -lo[k], x[k], X, Y, head, tail, vx, vy, m)
        if tail[0] + 3 >= cap or tail[1] + 3 >= cap:  # compact the chains (never in practice)
            for c in range(2):
                cnt = tail[c] - head[c]
                X[c, :cnt] = X[c, head[c]:tail[c]].copy()
                Y[c, :cnt] = Y[c, head[c]:tail[c]].copy()
                head[c] = 0
                tail[c] = cnt
    # The end is in both chains; at most one bends between the apex and it.
    c = 0 if tail[0] - head[0] > 2 else 1
    for i in range(head[c] + 1, tail[c]):
        vx[m] = X[c, i]
        vy[m] = Y[c, i] if c == 0 else -Y[c, i]
        m += 1
    return m


_taut_side_jit = _taut_side


def taut_vertices(x: FloatArray, lo: FloatArray, hi: FloatArray, *,
                  compiled: bool | None = None) -> tuple[FloatArray, FloatArray]:
    """Vertices of one taut string through the gates ``lo[k] <= y <= hi[k]``.

    Parameters
    ----------
    x : (n,) float, strictly increasing gate positions.
    lo, hi : (n,) float, the gates; the end gates are points (``lo == hi`` there).
    compiled : True: the numba kernel (its Python source when numba is missing); False: the
        Python one; None: compiled from :data:`ofdpath._jit.NUMBA_MIN` gates.

    Returns
    -------
    vx, vy : (m,) float, the string's vertices from ``(x[0], lo[0])`` to ``(x[-1], lo[-1])``.
    """
    n = len(x)
    use = n >= _jit.NUMBA_MIN if compiled is None else compiled
    kern = _jit.compiled(globals(), ("_taut_py",), helpers={"_taut_side_jit": "_taut_side"}) \
        if use else None
    run = kern[0] if kern else _taut_py
    vx = np.empty(3 * n + 3)
    vy = np.empty_like(vx)
    m = run(x, lo, hi, vx, vy)
    return vx[:m], vy[:m]


def taut_string(s: np.ndarray, piece: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """The shortest path through the tube ``lo <= y <= hi`` over arc length ``s``.

    Each run of equal ``piece`` is one string, from its first gate to its last, held there
    at ``start`` and ``end`` (the values at those points, clipped into their gates); points
    with an infinite bound are no gates (the string passes them straight, and keeps its end
    values before the first gate and after the last). Among all paths through the tube the
    taut string minimises every sum of a convex function of the slope, e.g. eq 2.8's
    Σ l_k max(1/F0, |dC/ds|/v_C): it is the least rotary time any path through the tube
    can take, and it keeps the least steepest slope. Returns y at every point.
    """
    s = np.asarray(s, np.float64)
    n = len(s)
    y = np.zeros(n)
    if n == 0:
        return y
    piece = np.asarray(piece)
    bounds = np.flatnonzero(np.concatenate([[True], piece[1:] != piece[:-1], [True]]))
    use = n >= _jit.NUMBA_MIN
    for a, b in zip(bounds[:-1], bounds[1:]):
        gate = np.isfinite(lo[a:b]) & np.isfinite(hi[a:b])
        if not gate.any():
            y[a:b] = start[a]
            continue
        idx = a + np.flatnonzero(gate)
        g_lo = np.minimum(lo[idx], hi[idx]).astype(np.float64)
        g_hi = np.maximum(lo[idx], hi[idx]).astype(np.float64)
        g_lo[0] = g_hi[0] = np.clip(start[idx[0]], g_lo[0], g_hi[0])
        g_lo[-1] = g_hi[-1] = np.clip(end[idx[-1]], g_lo[-1], g_hi[-1])
        if len(idx) == 1:
            y[a:b] = g_lo[0]
            continue
        # Strictly increasing x (a point the contact does not leave is a hair further on).
        x = s[idx] + 1e-9 * np.arange(len(idx))
        vx, vy = taut_vertices(x, g_lo, g_hi, compiled=use)
        xs = s[a:b] + 1e-9 * np.interp(np.arange(a, b), idx, np.arange(len(idx)))
        y[a:b] = np.interp(xs, vx, vy)
    return y
