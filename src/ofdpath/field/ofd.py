"""Optimal feed directions (OFD): the paper's §2.1, eq 2.1 and 2.2, plus a kinematics-aware mode.

Every vertex is a cutter-contact point. Candidate feed directions are sampled over 180° in the
vertex's tangent plane (the field is bidirectional), ``f(φ) = d1 cos φ + d2 sin φ``. The strip
width of a direction uses the normal curvature ACROSS the path, i.e. along
``f⊥(φ) = −d1 sin φ + d2 cos φ``:

    w = sqrt(8 h r R / (R − r)) = sqrt(8 h r / (1 − r κ)),   κ = 1/R = κ_n(f⊥)   (eq 2.1)

with the paper's sign (concave positive). The material removal rate is

    strip:      MRR(f) = F0 · w(f)                                             (eq 2.2)
    kinematic:  MRR(f) = F(f) · w(f), F(f) from eq 2.8 for a short step along f

The best sample is refined by a parabola through it and its two neighbours (periodic in φ).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ofdpath._types import BoolArray, FloatArray
from ofdpath.config import ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.machine import shape as cutter_shape
from ofdpath.machine.ik import ik_pointwise
from ofdpath.machine.timing import segment_feed

MODES = ("strip", "kinematic")

# Vertices per block: keeps the (block, n_dirs) temporaries near 20 MB each.
_BLOCK = 1 << 16
# The kinematic mode holds (block, n_dirs, 5) joint arrays: smaller blocks stay in cache.
_BLOCK_KIN = 1 << 12


def strip_width(kappa: float | FloatArray, *, tool: ToolConfig) -> float | FloatArray:
    """Machining strip width of a ball-end mill (eq 2.1).

    Parameters
    ----------
    kappa : float or (...) float
        Normal curvature ACROSS the feed direction in 1/mm, paper's sign (concave > 0).
        ``kappa = 1/R``; ``kappa = 0`` is flat (``R`` infinite).
    tool : ToolConfig
        Ball radius ``r = tool.radius_mm`` and scallop height ``h = tool.scallop_mm``.

    Returns
    -------
    w_mm : float or (...) float
        ``sqrt(8 h r / (1 − r κ))`` in mm, same shape as ``kappa``. Where ``r κ >= 1`` (a
        concave radius no larger than the tool radius: the ball cannot fit) the width is NaN;
        test with :func:`tool_fits` or ``np.isnan``. No division by zero is ever made.

    Examples
    --------
    >>> from ofdpath.config import ToolConfig
    >>> t = ToolConfig(radius_mm=2.0, scallop_mm=0.1)
    >>> round(float(strip_width(0.0, tool=t)), 6) == round((8 * 0.1 * 2.0) ** 0.5, 6)
    True
    >>> bool(np.isnan(strip_width(0.5, tool=t)))
    True
    """
    r, h = tool.radius_mm, tool.scallop_mm
    k = np.asarray(kappa, dtype=np.float64)
    denom = 1.0 - r * k
    fits = denom > 0.0
    w = np.full(k.shape, np.nan)
    np.sqrt(8.0 * h * r / np.where(fits, denom, 1.0), out=w, where=fits)
    if np.ndim(kappa) == 0:
        return float(w)
    return w


def flat_strip_width(tool: ToolConfig) -> float:
    """Strip width on a plane in mm: ``sqrt(8 h r)`` (eq 2.1 with ``κ = 0``, ``R`` infinite);
    for a flat or bull-nose cutter the plane's width at its smallest lead
    (:func:`ofdpath.machine.shape.flat_width`).

    The one source of the flat width: the width model's clip range, the default CC step and
    link length of the tracks and the reach of the iso-scallop adaptation are given in it.

    Examples
    --------
    >>> from ofdpath.config import ToolConfig
    >>> t = ToolConfig(radius_mm=2.0, scallop_mm=0.1)
    >>> flat_strip_width(t) == strip_width(0.0, tool=t)
    True
    """
    return cutter_shape.flat_width(tool)


def widths(k_across: FloatArray, k_along: FloatArray, *, tool: ToolConfig
           ) -> tuple[FloatArray, FloatArray]:
    """Strip width (mm) and lead (rad) of any cutter for a feed whose normal curvatures
    across and along are given (1/mm, concave > 0): eq 2.1 for a ball (lead 0), the
    inclined cutter's (:func:`ofdpath.machine.shape.strip_width`) otherwise."""
    if tool.is_ball:
        w = np.asarray(strip_width(k_across, tool=tool), float)
        return w, np.zeros(w.shape)
    return cutter_shape.strip_width(tool, k_across, k_along)


def tool_fits(kappa: float | FloatArray, *, tool: ToolConfig) -> bool | BoolArray:
    """True where the ball fits the curvature ``kappa`` (1/mm, concave > 0): ``r κ < 1``."""
    fits = tool.radius_mm * np.asarray(kappa, dtype=np.float64) < 1.0
    return bool(fits) if np.ndim(kappa) == 0 else fits


@dataclass(frozen=True)
class FeedField:
    """Optimal feed direction per vertex.

    Attributes
    ----------
    f : (n, 3) float
        Unit tangent feed direction f* (bidirectional: f and −f are the same).
    w_mm : (n,) float
        Strip width w(f*) in mm (eq 2.1); NaN where the tool does not fit (``no_fit``).
    mrr : (n,) float
        Material removal rate at f* in mm²/s; NaN where ``no_fit``.
    confidence : (n,) float
        ``(MRR_max − MRR_min) / MRR_max`` over the sampled directions, in [0, 1]; 0 where
        ``no_fit``.
    isotropic : (n,) bool
        Confidence below the threshold: every direction is about as good (sphere, plane).
    no_fit : (n,) bool
        The largest concave curvature is ≥ 1/r: the ball cannot reach the point without
        gouging (a flat or bull-nose cutter: no direction has an admissible lead). f* there is
        the minimum-curvature direction d2, and it carries no weight.
    mode : str
        ``"strip"`` or ``"kinematic"``.
    n_no_fit : int
        Number of ``no_fit`` vertices.
    feed_mm_s : (n,) float
        Feed rate F(f*) in mm/s (F0 in strip mode); NaN where ``no_fit``.
    """

    f: FloatArray
    w_mm: FloatArray
    mrr: FloatArray
    confidence: FloatArray
    isotropic: BoolArray
    no_fit: BoolArray
    mode: str
    n_no_fit: int
    feed_mm_s: FloatArray
    lead_rad: FloatArray | None = None

    @property
    def n_isotropic(self) -> int:
        """Number of near-isotropic vertices."""
        return int(np.count_nonzero(self.isotropic))

    def summary(self) -> dict[str, Any]:
        """Small JSON-ready digest (for ``plan.json``)."""
        ok = ~self.no_fit
        return {
            "mode": self.mode,
            "vertices": int(self.f.shape[0]),
            "no_fit": self.n_no_fit,
            "isotropic": self.n_isotropic,
            "w_mm_p50": float(np.median(self.w_mm[ok])) if ok.any() else None,
            "mrr_mm2_s_p50": float(np.median(self.mrr[ok])) if ok.any() else None,
            "confidence_p50": float(np.median(self.confidence[ok])) if ok.any() else None,
            **({"lead_deg_p50": float(np.degrees(np.median(self.lead_rad[ok])))}
               if self.lead_rad is not None and ok.any() else {}),
        }


def optimal_feed(
    curv: Any,
    *,
    tool: ToolConfig,
    mode: str = "strip",
    points: FloatArray | None = None,
    machine: Any = None,
    n_dirs: int = 36,
    step_mm: float = 0.5,
    isotropic_below: float = 1e-3,
    axis: FloatArray | None = None,
) -> FeedField:
    """Feed direction of maximal material removal rate at every vertex.

    Parameters
    ----------
    curv : Curvature
        Per-vertex ``k1 >= k2 (n,)`` in 1/mm (concave > 0), unit principal directions
        ``d1, d2 (n, 3)`` and unit normals ``normal (n, 3)`` (toward the tool).
    tool : ToolConfig
        Ball radius, scallop height and programmed feed F0.
    mode : {"strip", "kinematic"}
        ``strip``: MRR = F0 · w (the paper). ``kinematic``: MRR = F(f) · w with F from eq 2.8
        for a step of ``step_mm`` along f, the tool along the surface normal, on ``machine``.
    points : (n, 3) float, optional
        Vertex positions in part coordinates as placed on the table (mm). Needed by
        ``kinematic``.
    machine : Machine, optional
        From ``machine.machines.load_machine``. Needed by ``kinematic``.
    n_dirs : int
        Sampled directions over 180° (≥ 36).
    step_mm : float
        Length of the probe step of the kinematic mode (mm).
    isotropic_below : float
        Confidence below which a vertex is flagged isotropic.
    axis : (3,) float, optional
        A flat or bull-nose cutter held on this fixed axis (part coordinates): the width of
        each direction is then the fixed axis's (:func:`ofdpath.machine.shape.fixed_width`,
        from the axis's inclination to the normal and its lean's azimuth from the feed)
        instead of the width at the lead the curvature asks for with the axis following the
        normal.

    Returns
    -------
    FeedField
    """
    if mode not in MODES:
        raise ConfigError(f"--ofd: unknown mode {mode!r} (expected strip or kinematic)")
    if int(n_dirs) != n_dirs or n_dirs < 36:
        raise ConfigError(f"n_dirs: need at least 36 sampled directions, got {n_dirs!r}")
    n_dirs = int(n_dirs)
    k1 = np.asarray(curv.k1, dtype=np.float64).reshape(-1)
    k2 = np.asarray(curv.k2, dtype=np.float64).reshape(-1)
    d1 = np.asarray(curv.d1, dtype=np.float64).reshape(-1, 3)
    d2 = np.asarray(curv.d2, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(curv.normal, dtype=np.float64).reshape(-1, 3)
    n = k1.shape[0]
    if not (k2.shape[0] == d1.shape[0] == d2.shape[0] == nrm.shape[0] == n):
        raise ValueError("curvature arrays disagree in length")
    if mode == "kinematic":
        if machine is None:
            raise ConfigError("--ofd kinematic: a machine is needed (--machine)")
        if points is None:
            raise ValueError("kinematic mode needs the vertex positions (points=)")
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if points.shape[0] != n:
            raise ValueError(f"points: expected ({n}, 3), got {points.shape}")
        if not (np.isfinite(step_mm) and step_mm > 0):
            raise ConfigError(f"step_mm: must be positive, got {step_mm!r}")

    fixed = None
    if axis is not None and not tool.is_ball:
        fixed = _FixedAxis(np.asarray(axis, float), nrm, d1, d2)
    r = tool.radius_mm
    # A ball fits where r κ1 < 1; another cutter where some direction has a lead (below).
    no_fit = r * k1 >= 1.0 if tool.is_ball else np.zeros(n, bool)
    dphi = np.pi / n_dirs
    phis = np.arange(n_dirs) * dphi
    c, s = np.cos(phis), np.sin(phis)

    kin = None
    if mode == "kinematic":
        kin = KinematicModel(points, nrm, d1, d2, k1, k2, tool=tool, machine=machine,
                              step_mm=float(step_mm))
    phi_ref = np.empty(n)
    phi_smp = np.empty(n)
    hi = np.empty(n)
    lo = np.empty(n)
    block = _BLOCK if kin is None else _BLOCK_KIN
    for a in range(0, n, block):
        b = min(n, a + block)
        # Across the feed: κ_n(f⊥) = k1 sin² φ + k2 cos² φ.
        kap = k1[a:b, None] * (s * s)[None, :] + k2[a:b, None] * (c * c)[None, :]
        if tool.is_ball:
            mrr = strip_width(kap, tool=tool)
        elif fixed is not None:
            kal = k1[a:b, None] * (c * c)[None, :] + k2[a:b, None] * (s * s)[None, :]
            mrr = fixed.widths(tool, a, b, phis[None, :], kap, kal)
        else:
            # Along the feed: κ_n(f) = k1 cos² φ + k2 sin² φ (the lead depends on it).
            kal = k1[a:b, None] * (c * c)[None, :] + k2[a:b, None] * (s * s)[None, :]
            mrr = widths(kap, kal, tool=tool)[0]
        if kin is None:
            mrr *= tool.feed_mm_s
        else:
            mrr *= kin.feed(a, b, np.broadcast_to(c, kap.shape), np.broadcast_to(s, kap.shape))
        phi_ref[a:b], phi_smp[a:b], hi[a:b], lo[a:b] = _refine(mrr, phis, dphi)
        if not tool.is_ball:
            no_fit[a:b] = np.isnan(mrr).all(axis=1)

    # Evaluate exactly at the refined direction; keep the sample where the parabola overshot.
    args = (tool, d1, d2, k1, k2, kin, fixed)
    f, w, feed, mrr_star, lead = _evaluate(phi_ref, *args)
    worse = ~(mrr_star >= hi)
    if worse.any():
        f_s, w_s, feed_s, mrr_s, lead_s = _evaluate(phi_smp, *args)
        f[worse], w[worse], feed[worse], mrr_star[worse], lead[worse] = (
            f_s[worse], w_s[worse], feed_s[worse], mrr_s[worse], lead_s[worse])
    top = np.fmax(hi, mrr_star)
    with np.errstate(invalid="ignore", divide="ignore"):
        conf = np.where(np.isfinite(top) & np.isfinite(lo) & (top > 0), (top - lo) / top, 0.0)
    conf = np.clip(conf, 0.0, 1.0)
    # Where the tool cannot fit, feed along the groove (d2, φ = 90°) and give no weight.
    if no_fit.any():
        f[no_fit] = d2[no_fit]
        w[no_fit] = np.nan
        mrr_star[no_fit] = np.nan
        feed[no_fit] = np.nan
        conf[no_fit] = 0.0
    f /= np.linalg.norm(f, axis=1, keepdims=True)
    isotropic = (conf < isotropic_below) & ~no_fit
    return FeedField(
        f=f, w_mm=w, mrr=mrr_star, confidence=conf, isotropic=isotropic, no_fit=no_fit,
        mode=mode, n_no_fit=int(np.count_nonzero(no_fit)), feed_mm_s=feed,
        lead_rad=None if tool.is_ball else np.where(no_fit, np.nan, lead),
    )


def _refine(mrr: FloatArray, phis: FloatArray, dphi: float):
    """Refined φ (periodic three-point parabola), sampled best φ, best and worst sampled MRR.

    NaN samples (the tool does not fit) never win; a row without a finite sample gives
    ``hi = lo = NaN``.
    """
    m, nd = mrr.shape
    bad = np.isnan(mrr)
    filled = np.where(bad, -np.inf, mrr)
    j = np.argmax(filled, axis=1)
    rows = np.arange(m)
    y0 = filled[rows, j]
    ym = filled[rows, (j - 1) % nd]
    yp = filled[rows, (j + 1) % nd]
    with np.errstate(invalid="ignore", divide="ignore"):
        curv2 = ym - 2.0 * y0 + yp
        ok = np.isfinite(curv2) & (curv2 < 0)
        delta = np.where(ok, 0.5 * (ym - yp) / np.where(ok, curv2, -1.0), 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    phi_s = phis[j]
    phi = phi_s + delta * dphi
    hi = np.where(np.isfinite(y0), y0, np.nan)
    lo = np.where(bad, np.inf, mrr).min(axis=1)
    lo = np.where(np.isfinite(lo), lo, np.nan)
    return phi, phi_s, hi, lo


def _evaluate(phi, tool, d1, d2, k1, k2, kin, fixed=None):
    """Direction f (n, 3), width w (n,), feed F (n,), MRR (n,) and lead (n,) at one φ per
    vertex."""
    n = phi.shape[0]
    f = np.empty((n, 3))
    w = np.empty(n)
    feed = np.empty(n)
    lead = np.zeros(n)
    for a in range(0, n, _BLOCK):
        b = min(n, a + _BLOCK)
        ph = phi[a:b]
        c, s = np.cos(ph), np.sin(ph)
        kap = k1[a:b] * s * s + k2[a:b] * c * c
        if fixed is None:
            wb, lead[a:b] = widths(kap, k1[a:b] * c * c + k2[a:b] * s * s, tool=tool)
        else:
            wb = fixed.widths(tool, a, b, ph, kap, k1[a:b] * c * c + k2[a:b] * s * s)
            lead[a:b] = fixed.lead(a, b, ph)
        fb = d1[a:b] * c[:, None] + d2[a:b] * s[:, None]
        if kin is None:
            fd = np.full(b - a, tool.feed_mm_s)
        else:
            fd = kin.feed(a, b, c[:, None], s[:, None])[:, 0]
        f[a:b], w[a:b], feed[a:b] = fb, wb, fd
    return f, w, feed, feed * w, lead


class _FixedAxis:
    """A fixed tool axis against the vertices' frames: its inclination ``ι`` to each normal
    and its lean's angle ``φ_m`` in the principal frame (``d1 cos φ + d2 sin φ``)."""

    def __init__(self, axis: FloatArray, nrm: FloatArray, d1: FloatArray, d2: FloatArray):
        u = axis / np.linalg.norm(axis)
        un = nrm @ u
        ut = u[None, :] - un[:, None] * nrm
        self.incl = np.arctan2(np.linalg.norm(ut, axis=1), un)
        self.phi_m = np.arctan2(np.sum(ut * d2, axis=1), np.sum(ut * d1, axis=1))

    def widths(self, tool: ToolConfig, a: int, b: int, phi: FloatArray, kap: FloatArray,
               kal: FloatArray) -> FloatArray:
        """Widths of vertices ``a:b`` for feeds at ``phi`` (broadcast against the curvatures
        across and along, ``kap`` and ``kal``)."""
        beta = phi - self.phi_m[a:b].reshape((-1,) + (1,) * (np.ndim(kap) - 1))
        incl = self.incl[a:b].reshape(beta.shape[:1] + (1,) * (np.ndim(kap) - 1))
        return cutter_shape.fixed_width(tool, incl, beta, kap, kal)

    def lead(self, a: int, b: int, phi: FloatArray) -> FloatArray:
        """The axis's inclination in the feed's plane (rad) for feeds at ``phi``."""
        i = self.incl[a:b]
        return np.arctan2(np.abs(np.sin(i) * np.cos(phi - self.phi_m[a:b])), np.cos(i))


class KinematicModel:
    """F(φ) of eq 2.8 for a short step along f(φ) = d1 cos φ + d2 sin φ, tool along the normal.

    Where the inverse kinematics is smooth, the joint motion of a short step is linear in f, so
    four probes per vertex (±h along d1 and d2, central differences, h = 1 µm) give the joint
    rate of every direction, dJ/ds(φ) = G1 cos φ + G2 sin φ: F(f) is eq 2.8 in the limit of a
    short step. Within ``_POLE_DEG`` of the C singularity (tilt ≈ 0, where C is not smooth in
    f) every direction is probed instead with its own IK step of ``step_mm``
    (:func:`kinematic_feed`). Either way the feed comes from ``timing.segment_feed``.
    """

    _PROBE_MM = 1e-3
    _POLE_DEG = 1.0

    def __init__(self, points, nrm, d1, d2, k1, k2, *, tool, machine, step_mm):
        self.p, self.n, self.d1, self.d2, self.k1, self.k2 = points, nrm, d1, d2, k1, k2
        self.tool, self.machine, self.eps = tool, machine, step_mm
        n = points.shape[0]
        h = self._PROBE_MM
        self.j0 = ik_pointwise(machine, points, nrm)
        probes = np.stack([d1, -d1, d2, -d2], axis=1)                   # (n, 4, 3)
        tip, axis = _step(points, nrm, d1, d2, k1, k2, probes, h)
        j = ik_pointwise(machine, tip.reshape(-1, 3), axis.reshape(-1, 3),
                         ref=np.repeat(self.j0, 4, axis=0)).reshape(n, 4, 5)
        self.g1 = (j[:, 0] - j[:, 1]) / (2.0 * h)                        # joint units per mm
        self.g2 = (j[:, 2] - j[:, 3]) / (2.0 * h)
        cone = float(getattr(machine, "singular_cone_deg", 0.0))
        self.safe = np.abs(self.j0[:, 3]) >= cone + self._POLE_DEG

    def feed(self, a: int, b: int, c: FloatArray, s: FloatArray) -> FloatArray:
        """Feed (b − a, k) mm/s of the directions with cos φ = c, sin φ = s (b − a, k)."""
        m, k = c.shape
        out = np.empty((m, k))
        safe = self.safe[a:b]
        j0 = self.j0[a:b]
        if safe.any():
            every = safe.all()
            g1, g2, js = self.g1[a:b], self.g2[a:b], j0
            cs, ss = c, s
            if not every:
                g1, g2, js, cs, ss = g1[safe], g2[safe], js[safe], c[safe], s[safe]
            step = self.eps * (g1[:, None, :] * cs[..., None] + g2[:, None, :] * ss[..., None])
            j_start = np.broadcast_to(js[:, None, :], step.shape).reshape(-1, 5)
            length = np.full(j_start.shape[0], self.eps)
            fs = segment_feed(self.machine, j_start, j_start + step.reshape(-1, 5), length,
                              self.tool.feed_mm_s)
            fs = np.asarray(fs, dtype=np.float64).reshape(-1, k)
            if every:
                out[:] = fs
            else:
                out[safe] = fs
        if not safe.all():
            u = ~safe
            sl = slice(a, b)
            f = (self.d1[sl][u][:, None, :] * c[u][..., None]
                 + self.d2[sl][u][:, None, :] * s[u][..., None])
            out[u] = kinematic_feed(self.p[sl][u], self.n[sl][u], self.d1[sl][u],
                                    self.d2[sl][u], self.k1[sl][u], self.k2[sl][u], f,
                                    tool=self.tool, machine=self.machine, step_mm=self.eps,
                                    joints0=j0[u])
        return out


def _step(points, normal, d1, d2, k1, k2, f, eps):
    """End of a step of length ε along f (m, k, 3): tip (m, k, 3) and unit normal (m, k, 3)."""
    a1 = np.einsum("mkc,mc->mk", f, d1)
    a2 = np.einsum("mkc,mc->mk", f, d2)
    kn = k1[:, None] * a1 * a1 + k2[:, None] * a2 * a2
    tip = points[:, None, :] + eps * f + 0.5 * eps * eps * kn[..., None] * normal[:, None, :]
    dn = -(k1[:, None, None] * a1[..., None] * d1[:, None, :]
           + k2[:, None, None] * a2[..., None] * d2[:, None, :])
    n1 = normal[:, None, :] + eps * dn
    n1 /= np.linalg.norm(n1, axis=2, keepdims=True)
    return tip, n1


def kinematic_feed(
    points: FloatArray,
    normal: FloatArray,
    d1: FloatArray,
    d2: FloatArray,
    k1: FloatArray,
    k2: FloatArray,
    f: FloatArray,
    *,
    tool: ToolConfig,
    machine: Any,
    step_mm: float = 0.5,
    joints0: FloatArray | None = None,
) -> FloatArray:
    """Feed rate the machine reaches on a short step along each candidate direction (eq 2.8).

    The step ends at ``p + ε f + ½ ε² κ_n(f) n`` (second-order surface), where the normal is
    ``n + ε dn`` with the shape-operator derivative ``dn = −(k1 (f·d1) d1 + k2 (f·d2) d2)``
    (concave > 0, normals toward the tool). The tool axis is the normal, so the tip is the
    contact point (SPEC §4: tip = cc + r n − r t = cc for t = n).

    Parameters
    ----------
    points, normal, d1, d2 : (m, 3) float
        Contact points (part coordinates on the table, mm), normals, principal directions.
    k1, k2 : (m,) float
        Principal curvatures, 1/mm.
    f : (m, k, 3) float
        Unit candidate directions per point.
    joints0 : (m, 5) float, optional
        Joints at the points (computed when omitted).

    Returns
    -------
    feed_mm_s : (m, k) float
    """
    m, k = f.shape[0], f.shape[1]
    eps = float(step_mm)
    tip1, n1 = _step(points, normal, d1, d2, k1, k2, f, eps)
    j0 = ik_pointwise(machine, points, normal) if joints0 is None else joints0
    j0r = np.repeat(j0, k, axis=0)
    j1 = ik_pointwise(machine, tip1.reshape(-1, 3), n1.reshape(-1, 3), ref=j0r)
    length = np.linalg.norm(tip1 - points[:, None, :], axis=2).reshape(-1)
    feed = segment_feed(machine, j0r, j1, length, tool.feed_mm_s)
    return np.asarray(feed, dtype=np.float64).reshape(m, k)
