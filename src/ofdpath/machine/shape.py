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
#: The tool axis of a flat or bull-nose cutter is held over stretches within this angle (in
#: both coordinates of its gnomonic projection) of its ideal axis, which leans √2 times this
#: more than the surface needs (:func:`ofdpath.machine.axis.held_axes`); the strips are planned
#: for every axis within ``√2`` times this of the ideal one (:func:`strip_width`). On the
#: demo surface (``ofdpath demo --tool bullnose:5:1``) 2, 2.5 and 3 deg gave 104.3, 104.0
#: and 104.2 s on the LinuxCNC model.
AXIS_HOLD_DEG = 3.0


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


def held_lead_margin() -> float:
    """How much more than the surface needs (rad) the ideal axis of a flat or bull-nose cutter
    leans: ``√2 AXIS_HOLD_DEG``, the most its held axis strays from it, so that the held axis
    never leans less than the surface (and ``--tool-lead``'s least) asks."""
    return math.sqrt(2.0) * math.radians(AXIS_HOLD_DEG)


def band_axes(lead_rad: float, band_rad: float, n: int = 16) -> tuple[FloatArray, FloatArray]:
    """Inclinations ``ι`` and lean azimuths ``β`` (rad) of the axes ``band_rad`` away from
    the axis leaned by ``lead_rad`` in the feed direction, all round (``n`` of them): the
    circle a held axis keeps within."""
    psi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    lam = np.asarray(lead_rad, float)[..., None]
    c, s = math.cos(band_rad), math.sin(band_rad)
    # Frame (f, s, n): the ideal axis, its derivative in lead, and the side.
    uf = c * np.sin(lam) + s * np.cos(psi) * np.cos(lam)
    un = c * np.cos(lam) - s * np.cos(psi) * np.sin(lam)
    us = s * np.sin(psi) * np.ones_like(lam)
    return np.arctan2(np.hypot(uf, us), un), np.arctan2(us, uf)


@lru_cache(maxsize=16)
def _band_table(R: float, rc: float, h: float, lam_lo: float, lam_hi: float, band_deg: float):
    """Strip widths over the needed lead ``λ`` and ``q = R_eff(λ + √2 d) κ`` (eq 1, concave
    positive) of the narrowest shadow of the axes a held axis may take: within
    ``√2 d`` of the axis leaned by ``λ + √2 d`` (:func:`band_axes`, ``d = band_deg``)."""
    tool = ToolConfig(radius_mm=R, corner_radius_mm=rc if 0 < rc < R else None,
                      shape="bullnose" if 0 < rc < R else "flat", scallop_mm=h)
    lam = np.linspace(lam_lo, lam_hi, 48)
    q = np.concatenate([-np.geomspace(200.0, 0.01, 60), np.linspace(0.0, 0.95, 40)])
    d = math.radians(band_deg)
    m = math.sqrt(2.0) * d
    incl, beta = band_axes(lam + m, m)
    kap = q[None, :] / effective_radius(tool, lam + m)[:, None]
    w = fixed_width(tool, incl[:, None, :], beta[:, None, :], kap[:, :, None])
    return lam, q, np.nanmin(np.where(np.isfinite(w), w, -np.inf), axis=2)


def strip_width(tool: ToolConfig, k_across: FloatArray, k_along: FloatArray,
                lead_rad: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Strip width (mm) and lead (rad) of a flat or bull-nose cutter for a feed whose normal
    curvatures across and along are ``k_across``, ``k_along`` (concave positive).

    The lead is :func:`lead_for`'s unless given. The tool axis stage leans the axis by that
    lead plus :func:`held_lead_margin` and holds it in stretches within that of each
    point's own (:func:`ofdpath.machine.axis.held_axes`); the width is the narrowest of the
    shadows of the axes on that circle (:func:`fixed_width` over :func:`band_axes`), over
    the surface's section across the feed (a parabola of curvature ``κ_across``): from a
    table over lead and ``R_eff κ`` (interpolated). On a plane at ``AXIS_HOLD_DEG = 0`` it
    is :func:`plane_width`; to second order eq 2.1 with ``R_eff`` for ``r``. NaN where the
    cutter does not fit.
    """
    ka = np.asarray(k_across, float)
    lam = lead_for(tool, ka, k_along) if lead_rad is None else np.asarray(lead_rad, float)
    lam = np.broadcast_to(lam, np.broadcast(ka, lam).shape)
    ka = np.broadcast_to(ka, lam.shape)
    w = np.full(lam.shape, np.nan)
    ok = np.isfinite(lam)
    if ok.any():
        d = held_lead_margin()
        lam_g, q_g, table = _band_table(tool.radius_mm, tool.corner_radius_mm, tool.scallop_mm,
                                        math.radians(tool.lead_min_deg),
                                        math.radians(tool.lead_max_deg), float(AXIS_HOLD_DEG))
        lam_w = lam[ok]
        q = effective_radius(tool, lam_w + d) * ka[ok]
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
        w[ok] = np.where(fits & (wq > 0), wq, np.nan)
    return w, lam


def flat_width(tool: ToolConfig) -> float:
    """Strip width on a plane at the smallest lead, as :func:`strip_width` plans it (the
    ball's ``sqrt(8 h r)``)."""
    if tool.is_ball:
        return float(np.sqrt(8.0 * tool.scallop_mm * tool.radius_mm))
    return float(strip_width(tool, np.zeros(1), np.zeros(1),
                             np.full(1, math.radians(tool.lead_min_deg)))[0][0])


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




# --------------------------------------------------------------------------- fixed axis

#: Inclinations (deg) of the fixed-axis width table: dense where the width changes fastest.
_FIXED_INCL_DEG = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0,
                   12.0, 14.0, 17.0, 20.0, 24.0, 28.0, 33.0, 38.0, 45.0, 52.0, 60.0, 70.0, 80.0)
#: Lean azimuths (deg from the feed) of the table: the shadow along the feed is the same for
#: ``β``, ``-β`` (mirrored) and ``180° - β``, so ``[0, 90]`` covers every lean.
_FIXED_BETA_DEG = tuple(float(b) for b in range(0, 91, 5))
#: Most inclination of a fixed axis to the normal the width table covers (deg): beyond it
#: the cutter's side, not its bottom, would face the surface.
FIXED_MAX_INCL_DEG = 80.0
#: ``R_eff κ`` range of the table across the feed (concave positive): a flat bottom bridges a
#: concave section (its middle stands ``a² κ / 2`` off it) far beyond ``R_eff κ = 1``.
_FIXED_Q = np.concatenate([-np.geomspace(200.0, 0.01, 50), np.linspace(0.0, 1.0, 21)[:-1],
                           np.geomspace(1.0, 20.0, 25)])


def fixed_profile(tool: ToolConfig, incl_rad: float, beta_rad: float,
                  X: FloatArray) -> tuple[FloatArray, float]:
    """Lower edge ``Z(X)`` (mm; +inf beyond the cutter) of the cutter's shadow along the feed,
    for an axis inclined by ``ι`` to the normal and leaning at ``β`` from the feed, and the
    ``X`` of its lowest point (the contact; ``Z = 0`` there). ``X`` runs across the feed
    (along ``n × f``), ``Z`` along the normal.

    A straight move sweeps the cutter along the feed, so what it leaves across the feed is the
    cutter projected along it (a convex set): the core's bottom circle (radius ``a``, normal
    to ``u``) projects to an ellipse ``E``, the corner ball to ``E`` grown by ``rc`` (the
    projection of a Minkowski sum is the sum of the projections). Its lower edge is traced by
    support points: for the outward normal ``d`` (pointing down, within 90° of ``-n``) the
    point ``E``'s support in ``d`` plus ``rc d``; a bottom seen edge-on (a segment) is
    spanned by the two supports either side of ``d = -n``. The lowest point touches the
    surface, whose tangent plane's trace is ``Z = const``. With ``β = 0`` this is
    :func:`profile` at lead ``ι``.
    """
    u = np.array([math.sin(incl_rad) * math.sin(beta_rad), math.sin(incl_rad) * math.cos(beta_rad),
                  math.cos(incl_rad)])
    f = np.array([0.0, 1.0, 0.0])
    p = np.cross(u, f)
    p = p / np.linalg.norm(p) if np.linalg.norm(p) > 1e-12 else np.array([1.0, 0.0, 0.0])
    q = np.cross(u, p)
    a, rc = tool.core_radius_mm, tool.corner_radius_mm
    P, Q = np.array([p[0], p[2]]), np.array([q[0], q[2]])      # the ellipse's conjugate axes
    psi = np.concatenate([-np.geomspace(0.5 * np.pi, 1e-7, 1500)[:-1], [0.0],
                          np.geomspace(1e-7, 0.5 * np.pi, 1500)[1:]])
    d = np.stack([np.sin(psi), -np.cos(psi)], axis=1)          # outward normals, downward
    dp, dq = d @ P, d @ Q
    ln = np.hypot(dp, dq)
    ln = np.where(ln > 1e-15, ln, 1.0)
    B = a * (dp[:, None] * P + dq[:, None] * Q) / ln[:, None] + rc * d
    bx, bz = B[:, 0], B[:, 1]
    # ψ = 0 is ill-posed where the bottom is seen edge-on: keep the supports either side.
    keep = np.ones(len(psi), bool)
    keep[len(psi) // 2] = False
    bx, bz = bx[keep], bz[keep]
    bx = np.maximum.accumulate(bx)      # monotone in ψ for a convex set (rounding aside)
    lowest = np.flatnonzero(bz <= bz.min() + 1e-12)
    x0 = 0.5 * (bx[lowest[0]] + bx[lowest[-1]])
    Xf = np.asarray(X, float)
    Z = np.full(Xf.shape, np.inf)
    inside = (Xf + x0 >= bx[0]) & (Xf + x0 <= bx[-1])
    Z[inside] = np.interp(Xf[inside] + x0, bx, bz) - bz.min()
    return Z, float(x0)


def apparent_radius(tool: ToolConfig, incl_rad: FloatArray, beta_rad: FloatArray) -> FloatArray:
    """Radius of curvature (mm) of :func:`fixed_profile` at its lowest point: the torus's
    contour seen along the feed has the curvature ``K / κ_f`` (Gauss curvature over the
    normal curvature along the line of sight; Koenderink, "What does the occluding contour
    tell us about solid shape?", Perception 13, 1984), here ``cos² β (a + rc sin ι) / sin ι +
    rc sin² β``; capped at ι = 0.25° (a flat bottom has none)."""
    a, rc = tool.core_radius_mm, tool.corner_radius_mm
    s = np.sin(np.maximum(np.asarray(incl_rad, float), math.radians(0.25)))
    cb2 = np.cos(np.asarray(beta_rad, float)) ** 2
    return cb2 * (a + rc * s) / s + rc * (1.0 - cb2)


@lru_cache(maxsize=8)
def _fixed_table(R: float, rc: float, h: float):
    """Strip widths of :func:`fixed_profile` over inclination, lean azimuth and ``q = ρ κ``
    (:func:`apparent_radius` ``ρ``, concave positive): the extent of the stretch around the
    contact where the shadow stands at most ``h`` above the surface's section (a parabola of
    curvature ``κ`` through the contact). A flat bottom over a concave section touches at its
    ends and stands off in the middle: the stretch is then the one around the end it touches."""
    tool = ToolConfig(radius_mm=R, corner_radius_mm=rc if 0 < rc < R else None,
                      shape="bullnose" if 0 < rc < R else "flat", scallop_mm=h)
    incl = np.radians(_FIXED_INCL_DEG)
    beta = np.radians(_FIXED_BETA_DEG)
    X = np.linspace(-2.0 * R, 2.0 * R, 1601)
    cols = np.arange(len(X))
    nb, nq = len(beta), len(_FIXED_Q)
    rows = np.arange(nb * nq)
    table = np.empty((len(incl), nb, nq))
    for i, ia in enumerate(incl):
        Z = np.stack([fixed_profile(tool, ia, bb, X)[0] for bb in beta])
        kap = _FIXED_Q[None, :] / apparent_radius(tool, ia, beta)[:, None]
        g = (Z[:, None, :] - 0.5 * kap[:, :, None] * (X * X)[None, None, :]).reshape(nb * nq, -1)
        i0 = np.argmin(g, axis=1)
        g -= g[rows, i0][:, None]
        over = g > h
        # The stretch around the contact: from the last point above h before it to the first
        # after it (a concave section may dip below h again beyond a raised middle).
        left = np.where(over & (cols[None, :] < i0[:, None]), cols, -1).max(axis=1)
        right = np.where(over & (cols[None, :] > i0[:, None]), cols, len(X)).min(axis=1)
        lc = np.clip(left, 0, len(X) - 2)
        rr = np.clip(right, 1, len(X) - 1)
        gl0, gl1 = g[rows, lc], g[rows, lc + 1]
        gr0, gr1 = g[rows, rr - 1], g[rows, rr]
        with np.errstate(invalid="ignore", divide="ignore"):
            fl = np.clip((gl0 - h) / (gl0 - gl1), 0.0, 1.0)
            fr = np.clip((h - gr0) / (gr1 - gr0), 0.0, 1.0)
        # Beyond the cutter's edge (g = inf) the stretch ends at the edge.
        fl = np.where(np.isfinite(gl0), np.nan_to_num(fl, nan=1.0), 1.0)
        fr = np.where(np.isfinite(gr1), np.nan_to_num(fr, nan=0.0), 0.0)
        xl = np.where(left < 0, X[0], X[lc] + fl * (X[lc + 1] - X[lc]))
        xr = np.where(right >= len(X), X[-1], X[rr - 1] + fr * (X[rr] - X[rr - 1]))
        table[i] = (xr - xl).reshape(nb, nq)
    return incl, beta, np.minimum(table, MAX_WIDTH_SHARE * 2.0 * R)


def fixed_width(tool: ToolConfig, incl_rad: FloatArray, beta_rad: FloatArray,
                k_across: FloatArray, k_along: FloatArray | float = 0.0) -> FloatArray:
    """Strip width (mm) of a flat or bull-nose cutter on a fixed axis inclined by ``ι`` to the
    normal, leaning at ``β`` from the feed, across a section of normal curvature ``k_across``
    (concave positive): :func:`_fixed_table` interpolated. NaN where the axis is inclined more
    than :data:`FIXED_MAX_INCL_DEG` or the section is too concave for the cutter.

    Along a concave feed (``k_along > 0``) a bottom inclined less than ``asin(a κ_along)``
    bridges: its heel meets the surface, the drop-cutter lifts it, and what it leaves across
    the feed is as round as the section along it (a flat bottom over a cylinder of curvature
    ``κ`` leaves ``κ X² / 2`` at ``X`` beside the track): the width is then taken at that
    inclination, no less (the width narrows as the inclination grows)."""
    ia = np.asarray(incl_rad, float)
    bb = np.asarray(beta_rad, float)
    ka = np.asarray(k_across, float)
    kf = np.asarray(k_along, float)
    ia, bb, ka, kf = np.broadcast_arrays(ia, bb, ka, kf)
    ia = np.maximum(ia, np.arcsin(np.clip(tool.core_radius_mm * np.nan_to_num(kf), 0.0, 1.0)))
    # Fold the azimuth into [0, 90] deg (the shadow along ±f of a lean at ±β is the same).
    bb = np.abs(np.mod(bb + 0.5 * np.pi, np.pi) - 0.5 * np.pi)
    bb = np.minimum(bb, np.pi - bb)
    g_i, g_b, table = _fixed_table(tool.radius_mm, tool.corner_radius_mm, tool.scallop_mm)
    q = apparent_radius(tool, ia, bb) * ka
    qc = np.clip(q, _FIXED_Q[0], _FIXED_Q[-1])
    i0 = np.clip(np.searchsorted(g_i, ia, side="right") - 1, 0, len(g_i) - 2)
    ta = np.clip((ia - g_i[i0]) / (g_i[i0 + 1] - g_i[i0]), 0.0, 1.0)
    j0 = np.clip(np.searchsorted(g_b, bb, side="right") - 1, 0, len(g_b) - 2)
    tb = np.clip((bb - g_b[j0]) / (g_b[j0 + 1] - g_b[j0]), 0.0, 1.0)
    k0 = np.clip(np.searchsorted(_FIXED_Q, qc, side="right") - 1, 0, len(_FIXED_Q) - 2)
    tq = np.clip((qc - _FIXED_Q[k0]) / (_FIXED_Q[k0 + 1] - _FIXED_Q[k0]), 0.0, 1.0)
    w = np.zeros(ia.shape)
    for di, wi in ((0, 1 - ta), (1, ta)):
        for dj, wj in ((0, 1 - tb), (1, tb)):
            for dk, wk in ((0, 1 - tq), (1, tq)):
                w += wi * wj * wk * table[i0 + di, j0 + dj, k0 + dk]
    q0 = _FIXED_Q[0]
    w = np.where(q < q0, w * np.sqrt((1 - q0) / (1 - np.minimum(q, q0))), w)
    bad = (ia > math.radians(FIXED_MAX_INCL_DEG) + 1e-9) | (q > _FIXED_Q[-1]) | ~np.isfinite(q)
    return np.where(bad, np.nan, w)


def incl_beta(normal: FloatArray, feed: FloatArray, axis: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inclination ``ι`` of ``axis`` to the unit ``normal`` and its lean's azimuth ``β`` from
    the ``feed`` (rad; ``β = 0`` where the axis leans along the feed or not at all)."""
    n = np.asarray(normal, float)
    u = np.broadcast_to(np.asarray(axis, float), n.shape)
    f = np.asarray(feed, float)
    un = np.sum(u * n, axis=-1)
    ut = u - un[..., None] * n
    st = np.linalg.norm(ut, axis=-1)
    incl = np.arctan2(st, un)
    f = f - np.sum(f * n, axis=-1)[..., None] * n
    s = np.cross(n, f)
    beta = np.arctan2(np.sum(ut * s, axis=-1), np.sum(ut * f, axis=-1))
    return incl, np.where(st > 1e-12, beta, 0.0)
