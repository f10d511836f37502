"""Cutter shapes: ball, bull-nose (toroidal) and flat end mills, inclined to the surface.

Every cutter is described by its radius ``R`` and corner radius ``rc`` (``rc = R`` a ball,
``0 < rc < R`` a bull-nose, ``rc = 0`` a flat end mill). Its cutting part is the Minkowski sum
of a *core* and a ball of radius ``rc``: the core is the cylinder of radius ``a = R - rc`` on
the axis from ``rc`` above the tip (the programmed point, the centre of the cutter's bottom)
upward. A ball's core is a segment of its axis, a flat end mill's core is the cutter itself.

Contact. At a contact point ``p`` with unit surface normal ``n`` (toward the tool) and tool
axis ``u``, the corner ball's centre is ``p + rc n`` and lies on the core's bottom circle, on
the side the normal leans to: the tip is

    tip = p + rc n + a e - rc u,     e = unit(n - (n.u) u)                  (contact -> tip)

(for a ball ``a = 0``: ``tip = p + r n - r u``).

Inclination. A flat or bull-nose cutter is inclined by a *lead* ``λ`` in the feed direction
``f``: ``u = cos λ n + sin λ f``. Its bottom circle, seen along the feed, is an ellipse of
semi-axes ``a`` and ``a sin λ``; the cutter's profile across the feed is that ellipse offset
by ``rc``. Its radius of curvature at the contact is the *effective radius*

    R_eff = a / sin λ + rc                                                  (1)

(the Meusnier radius of the torus's parallel circle at a normal inclined by ``λ`` to the axis:
Lee, "Admissible tool orientation control of gouging avoidance for 5-axis complex surface
machining", CAD 29(7), 1997; Rao and Sarma, "Effect of tool inclination on the machining of
sculptured surfaces", IJMTM 40, 2000). On a plane the passes ``s`` apart leave the height of
the exact profile at ``s/2`` (:func:`plane_width` inverts it): for a flat end mill about
``s² sin λ / (8R)``. Across a surface of normal curvature ``κ`` across the feed (concave
positive, the paper's sign) the width follows eq 2.1 with ``R_eff`` for ``r``, to second
order: ``w = w_plane / sqrt(1 - R_eff κ)`` (:func:`strip_width`).

Local gouging. The cutter must not cut into the surface near the contact: across the feed its
effective radius must stay below the concave radius (``R_eff κ_across < m``), along the feed
its heel, ``2a`` behind the contact and ``2a sin λ`` above the tangent plane, must clear the
surface's rise ``2a² κ_along`` (``sin λ > a κ_along / m``), and its corner must fit the
curvature along the feed (``rc κ_along < m``), with the margin ``m`` (:data:`GOUGE_MARGIN`).
The smallest such lead in ``[lead_min, lead_max]`` gives the widest strip
(:func:`lead_for`): the strip narrows monotonically as the lead grows. The global checks
(drop-cutter along the axis, the simulation) follow in cutter location and verification.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ofdpath._types import FloatArray
from ofdpath.config import ToolConfig

#: Share of the concave radius (across) and of the heel's clearance (along the feed) the
#: cutter may use: the curvature estimate of a mesh is a few per cent off.
GOUGE_MARGIN = 0.8
#: A strip never spans more than this share of the cutter's diameter.
MAX_WIDTH_SHARE = 0.95
#: The tool axis of a flat or bull-nose cutter is drawn within this angle of its ideal axis,
#: turning the machine as evenly as it can (:func:`ofdpath.machine.axis.taut_axes`): the
#: ideal axis leans this much more than the surface needs, and the strips are planned for
#: twice this much more.
AXIS_HOLD_DEG = 1.0


def effective_radius(tool: ToolConfig, lead_rad: float | FloatArray) -> FloatArray:
    """Radius of curvature of the cutter's profile across the feed at the contact, eq (1):
    ``a / sin λ + rc`` (``R`` for a ball)."""
    lam = np.asarray(lead_rad, float)
    if tool.is_ball:
        return np.full(lam.shape, tool.radius_mm)
    a, rc = tool.core_radius_mm, tool.corner_radius_mm
    with np.errstate(divide="ignore"):
        return a / np.sin(lam) + rc


def profile(tool: ToolConfig, lead_rad: float, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The cutter's profile across the feed at lead ``λ``: points ``(X, Z)`` (mm) of its
    lower half for the parameter ``t`` in [0, π/2], ``Z`` above the contact, ``X`` across."""
    t = np.asarray(t, float)
    lam = np.asarray(lead_rad, float)
    if tool.is_ball:
        r = tool.radius_mm
        return r * np.sin(t), r * (1.0 - np.cos(t))
    a, rc = tool.core_radius_mm, tool.corner_radius_mm
    b = a * np.sin(lam)
    nx, nz = b * np.sin(t), -a * np.cos(t)
    ln = np.sqrt(nx * nx + nz * nz)
    ln = np.where(ln > 0, ln, 1.0)
    X = a * np.sin(t) + rc * nx / ln
    Z = b * (1.0 - np.cos(t)) + rc * (1.0 + nz / ln)
    return X, Z


def plane_width(tool: ToolConfig, h_mm: float, lead_rad: float | FloatArray) -> FloatArray:
    """Spacing ``s`` of parallel passes on a plane whose scallop is ``h_mm``: twice the
    profile's ``X`` where its ``Z`` reaches ``h`` (bisection on ``t``), at most
    :data:`MAX_WIDTH_SHARE` of the diameter."""
    lam = np.atleast_1d(np.asarray(lead_rad, float))
    lo = np.zeros(lam.shape)
    hi = np.full(lam.shape, 0.5 * np.pi)
    _, ztop = profile(tool, lam, hi)
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        _, z = profile(tool, lam, mid)
        below = z < h_mm
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    X, _ = profile(tool, lam, 0.5 * (lo + hi))
    w = np.where(ztop <= h_mm, 2.0 * tool.radius_mm, 2.0 * X)
    w = np.minimum(w, MAX_WIDTH_SHARE * 2.0 * tool.radius_mm)
    return w.reshape(np.shape(lead_rad)) if np.ndim(lead_rad) else w.reshape(())


def lead_for(tool: ToolConfig, k_across: FloatArray, k_along: FloatArray) -> FloatArray:
    """Smallest admissible lead (rad) for normal curvatures across and along the feed
    (1/mm, concave positive); NaN where no lead in ``[lead_min, lead_max]`` avoids a local
    gouge. A ball needs none (0)."""
    ka = np.asarray(k_across, float)
    kf = np.asarray(k_along, float)
    shape = np.broadcast(ka, kf).shape
    if tool.is_ball:
        return np.zeros(shape)
    a, rc, m = tool.core_radius_mm, tool.corner_radius_mm, GOUGE_MARGIN
    ka = np.broadcast_to(ka, shape)
    kf = np.broadcast_to(kf, shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = m - rc * ka
        s1 = np.where(ka > 0, a * ka / np.where(den > 0, den, 1.0), 0.0)
        s1 = np.where((ka > 0) & (den <= 0), np.inf, s1)
        s2 = np.where(kf > 0, a * kf / m, 0.0)
        s2 = np.where(rc * kf >= m, np.inf, s2)
    s = np.maximum(s1, s2)
    lo, hi = math.radians(tool.lead_min_deg), math.radians(tool.lead_max_deg)
    with np.errstate(invalid="ignore"):
        lam = np.where(s < 1.0, np.arcsin(np.clip(s, 0.0, 1.0)), np.inf)
    lam = np.maximum(lam, lo)
    return np.where(lam <= hi + 1e-12, lam, np.nan)


@lru_cache(maxsize=16)
def _width_table(R: float, rc: float, h: float, lam_lo: float, lam_hi: float):
    """Strip widths of the exact profile against a surface circle: for leads ``lam`` and
    ``q = R_eff κ`` (concave positive) the half-width ``X`` where the profile's height above
    the surface's second-order section, ``Z - κ X² / 2``, first reaches ``h``."""
    tool = ToolConfig(radius_mm=R, corner_radius_mm=rc if 0 < rc < R else None,
                      shape="bullnose" if 0 < rc < R else "flat", scallop_mm=h)
    lam = np.linspace(lam_lo, lam_hi, 48)
    q = np.concatenate([-np.geomspace(200.0, 0.01, 60), np.linspace(0.0, 0.95, 40)])
    t = np.linspace(0.0, 0.5 * np.pi, 801)
    X, Z = profile(tool, lam[:, None, None], t[None, None, :])
    kap = q[None, :, None] / effective_radius(tool, lam)[:, None, None]
    g = Z - 0.5 * kap * X * X
    above = g >= h
    first = np.argmax(above, axis=2)
    hit = above.any(axis=2)
    k1 = np.clip(first, 1, len(t) - 1)
    li, qi = np.meshgrid(np.arange(len(lam)), np.arange(len(q)), indexing="ij")
    g0, g1 = g[li, qi, k1 - 1], g[li, qi, k1]
    x0, x1 = np.broadcast_to(X, g.shape)[li, qi, k1 - 1], np.broadcast_to(X, g.shape)[li, qi, k1]
    fr = np.clip((h - g0) / np.where(g1 > g0, g1 - g0, 1.0), 0.0, 1.0)
    w = 2.0 * (x0 + fr * (x1 - x0))
    w = np.where(hit, w, 2.0 * R)
    return lam, q, np.minimum(w, MAX_WIDTH_SHARE * 2.0 * R)


def strip_width(tool: ToolConfig, k_across: FloatArray, k_along: FloatArray,
                lead_rad: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Strip width (mm) and lead (rad) of a flat or bull-nose cutter for a feed whose normal
    curvatures across and along are ``k_across``, ``k_along`` (concave positive).

    The lead is :func:`lead_for`'s unless given. The width is where the exact profile
    (:func:`profile`) at that lead plus ``2 AXIS_HOLD_DEG`` (the most the held axis leans),
    over the surface's section across the feed (a parabola of curvature ``κ_across``), first
    rises ``h``: from a table over lead and ``R_eff κ`` (interpolated). On a plane it is
    :func:`plane_width`; to second order eq 2.1 with ``R_eff`` for ``r``. NaN where the cutter
    does not fit.
    """
    ka = np.asarray(k_across, float)
    lam = lead_for(tool, ka, k_along) if lead_rad is None else np.asarray(lead_rad, float)
    lam = np.broadcast_to(lam, np.broadcast(ka, lam).shape)
    ka = np.broadcast_to(ka, lam.shape)
    w = np.full(lam.shape, np.nan)
    ok = np.isfinite(lam)
    if ok.any():
        hold = 2.0 * math.radians(AXIS_HOLD_DEG)
        lam_w = lam[ok] + hold
        lam_g, q_g, table = _width_table(tool.radius_mm, tool.corner_radius_mm, tool.scallop_mm,
                                         math.radians(tool.lead_min_deg) + hold,
                                         math.radians(tool.lead_max_deg) + hold)
        q = effective_radius(tool, lam_w) * ka[ok]
        fits = q < 0.95
        qc = np.clip(q, q_g[0], q_g[-1])
        fl = np.clip((lam_w - lam_g[0]) / (lam_g[1] - lam_g[0]), 0, len(lam_g) - 1.000001)
        i0 = np.floor(fl).astype(np.int64)
        a = fl - i0
        j0 = np.clip(np.searchsorted(q_g, qc, side="right") - 1, 0, len(q_g) - 2)
        b = (qc - q_g[j0]) / (q_g[j0 + 1] - q_g[j0])
        wq = ((1 - a) * (1 - b) * table[i0, j0] + a * (1 - b) * table[i0 + 1, j0]
              + (1 - a) * b * table[i0, j0 + 1] + a * b * table[i0 + 1, j0 + 1])
        # Beyond the table's most convex q the width shrinks like eq 2.1's sqrt(1 - q).
        wq = np.where(q < q_g[0], wq * np.sqrt((1 - q_g[0]) / (1 - np.minimum(q, q_g[0]))), wq)
        w[ok] = np.where(fits, wq, np.nan)
    return w, lam


def flat_width(tool: ToolConfig) -> float:
    """Strip width on a plane at the smallest lead, as :func:`strip_width` plans it (the
    ball's ``sqrt(8 h r)``)."""
    if tool.is_ball:
        return float(np.sqrt(8.0 * tool.scallop_mm * tool.radius_mm))
    return float(plane_width(tool, tool.scallop_mm,
                             math.radians(tool.lead_min_deg + 2.0 * AXIS_HOLD_DEG)))


def lead_axes(normal: FloatArray, feed: FloatArray, lead_rad: FloatArray) -> FloatArray:
    """Tool axes ``cos λ n + sin λ f`` (f projected into the tangent plane)."""
    n = np.asarray(normal, float)
    f = np.asarray(feed, float)
    f = f - np.sum(f * n, axis=1, keepdims=True) * n
    ln = np.linalg.norm(f, axis=1, keepdims=True)
    f = np.where(ln > 1e-12, f / np.where(ln > 1e-12, ln, 1.0), 0.0)
    lam = np.asarray(lead_rad, float).reshape(-1, 1)
    u = np.cos(lam) * n + np.sin(lam) * f
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def lead_tilt(normal: FloatArray, axis: FloatArray, feed: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The inclination of tool axes to the surface (rad): the *lead* ``λ >= 0`` in the feed
    plane (spanned by the normal ``n`` and the feed ``f``, projected into the tangent plane)
    and the *tilt* ``θ`` across it, so that ``u = cos θ (cos λ n + sin λ f') + sin θ s`` with
    ``f' = ±f`` the sense the axis leans to and ``s = n × f'``. ``u = cos λ n + sin λ f``
    (:func:`lead_axes`) has lead ``λ`` and tilt 0, whichever sense it travels. NaN where the
    feed is not defined (zero)."""
    n = np.asarray(normal, float)
    u = np.asarray(axis, float)
    f = np.asarray(feed, float)
    f = f - np.sum(f * n, axis=1, keepdims=True) * n
    ln = np.linalg.norm(f, axis=1)
    ok = ln > 1e-9
    f = f / np.where(ok, ln, 1.0)[:, None]
    uf = np.sum(u * f, axis=1)
    f = np.where((uf < 0)[:, None], -f, f)
    un = np.sum(u * n, axis=1)
    us = np.sum(u * np.cross(n, f), axis=1)
    lead = np.arctan2(np.abs(uf), un)
    tilt = np.arcsin(np.clip(us, -1.0, 1.0))
    return np.where(ok, lead, np.nan), np.where(ok, tilt, np.nan)


def tip_from_contact(tool: ToolConfig, cc: FloatArray, normal: FloatArray,
                     axis: FloatArray) -> FloatArray:
    """Tool tips (N, 3) that put the cutter's surface on ``cc`` with the normal ``normal``
    (see the module docstring); where the axis is along the normal a flat bottom touches at
    its centre."""
    cc = np.asarray(cc, float)
    n = np.asarray(normal, float)
    u = np.asarray(axis, float)
    rc, a = tool.corner_radius_mm, tool.core_radius_mm
    e = n - np.sum(n * u, axis=1, keepdims=True) * u
    le = np.linalg.norm(e, axis=1, keepdims=True)
    e = np.where(le > 1e-9, e / np.where(le > 1e-9, le, 1.0), 0.0)
    return cc + rc * n + a * e - rc * u


# --------------------------------------------------------------------------- signed distance

def sdf_point(qx, qy, qz, tx, ty, tz, ux, uy, uz, a, rc, top):
    """Signed distance (mm) of a point to the cutter's cutting part at tip ``t``, axis ``u``:
    the core (cylinder of radius ``a`` from ``rc`` to ``top`` above the tip) grown by ``rc``.
    Plain scalar Python, compiled into the kernels that call it (:mod:`ofdpath.check.sweep`)."""
    dx, dy, dz = qx - tx, qy - ty, qz - tz
    z = dx * ux + dy * uy + dz * uz
    rx, ry, rz = dx - z * ux, dy - z * uy, dz - z * uz
    rho = math.sqrt(rx * rx + ry * ry + rz * rz)
    er = rho - a
    ez = max(rc - z, z - top)
    if er <= 0.0 and ez <= 0.0:
        return max(er, ez) - rc
    er = max(er, 0.0)
    ez = max(ez, 0.0)
    return math.sqrt(er * er + ez * ez) - rc


def sdf(tool: ToolConfig, Q: FloatArray, tip: FloatArray, axis: FloatArray,
        top_mm: float | None = None) -> FloatArray:
    """Signed distance (mm, negative inside) of points ``Q (k, 3)`` to the cutter at ``tip``,
    ``axis`` (one each, or one per point); numpy, for tests and small sets."""
    Q = np.asarray(Q, float)
    t = np.broadcast_to(np.asarray(tip, float), Q.shape)
    u = np.broadcast_to(np.asarray(axis, float), Q.shape)
    top = 4.0 * tool.radius_mm if top_mm is None else float(top_mm)
    a, rc = tool.core_radius_mm, tool.corner_radius_mm
    d = Q - t
    z = np.sum(d * u, axis=1)
    rho = np.linalg.norm(d - z[:, None] * u, axis=1)
    er = rho - a
    ez = np.maximum(rc - z, z - top)
    inside = (er <= 0) & (ez <= 0)
    out = np.hypot(np.maximum(er, 0), np.maximum(ez, 0))
    return np.where(inside, np.maximum(er, ez), out) - rc

