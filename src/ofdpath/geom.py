"""Geometry helpers shared by every stage: unit vectors and per-face quantities.

One source for each fact: a stage that needs a unit vector or a face gradient imports it from
here rather than keeping its own copy.
"""

from __future__ import annotations

import numpy as np

from ofdpath._types import FloatArray, IntArray

__all__ = ["unit", "face_gradients", "sharp_corners"]


def unit(v: FloatArray, axis: int = -1) -> FloatArray:
    """``v`` scaled to unit length along ``axis``; zero vectors stay zero.

    Parameters
    ----------
    v : (..., 3) float
    axis : the axis holding the components.

    Examples
    --------
    >>> unit(np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])).tolist()
    [[0.6, 0.8, 0.0], [0.0, 0.0, 0.0]]
    """
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def face_gradients(V: FloatArray, F: IntArray, phi: FloatArray) -> FloatArray:
    """Surface gradient of the piecewise-linear ``phi (n,)`` on each face.

    Parameters
    ----------
    V : (n, 3) float, mm
    F : (m, 3) int
    phi : (n,) float, any unit

    Returns
    -------
    (m, 3) float, units of phi per mm (zero on degenerate faces).
    """
    P = V[F]
    E = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]], axis=2)          # (m, 3, 2)
    df = np.stack([phi[F[:, 1]] - phi[F[:, 0]], phi[F[:, 2]] - phi[F[:, 0]]], axis=1)
    G = np.einsum("mki,mkj->mij", E, E)
    det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] * G[:, 1, 0]
    det = np.where(np.abs(det) > 1e-300, det, np.inf)
    Ginv = np.stack([np.stack([G[:, 1, 1], -G[:, 0, 1]], -1),
                     np.stack([-G[:, 1, 0], G[:, 0, 0]], -1)], 1) / det[:, None, None]
    return np.einsum("mki,mij,mj->mk", E, Ginv, df)


def sharp_corners(P: np.ndarray, *, min_turn_deg: float = 50.0, scale: float = 0.02) -> np.ndarray:
    """Indices of the sharp corners of a closed polyline ``P (k, 3)``.

    The turning angle at each vertex is measured between the chords to the points one
    ``scale`` of the perimeter before and after it, so that mesh noise does not count; each
    run of vertices above ``min_turn_deg`` is one corner (its sharpest vertex).
    """
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    L = s[-1]
    if L <= 0 or len(P) < 8:
        return np.zeros(0, np.int64)
    d = scale * L
    k = len(P)
    si = s[:-1]

    def at(q):
        q = np.mod(q, L)
        j = np.clip(np.searchsorted(s, q, side="right") - 1, 0, k - 1)
        f = ((q - s[j]) / np.maximum(seg[j], 1e-300))[:, None]
        return P[j] * (1 - f) + P[(j + 1) % k] * f

    a = P - at(si - d)
    b = at(si + d) - P
    cosang = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
    turn = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    hot = turn > min_turn_deg
    if hot.all() or not hot.any():
        return np.zeros(0, np.int64)
    # Runs of hot vertices on the closed loop, starting after a cold one.
    start = int(np.flatnonzero(~hot)[0])
    order = (np.arange(k) + start) % k
    h = hot[order]
    run_id = np.cumsum(np.diff(np.concatenate([[0], h.astype(int)])) == 1)
    out = []
    for r in np.unique(run_id[h]):
        idx = order[h & (run_id == r)]
        out.append(idx[np.argmax(turn[idx])])
    return np.asarray(out, np.int64)
