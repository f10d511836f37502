r"""Pattern detection in an orientation field with complex moment invariants (paper §2.2).

The field
---------
An orientation field (OF) ``(vx, vy)`` on an ``(H, W)`` grid (row = y, column = x) is
bidirectional: ``v`` and ``-v`` are the same. With ``θ`` the angle of ``v`` we work with the
doubled unit field

.. math:: f = e^{2iθ} = \frac{(v_x^2 - v_y^2) + 2i\,v_x v_y}{v_x^2 + v_y^2},

computed from squares and products only, so a sign flip of any cell's vector leaves ``f``
bit-for-bit unchanged (**flip invariance** is exact, not approximate). Cells outside the mask or
whose vector is ~0 get ``f = 0`` and are not counted in the covered area.

Moments (eq 2.4)
----------------
For a square window of side ``R`` (odd, default ``2/3`` of the field) centred at a cell ``w``, with
cell offsets ``u = (dx, dy)`` and normalised coordinates ``z = (dx + i dy) / (R/2)`` (so the
window is ``[-1, 1]²`` whatever the grid resolution),

.. math:: c_{pq} = \frac{1}{N} \sum_{u} z^p \bar z^q f(w + u),

with ``N`` the number of covered cells in the window (normalisation by covered area). Because the
coordinates are normalised by the window half-size and the sum by the covered area, ``c_pq`` is a
Riemann sum of a resolution-independent integral (and the classification features below are
ratios in which the normalisation cancels altogether): **scale invariance** (the same field sampled
on a 64² or a 512² grid gives the same moments up to the discretisation error). All window
positions are computed at once as FFT correlations (``scipy.fft``), one per kernel
``z^p z̄^q``; no loop over positions.

Rotation rule and the invariant set
-----------------------------------
Rotate the domain and the vectors by ψ: ``θ'(z) = θ(e^{-iψ}z) + ψ``, so
``f'(z) = e^{2iψ} f(e^{-iψ}z)``.
Substituting ``z = e^{iψ}ζ`` (``dA`` is unchanged),

.. math:: c'_{pq} = e^{i(p-q)ψ} e^{2iψ} c_{pq} = e^{i k_{pq} ψ} c_{pq},\qquad k_{pq} = p - q + 2.

A product ``Π c_{p_j q_j}^{n_j} \bar c_{r_l s_l}^{m_l}`` is invariant iff its weight
``Σ n_j k_{p_j q_j} − Σ m_l k_{r_l s_l}`` is zero. For ``p + q ≤ 2`` the weights are

=====  ====  ====  ====  ====  ====  ====
c_pq   c00   c10   c01   c20   c11   c02
k_pq    2     3     1     4     2     0
=====  ====  ====  ====  ====  ====  ====

so ``c02`` is itself invariant (weight 0) and every other moment has a *positive* weight: unlike
the weight-1 vector field of eq 2.5 (weights ``p − q + 1``, where ``c02`` has weight −1 and serves
as the basis), no moment of the doubled field has negative weight, and the basis must be a
conjugate. Taking ``c̄01`` (weight −1, the only moment of unit weight magnitude, so every weight
is an integer multiple of it) as the basis element, Flusser's construction gives the complete and
independent set (complete when ``c01 ≠ 0``), the doubled-field analogue of eq 2.5:

.. math:: M = \{\,c_{02},\; c_{00}\bar c_{01}^2,\; c_{11}\bar c_{01}^2,\; c_{10}\bar c_{01}^3,\;
          c_{20}\bar c_{01}^4,\; |c_{01}|\,\}

(:func:`invariants`). Moduli ``|c_pq|`` are invariant too. Under a mirror
``(x, y) → (x, −y)`` with ``v_y → −v_y`` one finds ``c'_pq = \bar c_pq``: every invariant is
conjugated, so real-valued templates (star, curl, shear) are mirror-symmetric and the spiral
family maps ``β → −β``, which is why the spiral is searched over both signs of β.

Classification features
-----------------------
For every centred template ``c01`` vanishes (odd symmetry), so the products with ``c̄01`` above are
products of noise and carry no usable signal; classification uses the two invariants that need no
basis element:

* ``a = |c00|`` (mean doubled field, 1 for shear, ~0 for centred patterns), and
* ``b = Σ z̄² f / Σ |z|²``, i.e. ``c02`` divided by the window's ``mean |z|²``. For a centred
  spiral ``f = e^{2iβ} z/z̄`` so ``z̄² f = e^{2iβ}|z|²`` and ``b = e^{2iβ}`` **exactly, for any
  covered domain** (a window truncated by the mask or the field edge included): star ``b = 1``,
  curl ``b = −1``, spiral ``b = e^{2iβ}``. ``|b| ≤ 1`` by Cauchy–Schwarz.

Template vectors ``M0 = (a0, b0)`` are evaluated on the *same covered window* (from the mask's own
moments): centred templates ``a0 = |mean(z/z̄)|`` (0 on a symmetric window), ``b0 = e^{2iβ}``
with β = 0 (star), 90° (curl), or the best β in ``SPIRAL_BETA_RANGE_DEG`` (spiral, both signs);
shear ``a0 = 1``, ``b0 = e^{2iα} Σ z̄² / Σ|z|²`` with ``α = arg(c00)/2``.

Noise and the distance normalisation
------------------------------------
Zero-mean noise on the vectors shrinks every moment by the same coherence factor
``ρ = E[cos 2ε]`` (ε the angle error), so a noisy curl has ``b ≈ −ρ``, not −1. ρ is estimated
without bias from the lag-one autocorrelation of ``f``: for independent noise
``E[f_i \bar f_j] = ρ² f^0_i \bar f^0_j ≈ ρ²`` for neighbouring cells ``i ≠ j`` of a smooth field
(all pairs of 8-neighbours in the window are averaged).
Features are divided by ``ρ̂ = sqrt(clip(mean Re f_i f̄_j, RHO_MIN², 1))``; a clean smooth field has
``ρ̂ ≈ 1`` and is unaffected. The distance is the relative error

.. math:: d = \|M/ρ̂ - M_0\| \,/\, \|M_0\|,

with ``‖M0‖ ≈ 1`` for every template. Distances between templates are then O(1) (star–curl 2,
centre–shear ≈ 1.4, star–spiral ``2 sin β``), and ``ζ = 0.15`` means "the invariants agree with
the template's to 15 %": a spiral-angle error of about 4°, or a residual incoherent part of 15 %.
Pure noise has ``M ≈ 0`` and ``d ≈ 0.6–1`` to all templates → ``none``.
In the doubled field star and curl differ only by the sign of ``f`` (``b = +1`` vs ``−1``), and
the spiral family joins them; its β search is limited to ``10° ≤ |β| ≤ 80°`` so that star wins
for ``|β̂| < 5°`` and curl for ``|β̂| > 85°`` (nearest template).

Per window (the detection map) every template gets a distance and the nearest within ζ is the
window's label. :func:`detect` reports the distances of the whole field (curl, star, spiral on
the window centred on the singularity it finds, shear on the whole field as one window) and
:func:`point_distances` those of any window, the paper's Tables 2 and 4; but the whole field's
answer comes from the matched filter below, which holds on small noisy fields where the ρ̂
normalisation and the minimum over windows do not (a 16–24 cell field at σ = 0.8 has ρ ≈ 0.31
and its ρ̂ is as noisy as ρ itself).

Matched filter and calibration
------------------------------
Model the doubled field as ``f = a·g + n`` with ``g`` a unit template field, ``a`` a complex
amplitude (the coherence ρ and a phase) and ``n`` complex noise of variance s² per cell. The
least-squares fit over the N valid cells has ``|â| = |Σ ḡ f| / N`` and removes
``Z² = |Σ ḡ f|² / N`` from the residual, so the template of largest ``Z²`` is the most likely.
Every centred template about a centre ``c`` is ``g = e^{2iβ} e^{2iφ_c}``, so one sum serves the
whole family: ``T(c) = Σ conj(e^{2iφ_c}) f`` (the centre moment κ of the module above, over the
whole field), with ``β̂ = arg T(c)/2``; shear is ``g = e^{2iα}``, ``Σ f = N c00``,
``α̂ = arg(c00)/2``. ``T`` is computed for every cell as a centre by one FFT correlation
(:func:`centre_sums`), over the cells at least ``CENTRE_MARGIN_FRAC`` of the side inside the
domain (:func:`centre_candidates`: at the domain's edge a shear fills a half-turn about any
point), and refined below a cell by a parabolic fit. Both statistics are rotation invariant
(``T`` and ``Σ f`` only turn by ``e^{2iψ}``) and flip invariant, and they need no ρ̂.

* Family: centred if ``|T(c*)|² > |Σ f|²``, else shear. Within the centred family the
  ``STAR_CURL_SPLIT_DEG`` boundaries (10°, 80°: midway between star 0°, the spirals of 20°–70°
  and curl 90°) split β̂ into star, spiral and curl.
* Probabilities: the two families' log-likelihoods ``Z²/s²`` (``s² = 1 − |â|²``, the residual of
  the best fit) give ``P(family)``; β̂ is normal about β with standard deviation
  ``½·sqrt(N s²/2)/|T|`` (the phase noise of ``T``), which shares the centred family's
  probability among star, spiral and curl (wrapped to 180°). ``confidence`` is the
  probability of the answer, ``runner_up`` the next template.
* ``none``: under pure noise ``|Σ f|²/N`` is Exp(1) and ``max_c |T(c)|²/N`` the maximum of a
  field of such variables whose correlation length is a fixed share of the domain, so its
  distribution does not depend on the grid size. ``NONE_Z2`` holds the least significance
  that names a template, chosen from the false-positive rate on pure-noise fields of 16 to 200
  cells on four mask shapes (``ofdpath detect-bench`` prints the rate; 2100 such fields gave
  centred 99th percentiles 9.0–9.2 and 0.4–0.7 % named at these thresholds). A field with a
  coherent structure that no template fits (a saddle, a smooth bend) is significant for any
  template once it is large enough, so the answer also needs the template to explain at
  least ``MIN_EXPLAINED`` of the field's coherence, ``|â| / ρ̂``.

Centre O_R
----------
The distance map is flat at its minimum (an offset δ of the window changes ``b`` only at second
order, because ``Σ z̄ = 0`` on a symmetric window), so its argmin is a poor locator under noise.
The centre is taken instead from the *centre moment* ``κ = (1/N) Σ (z̄/z) f`` (the ``p = −1,
q = 1`` moment: weight ``−1 − 1 + 2 = 0``, rotation invariant). For a spiral centred in the window
``(z̄/z)·e^{2iβ} z/z̄ = e^{2iβ}`` so ``|κ| = 1``, its maximum; off-centre the cells nearest the
singularity decorrelate first, which makes ``|κ|`` a matched filter whose information is weighted
toward the singularity. O_R is the argmax of ``|κ|`` over admissible windows, refined below one
cell by 1-D parabolic fits in x and y (≈ 0.1 cell error at σ = 0.2 on a 128² grid).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft
from scipy import ndimage, special
from numpy.typing import ArrayLike

from ofdpath._types import BoolArray, FloatArray
from ofdpath.config import WINDOW_FRAC, ZETA
from ofdpath.errors import ConfigError, FieldError

__all__ = [
    "PATTERNS",
    "WINDOW_FRAC",
    "ZETA",
    "Detection",
    "WindowMoments",
    "doubled_field",
    "window_side",
    "window_moments",
    "sliding_moments",
    "invariants",
    "detection_map",
    "detect",
    "centre_sums",
    "centre_candidates",
    "sample_points",
    "point_distances",
    "synthetic_field",
    "SYNTHETIC_MASKS",
    "NONE_Z2",
]

#: Template order in maps and distance arrays.
PATTERNS: tuple[str, ...] = ("curl", "star", "spiral", "shear")
#: A spiral has 0 < |β| < 90°; the search range keeps it apart from star (β = 0) and curl (90°).
SPIRAL_BETA_RANGE_DEG = (10.0, 80.0)
#: Floor of the coherence estimate ρ̂ (a pure-noise field has ρ ≈ 0).
RHO_MIN = 0.15
#: A window takes part in the whole-field decision when it covers this share of its area.
MIN_COVERAGE = 0.5
FFT_WORKERS = 2
#: A singularity is looked for at least this share of min(H, W) inside the domain's edge.
CENTRE_MARGIN_FRAC = 0.1
#: A centred template with |β| below the first angle is a star, above the second a curl, else
#: a spiral (degrees): the midpoints between star (0°), curl (90°) and the spirals 20°–70°.
STAR_CURL_SPLIT_DEG = (10.0, 80.0)
#: Least significance ``Z² = |Σ ḡ f|²/N`` of the nearest template's family to name it
#: (else ``none``): from pure-noise fields, ``ofdpath detect-bench --calibrate``.
NONE_Z2 = {"centred": 10.0, "shear": 6.0}
#: Least share of the field's coherence the nearest template must explain (``a / ρ̂``).
MIN_EXPLAINED = 0.5

_NONE = -1
#: Mask shapes of :func:`synthetic_field`.
SYNTHETIC_MASKS = ("square", "disk", "ellipse", "notched")


# --------------------------------------------------------------------------------------------
# doubled field and windows


def doubled_field(vx: ArrayLike, vy: ArrayLike,
                  mask: ArrayLike | None = None) -> tuple[np.ndarray, BoolArray]:
    """Unit doubled field ``f = e^{2iθ}`` and the cells that count.

    Parameters
    ----------
    vx, vy : (H, W) float
    mask : (H, W) bool, optional

    Returns
    -------
    f : (H, W) complex128
        ``e^{2iθ}`` on valid cells, 0 elsewhere. Exactly invariant to ``v → −v``.
    valid : (H, W) bool
        Inside the mask and a vector that is not ~0 (|v| > 1e-9 · max |v|).
    """
    vx = np.asarray(vx, dtype=np.float64)
    vy = np.asarray(vy, dtype=np.float64)
    n2 = vx * vx + vy * vy
    valid = np.isfinite(n2)
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    top = float(np.max(n2, where=valid, initial=0.0))
    valid &= (n2 > 1e-18 * top) if top > 0 else np.zeros_like(valid)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = ((vx * vx - vy * vy) + 2j * (vx * vy)) / n2
    f = np.where(valid, f, 0.0 + 0.0j)
    return f, valid


def window_side(shape: tuple[int, int], window_frac: float = WINDOW_FRAC) -> int:
    """Odd window side ``R_s`` ≈ ``window_frac`` · min(H, W), at least 3 and at most min(H, W)."""
    if not (0.0 < window_frac <= 1.0) or not math.isfinite(window_frac):
        raise ConfigError(f"window_frac must be in (0, 1], got {window_frac}")
    n = int(min(shape))
    r = int(round(window_frac * n))
    r = max(3, min(r, n))
    if r % 2 == 0:
        r = r - 1 if r - 1 >= 3 else r + 1
    return r


def _lag_products(f: np.ndarray, valid: BoolArray) -> tuple[FloatArray, FloatArray]:
    """Per cell: Σ Re(f_a · conj f_b) over its neighbour pairs, and their count.

    Four of the eight neighbours (right, below, and the two lower diagonals), so that every
    unordered neighbour pair is counted once and belongs to its first cell.
    """
    g = np.zeros(f.shape)
    cnt = np.zeros(f.shape)
    h, w = f.shape
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = (slice(0, h - di), slice(max(0, -dj), w - max(0, dj)))
        b = (slice(di, h), slice(max(0, dj), w + min(0, dj)))
        pair = valid[a] & valid[b]
        g[a] += np.where(pair, (f[a] * np.conj(f[b])).real, 0.0)
        cnt[a] += pair
    return g, cnt


# --------------------------------------------------------------------------------------------
# direct moments of one window


@dataclass(frozen=True)
class WindowMoments:
    """Moments of one window, by direct summation.

    Attributes
    ----------
    c : dict[(p, q)] -> complex
        ``c_pq = (1/N) Σ z^p z̄^q f`` for p + q ≤ order.
    m : dict[(p, q)] -> complex
        The same moments of the covered-cell indicator (the window's shape).
    n : int
        Covered cells N.
    rho2 : float
        Mean lag-one autocorrelation ``Re f_i f̄_j`` over the 8-neighbour pairs whose first
        cell is covered (coherence² ρ̂²), NaN if there is none.
    a_star : float
        ``|mean(z/z̄)|`` over covered cells (``a0`` of a centred template on this window).
    """

    c: dict
    m: dict
    n: int
    rho2: float
    a_star: float


def window_moments(vx: ArrayLike, vy: ArrayLike, mask: ArrayLike | None = None, *,
                   centre_xy: tuple[float, float] | None = None,
                   window: float | None = None, order: int = 2) -> WindowMoments:
    """Moments of one square window by direct summation (the reference for the FFT version).

    Parameters
    ----------
    vx, vy : (H, W) float
    mask : (H, W) bool, optional
    centre_xy : (x, y), optional
        Window centre in cell coordinates (x = column, y = row); default the field centre.
    window : float, optional
        Window side in cells; cells with ``|dx|, |dy| ≤ window/2`` are included and coordinates
        are divided by ``window/2``. Default: the whole field (side ``max(H, W)``).
    order : int
        Highest ``p + q``.

    Returns
    -------
    WindowMoments
    """
    f, valid = doubled_field(vx, vy, mask)
    h_, w_ = f.shape
    cx, cy = ((w_ - 1) / 2.0, (h_ - 1) / 2.0) if centre_xy is None else centre_xy
    side = float(max(h_, w_)) if window is None else float(window)
    half = side / 2.0
    ys, xs = np.mgrid[0:h_, 0:w_]
    dx = xs - cx
    dy = ys - cy
    inw = valid & (np.abs(dx) <= half + 1e-9) & (np.abs(dy) <= half + 1e-9)
    n = int(inw.sum())
    z = (dx[inw] + 1j * dy[inw]) / half
    fv = f[inw]
    zb = np.conj(z)
    c, m = {}, {}
    for p in range(order + 1):
        for q in range(order + 1 - p):
            k = z ** p * zb ** q
            c[(p, q)] = complex(np.sum(k * fv) / max(n, 1))
            m[(p, q)] = complex(np.sum(k) / max(n, 1))
    # neighbour pairs are attributed to their first (left / upper) cell, as in the FFT version
    g, cnt = _lag_products(f, valid)
    gc = float(cnt[inw].sum())
    rho2 = float(g[inw].sum() / gc) if gc else float("nan")
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(np.abs(z) > 0, z / np.where(z == 0, 1, zb), 0)
    a_star = float(abs(np.sum(u)) / max(n, 1))
    return WindowMoments(c=c, m=m, n=n, rho2=rho2, a_star=a_star)


def invariants(wm: WindowMoments) -> np.ndarray:
    """The complete rotation-invariant set for p + q ≤ 2 of the doubled field.

    ``[c02, c00·c̄01², c11·c̄01², c10·c̄01³, c20·c̄01⁴, |c01|]`` (module docstring). Every
    entry has total weight 0 under ``c_pq → e^{i(p−q+2)ψ} c_pq``.

    Returns
    -------
    (6,) complex128
    """
    c = wm.c
    b = np.conj(c[(0, 1)])
    return np.array([c[(0, 2)], c[(0, 0)] * b ** 2, c[(1, 1)] * b ** 2, c[(1, 0)] * b ** 3,
                     c[(2, 0)] * b ** 4, abs(c[(0, 1)])], dtype=np.complex128)


# --------------------------------------------------------------------------------------------
# sliding moments by FFT


@functools.lru_cache(maxsize=2)   # ~40 MB per entry at 512²
def kernels_hat(side: int, pad: tuple[int, int], which: tuple[str, ...]) -> dict:
    """FFTs of the flipped window kernels, zero-padded to ``pad``."""
    r = side // 2
    half = side / 2.0
    d = np.arange(-r, r + 1, dtype=np.float64)
    z = (d[None, :] + 1j * d[:, None]) / half          # rows = dy, columns = dx
    zb = np.conj(z)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(z != 0, z / np.where(z == 0, 1, zb), 0)
    table = {
        "1": np.ones_like(z),
        "1+i|z|2": 1.0 + 1j * (z * zb).real,
        "zb2": zb ** 2,
        "z/zb": u,
        "zb/z": np.conj(u),
        "zb": zb,
        "z": z,
        "zz": z * zb,
        "z2": z ** 2,
    }
    out = {}
    for key in which:
        k = table[key][::-1, ::-1]                    # correlation = convolution with flip
        out[key] = sfft.fft2(k, s=pad, workers=FFT_WORKERS)
    return out


def sliding_moments(f: np.ndarray, valid: BoolArray, side: int, *, full: bool = False) -> dict:
    """Window sums for every window centre at once (FFT correlation).

    Parameters
    ----------
    f : (H, W) complex
        Doubled field, 0 on invalid cells.
    valid : (H, W) bool
    side : int
        Odd window side R.
    full : bool
        Also return the f-sums of ``z̄, z, |z|², z²`` (for the complete invariant set).

    Returns
    -------
    dict of (H, W) arrays, indexed by window centre (row, column):
        ``N`` covered cells, ``Q = Σ|z|²``, ``S00 = Σ f``, ``S02 = Σ z̄² f``, ``P02 = Σ z̄²``,
        ``A = Σ z/z̄`` (over covered cells), ``T = Σ (z̄/z) f`` (centre moment), ``G`` the
        lag-product sum and ``Gc`` the pair count;
        with ``full``: ``S01, S10, S11, S20``. Coordinates ``z`` are normalised by ``side/2``.
    """
    h, w = f.shape
    r = side // 2
    # Circular correlation of period P aliases full[n ± P] onto n; the centres we read,
    # n in [r, r + h), stay clean as soon as P >= h + r (not h + 2r): ~1.5x fewer FFT points.
    pad = (sfft.next_fast_len(h + r), sfft.next_fast_len(w + r))
    keys = ("1", "1+i|z|2", "zb2", "z/zb", "zb/z") + (("zb", "z", "zz", "z2") if full else ())
    K = kernels_hat(side, pad, keys)
    m = valid.astype(np.float64)
    g, cnt = _lag_products(f, valid)
    F = sfft.fft2(f, s=pad, workers=FFT_WORKERS)
    Mh = sfft.fft2(m, s=pad, workers=FFT_WORKERS)
    Gh = sfft.fft2(g + 1j * cnt, s=pad, workers=FFT_WORKERS)

    def back(x):
        return sfft.ifft2(x, workers=FFT_WORKERS)[r:r + h, r:r + w]

    nq = back(Mh * K["1+i|z|2"])
    gg = back(Gh * K["1"])
    out = {
        "N": np.rint(nq.real),
        "Q": nq.imag,
        "S00": back(F * K["1"]),
        "S02": back(F * K["zb2"]),
        "P02": back(Mh * K["zb2"]),
        "A": back(Mh * K["z/zb"]),
        "T": back(F * K["zb/z"]),
        "G": gg.real,
        "Gc": np.rint(gg.imag),
    }
    if full:
        out["S01"] = back(F * K["zb"])
        out["S10"] = back(F * K["z"])
        out["S11"] = back(F * K["zz"])
        out["S20"] = back(F * K["z2"])
    return out


# --------------------------------------------------------------------------------------------
# distances


def _distances(S00, S02, N, Q, P02, A, G, Gc):
    """Template distances from window sums (arrays broadcast; see module docstring).

    Returns
    -------
    d : (..., 4) float  distances in PATTERNS order
    beta : (...) float  best spiral angle, radians (signed)
    alpha : (...) float  shear angle arg(c00)/2, radians in (−π/2, π/2]
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        Nn = np.maximum(N, 1.0)
        Qn = np.where(Q > 0, Q, 1.0)
        c00 = S00 / Nn
        b_raw = S02 / Qn
        rho2 = np.where(Gc > 0, G / np.maximum(Gc, 1.0), 1.0)
        rho = np.sqrt(np.clip(rho2, RHO_MIN ** 2, 1.0))
        a = np.abs(c00) / rho
        b = b_raw / rho
        a0 = np.abs(A) / Nn
        nc = np.sqrt(a0 ** 2 + 1.0)
        da2 = (a - a0) ** 2
        d_star = np.sqrt(da2 + np.abs(b - 1.0) ** 2) / nc
        d_curl = np.sqrt(da2 + np.abs(b + 1.0) ** 2) / nc
        bh = 0.5 * np.angle(b)                               # (−π/2, π/2]
        lo, hi = np.radians(SPIRAL_BETA_RANGE_DEG)
        sgn = np.where(bh < 0, -1.0, 1.0)
        beta = sgn * np.clip(np.abs(bh), lo, hi)
        d_spiral = np.sqrt(da2 + np.abs(b - np.exp(2j * beta)) ** 2) / nc
        alpha = 0.5 * np.angle(c00)
        m02 = P02 / Qn
        b0 = np.exp(2j * alpha) * m02
        d_shear = np.sqrt((a - 1.0) ** 2 + np.abs(b - b0) ** 2) / np.sqrt(1.0 + np.abs(m02) ** 2)
    d = np.stack([d_curl, d_star, d_spiral, d_shear], axis=-1)
    return d, beta, alpha


def _admissible(valid: BoolArray, N: np.ndarray, side: int) -> BoolArray:
    need = MIN_COVERAGE * side * side
    ok = valid & (N >= need)
    if not ok.any():                       # a narrow domain: take the best-covered windows
        ok = valid & (N >= 0.5 * N[valid].max())
    return ok


@dataclass(frozen=True)
class Detection:
    """Result of :func:`detect`.

    Attributes
    ----------
    pattern : str
        ``curl``, ``star``, ``spiral``, ``shear`` or ``none``.
    alpha_deg : float or None
        Shear angle α in degrees, (−90, 90], from ``arg(c00)/2`` of the whole field (shear only).
    beta_deg : float or None
        Spiral angle β in degrees, signed (spiral only).
    centre_xy : (float, float) or None
        Singularity O_R in cell coordinates (x = column, y = row), sub-cell (curl/star/spiral).
    distances : dict[str, float]
        The paper's normalised distance ‖M − M0‖/‖M0‖ of the invariants to each template:
        curl, star and spiral on the window centred on the singularity found, shear on the
        whole field (module docstring).
    window : int
        Window side R_s in cells.
    map_pattern : (H, W) int8 or None
        Per window centre: index into PATTERNS of the nearest template within ζ, −1 none or
        not admissible (with ``with_map``).
    map_distance : (H, W, 4) float or None
        Per window centre distances in PATTERNS order, NaN where not admissible.
    probabilities : dict[str, float]
        Posterior probability of each template given that one of them is present (they add
        up to 1; "Matched filter and calibration" in the module docstring).
    confidence : float or None
        ``probabilities[pattern]``; None for ``none``.
    runner_up : str
        The template of second highest probability.
    score : float
        Significance ``Z² = |Σ ḡ f|² / N`` of the nearest template's family (centred or shear).
    threshold : float
        The ``Z²`` that family needs to be named (:data:`NONE_Z2`); below it the answer is
        ``none``.
    explained : float
        The share of the field's coherence the nearest template explains, ``a / ρ̂``
        (at least :data:`MIN_EXPLAINED` to be named).
    nearest : str
        The template the matched filter fits best (``pattern`` unless that is ``none``).
    fit_centre_xy : (float, float) or None
        The centre of the best centred fit whatever the answer (``centre_xy`` is set only
        when a centred template is named).
    """

    pattern: str
    alpha_deg: float | None
    beta_deg: float | None
    centre_xy: tuple[float, float] | None
    distances: dict
    window: int
    map_pattern: np.ndarray | None = None
    map_distance: np.ndarray | None = None
    probabilities: dict = dataclasses.field(default_factory=dict)
    confidence: float | None = None
    runner_up: str = ""
    score: float = 0.0
    threshold: float = 0.0
    explained: float = 0.0
    nearest: str = ""
    fit_centre_xy: tuple[float, float] | None = None

    def to_json(self) -> dict:
        """SPEC §3 ``detect --json`` object (plus ``beta_deg``, ``centre_xy``, ``window`` and
        the calibrated answer: ``confidence``, ``probabilities``, ``runner_up``, ``score``,
        ``threshold``, ``explained``)."""
        return {
            "pattern": self.pattern,
            "alpha_deg": self.alpha_deg,
            "distances": {k: float(v) for k, v in self.distances.items()},
            "beta_deg": self.beta_deg,
            "centre_xy": None if self.centre_xy is None else [float(c) for c in self.centre_xy],
            "window": self.window,
            "confidence": self.confidence,
            "probabilities": {k: float(v) for k, v in self.probabilities.items()},
            "runner_up": self.runner_up,
            "score": float(self.score),
            "threshold": float(self.threshold),
            "explained": float(self.explained),
            "nearest": self.nearest,
        }


def _check_zeta(zeta: float) -> None:
    if not (math.isfinite(zeta) and zeta > 0):
        raise ConfigError(f"zeta must be a positive number, got {zeta}")


def detection_map(vx: ArrayLike, vy: ArrayLike, mask: ArrayLike | None = None, *,
                  window_frac: float = WINDOW_FRAC,
                  zeta: float = ZETA) -> tuple[np.ndarray, np.ndarray, int]:
    """Per-window classification: pattern index and template distances at every window centre.

    Parameters
    ----------
    vx, vy : (H, W) float
    mask : (H, W) bool, optional
    window_frac : float
        Window side as a fraction of min(H, W).
    zeta : float
        Classification threshold.

    Returns
    -------
    map_pattern : (H, W) int8
        Index into PATTERNS, −1 for none or a window that is not admissible.
    map_distance : (H, W, 4) float
        Distances in PATTERNS order; NaN where the window is not admissible.
    side : int
        Window side in cells.
    """
    _check_zeta(zeta)
    f, valid = doubled_field(vx, vy, mask)
    side = window_side(f.shape, window_frac)
    _, d, _, ok = _window_distances(f, valid, side)
    return _classify_map(d, ok, zeta), d, side


def _window_distances(f, valid, side):
    """Sliding sums, per-window distances (NaN where not admissible), spiral β, admissible."""
    s = sliding_moments(f, valid, side)
    d, beta, _ = _distances(s["S00"], s["S02"], s["N"], s["Q"], s["P02"], s["A"], s["G"], s["Gc"])
    ok = _admissible(valid, s["N"], side)
    d[~ok] = np.nan
    return s, d, beta, ok


def _classify_map(d, ok, zeta):
    dd = np.where(ok[..., None], d, np.inf)
    best = np.argmin(dd, axis=-1)
    dmin = np.take_along_axis(dd, best[..., None], -1)[..., 0]
    return np.where(ok & (dmin <= zeta), best, _NONE).astype(np.int8)


def _parabolic(dm: np.ndarray, i: int, j: int) -> tuple[float, float]:
    """Sub-cell offset (dy, dx) of the minimum of ``dm`` near (i, j) by 1-D parabolic fits."""
    def fit(a, b, c):
        den = a - 2.0 * b + c
        if not (np.isfinite(a) and np.isfinite(c)) or den <= 0:
            return 0.0
        return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))

    h, w = dm.shape
    dy = fit(dm[i - 1, j], dm[i, j], dm[i + 1, j]) if 0 < i < h - 1 else 0.0
    dx = fit(dm[i, j - 1], dm[i, j], dm[i, j + 1]) if 0 < j < w - 1 else 0.0
    return dy, dx


# --------------------------------------------------------------------------------------------
# whole-field matched filter


@functools.lru_cache(maxsize=4)
def _centre_kernel_hat(h: int, w: int, pad: tuple[int, int]) -> np.ndarray:
    """FFT of the flipped kernel ``conj(e^{2iφ}) = d̄/d`` over every offset of an (h, w) grid."""
    dy = np.arange(-(h - 1), h, dtype=np.float64)
    dx = np.arange(-(w - 1), w, dtype=np.float64)
    d = dx[None, :] + 1j * dy[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(d != 0, np.conj(d) / np.where(d == 0, 1, d), 0)
    return sfft.fft2(k[::-1, ::-1], s=pad, workers=FFT_WORKERS)


def centre_sums(f: np.ndarray) -> np.ndarray:
    """``T(c) = Σ_x conj(e^{2iφ_c(x)}) f(x)`` over the whole grid for every cell centre ``c``.

    ``φ_c`` is the polar angle about ``c``; ``f`` is 0 off the valid cells, and the cell at
    ``c`` counts 0. One FFT correlation with a kernel twice the grid's size.
    """
    h, w = f.shape
    pad = (sfft.next_fast_len(3 * h - 2), sfft.next_fast_len(3 * w - 2))
    full = sfft.ifft2(sfft.fft2(f, s=pad, workers=FFT_WORKERS) * _centre_kernel_hat(h, w, pad),
                      workers=FFT_WORKERS)
    return full[h - 1:2 * h - 1, w - 1:2 * w - 1]


def _centre_sum_at(f: np.ndarray, valid: BoolArray, cx: float, cy: float) -> complex:
    ys, xs = np.nonzero(valid)
    d = (xs - cx) + 1j * (ys - cy)
    keep = np.abs(d) > 1e-9
    d = d[keep]
    return complex(np.sum(np.conj(d) / d * f[ys[keep], xs[keep]]))


def centre_candidates(valid: BoolArray) -> BoolArray:
    """Cells where a singularity is looked for: valid cells at least
    ``CENTRE_MARGIN_FRAC · min(H, W)`` (and 1.5 cells) from the domain's edge; the deepest
    cells when none is."""
    h, w = valid.shape
    edt = ndimage.distance_transform_edt(np.pad(valid, 1))[1:-1, 1:-1]
    ok = valid & (edt >= max(1.5, CENTRE_MARGIN_FRAC * min(h, w)))
    if not ok.any():
        ok = valid & (edt >= edt.max())
    return ok


def _wrapped_normal_mass(mu: float, sd: float, lo: float, hi: float) -> float:
    """Mass of N(mu, sd²) wrapped to a period of π inside [lo, hi] (radians, |.| ≤ π/2)."""
    if sd <= 0:
        x = ((mu + np.pi / 2) % np.pi) - np.pi / 2
        return float(lo <= x <= hi)
    k = np.arange(-2, 3) * np.pi
    z = (np.array([hi, lo])[:, None] - mu - k[None, :]) / (sd * math.sqrt(2.0))
    return float(np.clip(0.5 * np.sum(special.erf(z[0]) - special.erf(z[1])), 0.0, 1.0))


def _centred_split(beta: float, sd: float) -> dict:
    """P(star), P(curl), P(spiral) of a centred template whose angle β is N(beta, sd²)."""
    lo, hi = np.radians(STAR_CURL_SPLIT_DEG)
    p_star = _wrapped_normal_mass(beta, sd, -lo, lo)
    p_curl = (_wrapped_normal_mass(beta, sd, hi, np.pi / 2)
              + _wrapped_normal_mass(beta, sd, -np.pi / 2, -hi))
    p_curl = min(p_curl, 1.0 - p_star)
    return {"star": p_star, "curl": p_curl, "spiral": max(0.0, 1.0 - p_star - p_curl)}


def _centred_kind(beta_deg: float) -> str:
    lo, hi = STAR_CURL_SPLIT_DEG
    b = abs(beta_deg)
    return "star" if b < lo else "curl" if b > hi else "spiral"


def detect(vx: ArrayLike, vy: ArrayLike, mask: ArrayLike | None = None, *,
           window_frac: float = WINDOW_FRAC, zeta: float = ZETA,
           with_map: bool = False) -> Detection:
    """Classify an orientation field as curl, star, spiral, shear or none.

    The whole-field matched filter decides (module docstring, "Matched filter and
    calibration"); the paper's invariant distances are computed beside it.

    Parameters
    ----------
    vx, vy : (H, W) float
        Field (orientation only; sign and length of each vector irrelevant).
    mask : (H, W) bool, optional
        True inside the domain.
    window_frac : float
        Sliding-window side as a fraction of min(H, W) (paper: 2/3): the windows of the
        paper's distances and of the map.
    zeta : float
        Threshold on the paper's distance in the per-window map (paper: 0.15).
    with_map : bool
        Also return the per-window map.

    Returns
    -------
    Detection

    Examples
    --------
    >>> vx, vy, m = synthetic_field("curl", 64, sigma=0.0, flip=False)
    >>> detect(vx, vy, m).pattern
    'curl'
    """
    _check_zeta(zeta)
    f, valid = doubled_field(vx, vy, mask)
    if not valid.any():
        raise FieldError("field: no non-zero vector inside the mask")
    h, w = f.shape
    n = float(valid.sum())
    side = window_side(f.shape, window_frac)

    # Matched filter: the centred family at the best centre, shear over the whole field.
    cand = centre_candidates(valid)
    T = centre_sums(f)
    t2 = np.where(cand, np.abs(T) ** 2, -1.0)
    ic, jc = np.unravel_index(int(np.argmax(t2)), t2.shape)
    dy, dx = _parabolic(-np.where(cand, t2, np.nan), int(ic), int(jc))
    cx, cy = float(jc + dx), float(ic + dy)
    t_c = _centre_sum_at(f, valid, cx, cy)
    if abs(t_c) < abs(T[ic, jc]):                        # the sub-cell step did not help
        cx, cy, t_c = float(jc), float(ic), complex(T[ic, jc])
    s00 = complex(np.sum(f[valid]))
    z2_c = abs(t_c) ** 2 / n
    z2_s = abs(s00) ** 2 / n
    beta = 0.5 * float(np.angle(t_c))                    # (−π/2, π/2]

    # Posterior probabilities (complex Gaussian residual of the best fit, variance s²).
    a_best = math.sqrt(max(z2_c, z2_s) / n)
    s2 = max(1.0 - a_best ** 2, 1e-9)
    ll = np.array([z2_c, z2_s]) / s2
    ll -= ll.max()
    p_fam = np.exp(ll) / np.exp(ll).sum()
    sd_beta = 0.5 * math.sqrt(n * s2 / 2.0) / max(abs(t_c), 1e-300)
    split = _centred_split(beta, sd_beta)
    probs = {k: float(p_fam[0] * split[k]) for k in ("curl", "star", "spiral")}
    probs["shear"] = float(p_fam[1])
    probs = {k: probs[k] for k in PATTERNS}

    family = "shear" if z2_s > z2_c else "centred"
    nearest = "shear" if family == "shear" else _centred_kind(math.degrees(beta))
    score = z2_s if family == "shear" else z2_c
    threshold = NONE_Z2[family]
    g, cnt = _lag_products(f, valid)
    rho = math.sqrt(min(max(float(g.sum()) / max(float(cnt.sum()), 1.0), RHO_MIN ** 2), 1.0))
    explained = a_best / rho
    named = score >= threshold and explained >= MIN_EXPLAINED
    pattern = nearest if named else "none"
    ranked = sorted(PATTERNS, key=lambda k: -probs[k])
    runner = next(k for k in ranked if k != nearest)

    # The paper's distances: centred templates on the window centred at the singularity found,
    # shear over the whole field.
    _, d, _, ok = _window_distances(f, valid, side)
    iw, jw = int(round(cy)), int(round(cx))
    if ok[iw, jw]:
        dist = {PATTERNS[k]: float(d[iw, jw, k]) for k in range(3)}
    else:
        pd = point_distances(vx, vy, mask, [(iw, jw)], window_frac=window_frac)[0]
        dist = {k: pd[k] for k in PATTERNS[:3]}
    ys, xs = np.nonzero(valid)
    z = ((xs - xs.mean()) + 1j * (ys - ys.mean())) / (side / 2.0)
    fv = f[valid]
    dfull, _, alpha = _distances(np.sum(fv), np.sum(np.conj(z) ** 2 * fv), float(fv.size),
                                 float(np.sum(np.abs(z) ** 2)), np.sum(np.conj(z) ** 2), 0.0,
                                 float(g.sum()), float(cnt.sum()))
    dist["shear"] = float(dfull[3])

    alpha_deg = beta_deg = centre = None
    if pattern == "shear":
        alpha_deg = float(np.degrees(0.5 * np.angle(s00)))
    elif pattern != "none":
        centre = (cx, cy)
        if pattern == "spiral":
            beta_deg = float(np.degrees(beta))
    mp = md = None
    if with_map:
        mp, md = _classify_map(d, ok, zeta), d
    return Detection(pattern=pattern, alpha_deg=alpha_deg, beta_deg=beta_deg, centre_xy=centre,
                     distances=dist, window=side, map_pattern=mp, map_distance=md,
                     probabilities=probs,
                     confidence=None if pattern == "none" else probs[pattern],
                     runner_up=runner, score=float(score), threshold=float(threshold),
                     explained=float(explained), nearest=nearest, fit_centre_xy=(cx, cy))


def sample_points(det: Detection, shape: tuple[int, int]) -> list[tuple[int, int]]:
    """Four window centres ``(row, col)`` for a Table 2/4-style print: the singularity found
    (that of the best centred fit when the answer is ``none`` and the nearest template is
    centred; the grid centre for shear), then 1/8 of the side diagonally down-right,
    diagonally down-left and straight up from it, clipped to the grid."""
    h, w = shape
    c = det.centre_xy
    if c is None and det.pattern == "none" and det.nearest in ("curl", "star", "spiral"):
        c = det.fit_centre_xy
    if c is not None:
        c_row, c_col = int(round(c[1])), int(round(c[0]))
    else:
        c_row, c_col = (h - 1) // 2, (w - 1) // 2
    q = max(1, min(h, w) // 8)
    pts = [(c_row, c_col), (c_row + q, c_col + q), (c_row + q, c_col - q), (c_row - q, c_col)]
    return [(int(np.clip(r, 0, h - 1)), int(np.clip(c, 0, w - 1))) for r, c in pts]


def point_distances(vx: ArrayLike, vy: ArrayLike, mask: ArrayLike | None, points, *,
                    window_frac: float = WINDOW_FRAC) -> list[dict]:
    """The paper's distances ‖M_ij − M0‖/‖M0‖ of the windows centred at ``points``
    (``(row, col)``), every template, computed by direct summation (a window that is not
    admissible for the map is still evaluated): Tables 2 and 4 of the paper."""
    f, valid = doubled_field(vx, vy, mask)
    side = window_side(f.shape, window_frac)
    out = []
    for r, c in points:
        wm = window_moments(vx, vy, mask, centre_xy=(float(c), float(r)), window=side)
        n = max(wm.n, 1)
        rho2 = wm.rho2 if math.isfinite(wm.rho2) else 1.0
        d, _, _ = _distances(wm.c[(0, 0)] * n, wm.c[(0, 2)] * n, float(n),
                             float(wm.m[(1, 1)].real) * n, wm.m[(0, 2)] * n, wm.a_star * n,
                             rho2, 1.0)
        out.append({"row": int(r), "col": int(c), "cells": int(wm.n),
                    **{p: float(d[k]) for k, p in enumerate(PATTERNS)}})
    return out


# --------------------------------------------------------------------------------------------
# synthetic fields


def synthetic_field(kind: str, size: int, *, centre: tuple[float, float] | None = None,
                    rotation_deg: float = 0.0, beta_deg: float = 45.0, alpha_deg: float = 0.0,
                    sigma: float = 0.0, rng: np.random.Generator | int | None = None,
                    mask: str = "square", flip: bool = True, magnitude: str = "unit"
                    ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """A template field (SPEC §1), rotated, degraded by noise and random sign flips.

    Parameters
    ----------
    kind : {"star", "curl", "spiral", "shear", "noise"}
        Star θ = φ, curl θ = φ + 90°, spiral θ = φ + β, shear θ = α; noise: uniform random θ.
    size : int
        Grid side (H = W = size).
    centre : (x, y), optional
        Singularity in cell coordinates (x = column, y = row); default the grid centre.
    rotation_deg : float
        Rotation of the domain and the vectors about ``centre`` (degrees).
    beta_deg, alpha_deg : float
        Spiral angle β and shear angle α (degrees).
    sigma : float
        Standard deviation of zero-mean Gaussian noise added to each unit vector's components
        before renormalising.
    rng : Generator or int, optional
        Random source (noise, flips, noise kind).
    mask : {"square", "disk", "ellipse", "notched"}
        All cells; the inscribed disk about the grid centre; an ellipse of random semi-axes
        (0.45–0.5 of the side) and orientation about the grid centre; the square less a random
        rectangle cut in from one side (0.15–0.25 of the side deep, a third to a
        half wide, never reaching the centre region).
    flip : bool
        Multiply each cell's vector by a random ±1 (the field is bidirectional).
    magnitude : {"unit", "random"}
        Unit vectors, or each scaled by a random length (log-uniform in [0.1, 10]): an
        orientation field carries no information in its lengths.

    Returns
    -------
    vx, vy : (size, size) float64
        Unit vectors (0 outside the mask).
    mask : (size, size) bool
    """
    if kind not in ("star", "curl", "spiral", "shear", "noise"):
        raise ConfigError(f"unknown synthetic field kind {kind!r}")
    if mask not in SYNTHETIC_MASKS:
        raise ConfigError(f"mask must be one of {', '.join(SYNTHETIC_MASKS)}, got {mask!r}")
    if magnitude not in ("unit", "random"):
        raise ConfigError(f"magnitude must be 'unit' or 'random', got {magnitude!r}")
    rng = np.random.default_rng(rng)
    n = int(size)
    c0 = (n - 1) / 2.0
    cx, cy = (c0, c0) if centre is None else centre
    ys, xs = np.mgrid[0:n, 0:n].astype(np.float64)
    psi = math.radians(rotation_deg)
    phi = np.arctan2(ys - cy, xs - cx) - psi        # polar angle in the template's frame
    if kind == "star":
        th = phi
    elif kind == "curl":
        th = phi + np.pi / 2
    elif kind == "spiral":
        th = phi + math.radians(beta_deg)
    elif kind == "shear":
        th = np.full_like(phi, math.radians(alpha_deg))
    else:
        th = rng.uniform(-np.pi, np.pi, phi.shape)
    th = th + psi
    vx = np.cos(th)
    vy = np.sin(th)
    if sigma > 0:
        vx = vx + rng.normal(0.0, sigma, vx.shape)
        vy = vy + rng.normal(0.0, sigma, vy.shape)
        nrm = np.hypot(vx, vy)
        nrm = np.where(nrm > 0, nrm, 1.0)
        vx, vy = vx / nrm, vy / nrm
    if flip:
        s = rng.choice(np.array([-1.0, 1.0]), size=vx.shape)
        vx, vy = vx * s, vy * s
    if magnitude == "random":
        r = np.exp(rng.uniform(math.log(0.1), math.log(10.0), vx.shape))
        vx, vy = vx * r, vy * r
    if mask == "disk":
        m = (xs - c0) ** 2 + (ys - c0) ** 2 <= (n / 2.0) ** 2
    elif mask == "ellipse":
        a, b = rng.uniform(0.45, 0.5, 2) * n
        t = rng.uniform(0.0, np.pi)
        ex = (xs - c0) * math.cos(t) + (ys - c0) * math.sin(t)
        ey = -(xs - c0) * math.sin(t) + (ys - c0) * math.cos(t)
        m = (ex / a) ** 2 + (ey / b) ** 2 <= 1.0
    elif mask == "notched":
        m = np.ones((n, n), dtype=bool)
        depth = int(round(rng.uniform(0.15, 0.25) * n))
        width = int(round(rng.uniform(1.0 / 3.0, 0.5) * n))
        start = int(rng.integers(0, n - width + 1))
        side = int(rng.integers(0, 4))
        cut = np.zeros((n, n), dtype=bool)
        cut[:depth, start:start + width] = True
        m &= ~np.rot90(cut, side)
    else:
        m = np.ones((n, n), dtype=bool)
    vx = np.where(m, vx, 0.0)
    vy = np.where(m, vy, 0.0)
    return vx, vy, m
