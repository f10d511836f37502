"""The strip width along tracks (eq 2.1 with the normal curvature ACROSS the feed): the track
stage's spacing rule reads it through :class:`WidthModel`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ofdpath._types import FloatArray, IntArray
from ofdpath.config import ToolConfig
from ofdpath.field.ofd import flat_strip_width, strip_width, widths
from ofdpath.machine.shape import fixed_width, incl_beta
from ofdpath.surface.curvature import interpolate

__all__ = ["WidthModel", "track_widths", "every"]


class WidthModel:
    """Strip width at points of the surface for a feed along ``tangent`` (eq 2.1).

    Parameters
    ----------
    tool : ToolConfig
    curv : Curvature or None
        Per-vertex curvature of ``F``'s mesh; None = flat everywhere (``w = sqrt(8 h r)``).
    F : (m, 3) int64, faces the curvature belongs to.
    width_fn : callable ``kappa (k,) -> w (k,)`` in mm; default :func:`ofdpath.field.ofd.strip_width`;
        for a flat or bull-nose cutter ``(kappa_across, kappa_along) -> w`` (default
        :func:`ofdpath.field.ofd.widths`: the width at the lead the curvatures ask for).
    axis : (3,) float, optional: a flat or bull-nose cutter held on this fixed axis; the width
        then follows the axis's inclination to the normal and its lean's azimuth from the
        feed (:func:`ofdpath.machine.shape.fixed_width`), and ``width_fn`` is
        ``(kappa_across, incl, beta, kappa_along) -> w``.
    min_factor, max_factor : the width is clipped to ``[min, max] * sqrt(8 h r)`` (guards
        ``r κ → 1`` where eq 2.1 grows without bound and very sharp convex edges); for another
        cutter to ``[min, 1] * `` its largest strip (0.95 of its diameter).
    """

    def __init__(self, tool: ToolConfig, curv=None, F: IntArray | None = None, *,
                 width_fn: Callable[[FloatArray], FloatArray] | None = None,
                 min_factor: float = 0.1, max_factor: float = 3.0,
                 axis: FloatArray | None = None) -> None:
        self.tool = tool
        self.curv = curv
        self.F = F
        self.axis = None if axis is None or tool.is_ball else np.asarray(axis, float)
        self.flat = flat_strip_width(tool)
        if width_fn is None:
            if self.axis is not None:
                def width_fn(kappa, incl, beta, k_along):
                    return fixed_width(tool, incl, beta, kappa, k_along)
            elif tool.is_ball:
                def width_fn(kappa):
                    return strip_width(kappa, tool=tool)
            else:
                def width_fn(kappa, k_along):
                    return widths(kappa, k_along, tool=tool)[0]
        self.width_fn = width_fn
        self.lo, self.hi = min_factor * self.flat, max_factor * self.flat
        if not tool.is_ball:
            self.hi = min(self.hi, 0.95 * 2.0 * tool.radius_mm)

    def curvatures(self, face: IntArray, bary: FloatArray, normal: FloatArray,
                   tangent: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Normal curvatures ``(k,)`` across and along feeds along ``tangent`` (0 without a
        curvature)."""
        k = len(face)
        kappa = np.zeros(k)
        along = np.zeros(k)
        ok = every(face >= 0)
        if self.curv is not None and (isinstance(ok, slice) or ok.any()):
            perp = np.cross(normal[ok], tangent[ok])
            kappa[ok] = interpolate(self.curv, self.F, face[ok], bary[ok], perp)
            if not self.tool.is_ball:
                along[ok] = interpolate(self.curv, self.F, face[ok], bary[ok], tangent[ok])
        return kappa, along

    def across(self, face: IntArray, bary: FloatArray, normal: FloatArray,
               tangent: FloatArray) -> FloatArray:
        """Widths ``(k,)`` mm at points ``(face, bary)`` for feeds along ``tangent (k, 3)``."""
        kappa, along = self.curvatures(face, bary, normal, tangent)
        if self.axis is not None:
            incl, beta = incl_beta(normal, tangent, self.axis)
            w = np.asarray(self.width_fn(np.nan_to_num(kappa, nan=0.0), incl, beta,
                                         np.nan_to_num(along, nan=0.0)), float)
            return np.clip(np.where(np.isfinite(w), w, self.lo), self.lo, self.hi)
        return self.of_curvature(kappa, along)

    def of_curvature(self, kappa: FloatArray, k_along: FloatArray | None = None) -> FloatArray:
        """Widths ``(k,)`` mm for normal curvatures ``kappa (k,)`` across the feed (eq 2.1,
        the paper's sign) and, for a flat or bull-nose cutter, ``k_along`` along it (default
        0), clipped like :meth:`across`."""
        kappa = np.asarray(kappa, dtype=float).ravel()
        if self.tool.is_ball:
            w = self.width_fn(np.nan_to_num(kappa, nan=0.0))
        else:
            kf = np.zeros(len(kappa)) if k_along is None else np.asarray(k_along, float).ravel()
            w = self.width_fn(np.nan_to_num(kappa, nan=0.0), np.nan_to_num(kf, nan=0.0))
        w = np.asarray(w, dtype=float).reshape(len(kappa))
        # NaN: the ball does not fit (r κ >= 1); those samples are unreachable anyway.
        w = np.where(np.isfinite(w), w, self.hi)
        return np.clip(w, self.lo, self.hi)


def track_widths(smap, width: WidthModel, face, bary, normal, tangent) -> FloatArray:
    """Strip width at samples of any shape ``(...)`` (NaN outside)."""
    shp = face.shape
    f = face.reshape(-1)
    w = np.full(len(f), np.nan)
    ok = f >= 0
    t = tangent.reshape(-1, 3)
    ok &= np.isfinite(t[:, 0]) & np.isfinite(t[:, 1]) & np.isfinite(t[:, 2])
    ok = every(ok)
    if isinstance(ok, slice) or ok.any():
        w[ok] = width.across(f[ok], bary.reshape(-1, 3)[ok], normal.reshape(-1, 3)[ok],
                             tangent.reshape(-1, 3)[ok])
    return w.reshape(shp)


def every(mask: np.ndarray) -> np.ndarray | slice:
    """``mask``, or ``slice(None)`` when it selects every element: indexing with it then takes
    views instead of copies (the level-set widths select all the million faces of a mesh, on
    every candidate), with the same values either way."""
    return slice(None) if mask.all() else mask
