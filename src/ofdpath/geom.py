"""Geometry helpers shared by every stage: unit vectors and per-face quantities.

One source for each fact: a stage that needs a unit vector or a face gradient imports it from
here rather than keeping its own copy.
"""

from __future__ import annotations

import numpy as np

from ofdpath._types import FloatArray, IntArray

__all__ = ["unit", "face_gradients"]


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
