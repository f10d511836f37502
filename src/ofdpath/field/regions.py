r"""Region decomposition of an orientation field with several patterns (beyond the paper).

A surface whose feed directions hold several patterns (a trough beside a dome: shear beside
curl) is machined region by region, each with its own strategy. :func:`segment` splits the
field grid into regions (this module); :func:`ofdpath.paths.regions.plan_regions` plans and
joins their tracks.

Segmentation by model fitting
-----------------------------
1. *Proposals.* The per-window classification of :func:`ofdpath.field.moments.detection_map` with a
   smaller window (``window_frac``, default 1/3) gives candidate templates: every connected
   set of windows that match shear within ζ proposes a shear of angle ``arg(Σ f)/2`` over the set;
   the window whose centre moment ``T = Σ (z̄/z) f`` (the matched filter of
   :func:`ofdpath.field.moments.detect`, on the window) explains the largest share of its
   coherence, ``|T|/N / ρ̂ ≥ CENTRED_EXPLAINED``, significantly (``moments.NONE_Z2``) and with
   ``CENTRED_COVERAGE`` of its area covered, proposes a centred template at its centre (star,
   spiral or curl by ``arg T / 2``), and so on one window away, up to ``MAX_CENTRED``.
   Near-duplicates are merged (shear angles within ``MERGE_ALPHA_DEG``, centres within half a
   window).
2. *Assignment.* Each model k predicts a doubled field ``g_k`` at every cell (shear
   ``e^{2iα}``, star ``e^{2iφ}``, curl ``−e^{2iφ}``, spiral ``e^{2i(φ+β)}``, φ the polar angle
   about the model's centre). The residual ``1 − Re(f ḡ_k)`` (0 for a perfect fit, 2 for a
   perpendicular orientation) is averaged over a box of ``smooth`` cells, weighted by the
   field's coherence, and every cell takes the model of least residual. Averaging is what
   separates a curl from a shear far from the curl's centre, where the two agree locally.
3. *Cleaning.* A mode filter, then connected components: those smaller than
   ``min_area_frac`` of the domain are emptied and refilled from the nearest kept component.
4. *Per region.* :func:`ofdpath.field.moments.detect` runs again on each region's own masked field
   (cropped to the region's bounding box, so that the paper's 2/3 window is relative to the
   region) for the region's pattern, α and centre.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import contourpy
import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.errors import ConfigError, FieldError
from ofdpath.field.moments import (NONE_Z2, PATTERNS, RHO_MIN, STAR_CURL_SPLIT_DEG, ZETA, detect,
                                  detection_map, doubled_field, sliding_moments)

__all__ = ["Region", "segment", "face_labels", "dominant_angle_deg", "REGION_STRATEGY"]

#: Region pattern -> strategy; ``none`` is a zigzag at the region's dominant angle.
REGION_STRATEGY = {"curl": "contour", "spiral": "spiral", "star": "radial", "shear": "zigzag",
                   "none": "zigzag"}
#: Shear proposals closer than this in angle are one model.
MERGE_ALPHA_DEG = 12.0
#: A shear proposal needs at least this share of the domain in matching windows.
MIN_PROPOSAL_FRAC = 0.02
#: A window proposes a centred template when its centre moment explains this share of its
#: coherence (and is significant, moments.NONE_Z2); at most MAX_CENTRED are proposed.
CENTRED_EXPLAINED = 0.6
MAX_CENTRED = 3
#: ... from a window that covers this share of its area (a window cut by the domain's edge
#: sees a half-turn of any field there as a singularity).
CENTRED_COVERAGE = 0.8
#: Growth seeds: cells whose averaged residual is below SEED_RESIDUAL and this much below
#: every other model's.
SEED_MARGIN = 0.05
SEED_RESIDUAL = 0.25


@dataclass(frozen=True, eq=False)
class Region:
    """One region of the field grid machined with one strategy.

    Attributes
    ----------
    mask : (H, W) bool
        Cells of the field grid in the region.
    pattern : str
        ``curl``, ``star``, ``spiral``, ``shear`` or ``none`` (detect on the region's field).
    alpha_deg : float or None
        Shear angle in UV, degrees from +u (shear only).
    centre_uv : (float, float) or None
        Singularity in UV (curl, star, spiral).
    distances : dict[str, float]
        Template distances of the region's detection.
    area_frac : float
        Share of the field's covered cells.
    polygon_uv : (k, 2) float
        Outline of the region in UV (closed: first point repeated last).
    beta_deg : float or None
        Spiral angle (spiral only).
    """

    mask: BoolArray
    pattern: str
    alpha_deg: float | None
    centre_uv: tuple[float, float] | None
    distances: dict
    area_frac: float
    polygon_uv: FloatArray
    beta_deg: float | None = None

    @property
    def strategy(self) -> str:
        """Track strategy of the region's pattern."""
        return REGION_STRATEGY[self.pattern]


# ----------------------------------------------------------------------------------------------
# segmentation
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Model:
    kind: str                              # one of moments.PATTERNS
    alpha: float = 0.0                     # shear, radians
    centre: tuple[float, float] = (0.0, 0.0)   # (x, y) cells
    beta: float = 0.0                      # spiral, radians
    support: float = 0.0                   # cells of matching windows (ranking)
    seed: np.ndarray | None = None         # shear: its matching windows (H, W) bool


def _model_field(m: _Model, shape: tuple[int, int]) -> np.ndarray:
    """Predicted doubled field ``(H, W)`` complex of a model."""
    h, w = shape
    if m.kind == "shear":
        return np.full(shape, np.exp(2j * m.alpha))
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    phi2 = np.exp(2j * np.arctan2(ys - m.centre[1], xs - m.centre[0]))
    if m.kind == "star":
        return phi2
    if m.kind == "curl":
        return -phi2
    return np.exp(2j * m.beta) * phi2


def _proposals(f: np.ndarray, valid: BoolArray, mp: np.ndarray, md: np.ndarray,
               side: int, zeta: float) -> list[_Model]:
    n_valid = int(valid.sum())
    out: list[_Model] = []
    # Shear: each connected set of matching windows, angle of its summed doubled field.
    k_sh = PATTERNS.index("shear")
    lab, n = ndimage.label(mp == k_sh)
    if n:
        flat = lab.ravel()
        sums = (np.bincount(flat, weights=f.real.ravel(), minlength=n + 1)
                + 1j * np.bincount(flat, weights=f.imag.ravel(), minlength=n + 1))[1:]
        sizes = np.bincount(flat, minlength=n + 1)[1:]
        for c, (s, size) in enumerate(zip(sums, sizes), start=1):
            if size >= MIN_PROPOSAL_FRAC * n_valid and abs(s) > 0:
                out.append(_Model("shear", alpha=0.5 * float(np.angle(s)), support=float(size),
                                  seed=lab == c))
    # Centred templates: the window whose centre moment T = Σ (z̄/z) f explains the largest
    # share of its coherence (|T|/N / ρ̂, the matched filter of moments.detect on the window),
    # where that is significant; then the next one a window away, up to MAX_CENTRED.
    s = sliding_moments(f, valid, side)
    nw = np.maximum(s["N"], 1.0)
    rho = np.sqrt(np.clip(np.where(s["Gc"] > 0, s["G"] / np.maximum(s["Gc"], 1.0), 1.0),
                          RHO_MIN ** 2, 1.0))
    z2 = np.abs(s["T"]) ** 2 / nw
    ok = (np.isfinite(md).all(-1) & (z2 >= NONE_Z2["centred"])
          & (s["N"] >= CENTRED_COVERAGE * side * side))
    expl = np.where(ok, np.abs(s["T"]) / nw / rho, -1.0)
    h, w = f.shape
    ys, xs = np.mgrid[0:h, 0:w]
    for _ in range(MAX_CENTRED):
        i, j = np.unravel_index(int(np.argmax(expl)), expl.shape)
        if expl[i, j] < CENTRED_EXPLAINED:
            break
        beta = 0.5 * float(np.angle(s["T"][i, j]))
        lo, hi = STAR_CURL_SPLIT_DEG
        b = abs(math.degrees(beta))
        kind = "star" if b < lo else "curl" if b > hi else "spiral"
        near = (xs - j) ** 2 + (ys - i) ** 2 <= side ** 2
        out.append(_Model(kind, centre=(float(j), float(i)), beta=beta,
                          support=float((near & valid).sum())))
        expl = np.where(near, -1.0, expl)
    # Merge near-duplicates (keep the best supported).
    out.sort(key=lambda m: -m.support)
    kept: list[_Model] = []
    for m in out:
        dup = False
        for iq, q in enumerate(kept):
            if m.kind == q.kind == "shear":
                da = abs(((math.degrees(m.alpha - q.alpha) + 90.0) % 180.0) - 90.0)
                dup = da < MERGE_ALPHA_DEG
                if dup:
                    kept[iq] = dataclasses.replace(q, seed=q.seed | m.seed)
            elif m.kind != "shear" and q.kind != "shear":
                dup = math.dist(m.centre, q.centre) < 0.5 * side
            if dup:
                break
        if not dup:
            kept.append(m)
    return kept


def _seeds(m: _Model, mp: np.ndarray, valid: BoolArray, side: int) -> BoolArray:
    """Cells a model grows from: its matching windows (shear), or a disk of a quarter window
    about its singularity (centred templates)."""

    if m.kind == "shear":
        return (m.seed if m.seed is not None else np.ones_like(valid)) & valid
    h, w = valid.shape
    ys, xs = np.mgrid[0:h, 0:w]
    disk = (xs - m.centre[0]) ** 2 + (ys - m.centre[1]) ** 2 <= (0.25 * side) ** 2
    return disk & valid


def _grow(R: np.ndarray, seeds: list[BoolArray], valid: BoolArray, *,
          step_cost: float = 0.01) -> np.ndarray:
    """Seeded region growing: every valid cell takes the model that reaches it at least cost.

    The cost of a path is the sum over its 4-neighbour steps of ``step_cost`` plus the mean
    residual of the two cells under that model, so a model spreads through cells it explains
    and is stopped where it does not (a curl's far field, locally parallel, is not reached
    across the band where the curl fits badly). Dijkstra on the grid graph, one per model.
    """
    h, w = valid.shape
    idx = -np.ones((h, w), np.int64)
    idx[valid] = np.arange(int(valid.sum()))
    a_list, b_list = [], []
    for da, db in ((0, 1), (1, 0)):
        A = idx[:h - da, :w - db]
        B = idx[da:, db:]
        ok = (A >= 0) & (B >= 0)
        a_list.append(A[ok])
        b_list.append(B[ok])
    a = np.concatenate(a_list)
    b = np.concatenate(b_list)
    n = int(valid.sum())
    dist = np.full((len(R), n), np.inf)
    for k, (r, seed) in enumerate(zip(R, seeds)):
        rv = np.clip(r[valid], 0.0, 2.0)
        wt = step_cost + 0.5 * (rv[a] + rv[b])
        g = sp.coo_matrix((wt, (a, b)), shape=(n, n)).tocsr()
        src = idx[seed & valid]
        if len(src):
            dist[k] = dijkstra(g, directed=False, indices=src, min_only=True)
    lab = -np.ones((h, w), np.int64)
    lab[valid] = np.argmin(dist, axis=0)
    return lab


def _box_mean(x: np.ndarray, wgt: np.ndarray, size: int) -> np.ndarray:
    num = ndimage.uniform_filter(x * wgt, size, mode="constant")
    den = ndimage.uniform_filter(wgt, size, mode="constant")
    return num / np.maximum(den, 1e-12)


def _fill_nearest(lab: np.ndarray, valid: BoolArray) -> np.ndarray:
    """Cells of ``valid`` with ``lab < 0`` take the label of the nearest labelled cell."""
    hole = lab < 0
    if not hole.any() or hole.all():
        return lab
    _, (ii, jj) = ndimage.distance_transform_edt(hole, return_indices=True)
    out = lab[ii, jj]
    return np.where(valid, out, -1)


def _clean(lab: np.ndarray, valid: BoolArray, n_models: int, min_cells: float,
           size: int) -> np.ndarray:
    """Mode filter, then components below ``min_cells`` refilled from the nearest kept one.

    Returns a component id per cell (0.., −1 outside), components numbered by size."""
    if n_models > 1:
        votes = np.stack([ndimage.uniform_filter((lab == k).astype(float), size, mode="nearest")
                          for k in range(n_models)])
        lab = np.where(valid, np.argmax(votes, axis=0), -1)
    comp = -np.ones(lab.shape, np.int64)
    for _ in range(3):
        comp[:] = -1
        nxt = 0
        for k in range(n_models):
            cl, n = ndimage.label(lab == k)
            if n == 0:
                continue
            sizes = np.bincount(cl.ravel(), minlength=n + 1)[1:]
            big = np.flatnonzero(sizes >= min_cells) + 1
            remap = -np.ones(n + 1, np.int64)
            remap[big] = nxt + np.arange(len(big))
            comp = np.where(cl > 0, remap[cl], comp)
            nxt += len(big)
        if nxt == 0:                         # nothing large enough: one region
            return np.where(valid, 0, -1)
        if not np.any(valid & (comp < 0)):
            break
        comp = _fill_nearest(np.where(valid, comp, -1), valid)
        # Components of one model that now touch are one region: relabel by model again.
        first = np.zeros(nxt, np.int64)
        kid = np.where(comp >= 0, comp, 0)
        np.maximum.at(first, kid[valid], lab[valid])
        lab = np.where(valid, first[kid], -1)
    sizes = np.bincount(comp[comp >= 0], minlength=comp.max() + 1)
    order = np.argsort(-sizes)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    rank = np.append(rank, -1)
    return np.where(comp >= 0, rank[np.where(comp >= 0, comp, len(order))], -1)


def _outline(mask: BoolArray, field) -> FloatArray:
    """Longest closed contour of a mask (cells), in UV."""
    z = np.pad(mask.astype(np.float64), 1)
    lines = contourpy.contour_generator(z=z).lines(0.5)
    if not lines:
        return np.zeros((0, 2))
    best = max(lines, key=len)
    xy = np.asarray(best, float) - 1.0         # undo the pad: (x = column, y = row)
    if len(xy) and not np.allclose(xy[0], xy[-1]):
        xy = np.vstack([xy, xy[:1]])
    return field.cell_to_uv(xy)


def segment(field, detection=None, *, min_area_frac: float = 0.15,
            window_frac: float = 1.0 / 3.0, zeta: float | None = None,
            smooth_frac: float | None = None) -> list["Region"]:
    """Split the field's domain into regions where one template fits.

    Parameters
    ----------
    field : field.OrientationField
        ``vx, vy, mask (H, W)``, ``weight (H, W)`` (coherence, optional), ``cell_to_uv``.
    detection : moments.Detection, optional
        The whole-field detection. When it has no per-window map at ``window_frac`` it is
        not needed; kept for the pipeline's call (its threshold is not reused).
    min_area_frac : float
        Smallest region as a share of the covered cells, in (0, 1].
    window_frac : float
        Window of the per-window classification, fraction of min(H, W).
    zeta : float, optional
        Template threshold (default ``moments.ZETA``).
    smooth_frac : float, optional
        Side of the residual-averaging box as a fraction of min(H, W) (default half the
        window).

    Returns
    -------
    list of Region
        Largest first; their masks partition the covered cells.
    """
    if not (0.0 < min_area_frac <= 1.0):
        raise ConfigError(f"min_area_frac: must be in (0, 1], got {min_area_frac!r}")
    zeta = ZETA if zeta is None else float(zeta)
    f, valid = doubled_field(field.vx, field.vy, field.mask)
    if not valid.any():
        raise FieldError("field: no non-zero vector inside the mask")
    n_valid = int(valid.sum())
    mp, md, side = detection_map(field.vx, field.vy, field.mask, window_frac=window_frac,
                                 zeta=zeta)
    models = _proposals(f, valid, mp, md, side, zeta)
    h, w = f.shape
    if len(models) <= 1:
        comp = np.where(valid, 0, -1)
    else:
        weight = getattr(field, "weight", None)
        wgt = valid * (np.clip(weight, 0.05, 1.0) if weight is not None else 1.0)
        size = int(round((smooth_frac if smooth_frac is not None else 0.5 * window_frac)
                         * min(h, w))) | 1
        size = max(size, 3)
        R = np.stack([_box_mean(1.0 - (f * np.conj(_model_field(m, (h, w)))).real, wgt, 5)
                      for m in models])
        # Seeds: where a model explains the averaged field clearly best, in the pieces that
        # touch its proposal's support; growth then settles the ambiguous cells only.
        Rb = np.stack([_box_mean(r, wgt, size) for r in R])
        seeds = []
        for k, m in enumerate(models):
            other = np.min(np.delete(Rb, k, axis=0), axis=0)
            clear = valid & (Rb[k] < other - SEED_MARGIN) & (Rb[k] < SEED_RESIDUAL)
            core = _seeds(m, mp, valid, side)
            cl, _ = ndimage.label(clear | core)
            hit = np.unique(cl[core & (cl > 0)])
            seeds.append(np.isin(cl, hit[hit > 0]) | core)
        lab = _grow(R, seeds, valid)
        comp = _clean(lab, valid, len(models), min_area_frac * n_valid, size)
    regions = [_region(field, comp == c, n_valid) for c in range(int(comp.max()) + 1)]
    return sorted(regions, key=lambda r: -r.area_frac)


def _region(field, mask: BoolArray, n_valid: int) -> Region:
    ys, xs = np.nonzero(mask)
    i0, i1, j0, j1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    crop = (slice(i0, i1), slice(j0, j1))
    m = mask[crop]
    det = detect(field.vx[crop], field.vy[crop], m)
    centre = None
    if det.centre_xy is not None:
        c = np.array([det.centre_xy[0] + j0, det.centre_xy[1] + i0])
        centre = tuple(float(x) for x in field.cell_to_uv(c))
    alpha = det.alpha_deg
    if det.pattern == "none":
        alpha = dominant_angle_deg(field, mask)
    return Region(mask=mask, pattern=det.pattern, alpha_deg=alpha, centre_uv=centre,
                  distances=dict(det.distances), area_frac=float(mask.sum()) / n_valid,
                  polygon_uv=_outline(mask, field), beta_deg=det.beta_deg)


def dominant_angle_deg(field, mask: BoolArray | None = None) -> float:
    """Dominant orientation of the field over ``mask`` (default: the field's own mask): the
    argument of the coherence-weighted mean doubled vector, halved; degrees from +u."""
    mask = field.mask if mask is None else mask
    z = (field.vx + 1j * field.vy) ** 2
    wt = getattr(field, "weight", None)
    s = np.sum(np.where(mask, z * (wt if wt is not None else 1.0), 0.0))
    return float(np.degrees(np.angle(s) / 2)) if abs(s) > 0 else 0.0


def face_labels(smap, field, regions: list[Region]) -> IntArray:
    """Region of every face: the region of its UV centroid's cell (nearest region off-mask)."""
    h, w = field.shape
    lab = -np.ones((h, w), np.int64)
    for k, r in enumerate(regions):
        lab[r.mask] = k
    lab = _fill_nearest(lab, np.ones((h, w), bool))
    c = smap.UV[smap.F].mean(axis=1)
    xy = np.rint(field.uv_to_cell(c)).astype(np.int64)
    j = np.clip(xy[:, 0], 0, w - 1)
    i = np.clip(xy[:, 1], 0, h - 1)
    return lab[i, j]
