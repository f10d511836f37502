r"""Region decomposition of an orientation field with several patterns (beyond the paper).

A surface whose feed directions hold several patterns (a trough beside a dome: shear beside
curl) is machined region by region, each with its own strategy. :func:`segment` splits the
field grid into regions and :func:`plan_regions` plans and joins their tracks.

Segmentation by model fitting
-----------------------------
1. *Proposals.* The per-window classification of :func:`ofdpath.field.moments.detection_map` with a
   smaller window (``window_frac``, default 1/3) gives candidate templates: every connected
   set of windows that match shear within ζ proposes a shear of angle ``arg(Σ f)/2`` over the set;
   every centred template (curl, star, spiral) whose best window lies within ``PROPOSE_ZETA``
   proposes its singularity, placed at the peak of the centre moment ``|κ|`` (as
   :func:`ofdpath.field.moments.detect`) among the windows nearest that template. Near-duplicates
   are merged (shear angles within ``MERGE_ALPHA_DEG``, centres within half a window).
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

Planning
--------
Each region's faces are those whose UV centroid falls in it, grown by a band of half a strip
(plus one face) into the neighbours so that the tracks of neighbouring regions overlap and
leave no gap at the border. The sub-mesh keeps the full mesh's UV (neighbours meet), is
planned with :func:`ofdpath.paths.tracks.plan_tracks`, and the toolpaths are joined nearest region
next with a retract between regions.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.errors import ConfigError, FieldError

__all__ = ["Region", "segment", "plan_regions", "submesh_map", "REGION_STRATEGY"]

#: Region pattern -> strategy; ``none`` is a zigzag at the region's dominant angle.
REGION_STRATEGY = {"curl": "contour", "spiral": "spiral", "star": "radial", "shear": "zigzag",
                   "none": "zigzag"}
#: A centred template is proposed when its best window is within this distance.
PROPOSE_ZETA = 0.5
#: Shear proposals closer than this in angle are one model.
MERGE_ALPHA_DEG = 12.0
#: A shear proposal needs at least this share of the domain in matching windows.
MIN_PROPOSAL_FRAC = 0.02
#: ... and a centred template this share in windows nearest to it (a discontinuity at the
#: domain edge can look like a singularity to a few windows).
MIN_CENTRED_FRAC = 0.01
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
    from scipy import ndimage

    from ofdpath.field.moments import PATTERNS, sliding_moments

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
    # Centred templates: the singularity at the peak of |κ| among the windows nearest it.
    s = sliding_moments(f, valid, side)
    kap = np.abs(s["T"]) / np.maximum(s["N"], 1.0)
    ok = np.isfinite(md).all(-1)
    if ok.any():
        nearest = np.argmin(np.where(ok[..., None], md, np.inf), axis=-1)
        for k, kind in enumerate(PATTERNS[:3]):
            dk = np.where(ok, md[..., k], np.inf)
            if not np.isfinite(dk).any() or dk.min() > PROPOSE_ZETA:
                continue
            near = ok & (nearest == k) & (dk <= PROPOSE_ZETA)
            if near.sum() < MIN_CENTRED_FRAC * n_valid:
                continue
            i, j = np.unravel_index(np.argmax(np.where(near, kap, -1.0)), kap.shape)
            beta = 0.0
            if kind == "spiral":
                beta = 0.5 * float(np.angle(s["S02"][i, j]))
            out.append(_Model(kind, centre=(float(j), float(i)), beta=beta,
                              support=float(near.sum())))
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
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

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
    from scipy import ndimage

    num = ndimage.uniform_filter(x * wgt, size, mode="constant")
    den = ndimage.uniform_filter(wgt, size, mode="constant")
    return num / np.maximum(den, 1e-12)


def _fill_nearest(lab: np.ndarray, valid: BoolArray) -> np.ndarray:
    """Cells of ``valid`` with ``lab < 0`` take the label of the nearest labelled cell."""
    from scipy import ndimage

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
    from scipy import ndimage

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
    import contourpy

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
    from ofdpath.field.moments import ZETA, detection_map, doubled_field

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
    from scipy import ndimage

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
    from ofdpath.field.moments import detect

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
        alpha = _masked_angle_deg(field, mask)
    return Region(mask=mask, pattern=det.pattern, alpha_deg=alpha, centre_uv=centre,
                  distances=dict(det.distances), area_frac=float(mask.sum()) / n_valid,
                  polygon_uv=_outline(mask, field), beta_deg=det.beta_deg)


def _masked_angle_deg(field, mask: BoolArray) -> float:
    """Dominant orientation of the field over ``mask`` (weighted mean doubled vector)."""
    z = (field.vx + 1j * field.vy) ** 2
    wt = getattr(field, "weight", None)
    s = np.sum(np.where(mask, z * (wt if wt is not None else 1.0), 0.0))
    return float(np.degrees(np.angle(s) / 2)) if abs(s) > 0 else 0.0


# ----------------------------------------------------------------------------------------------
# planning
# ----------------------------------------------------------------------------------------------

def _face_labels(smap, field, regions: list[Region]) -> IntArray:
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


def _edge_components(F: IntArray) -> IntArray:
    """Component id of every face, faces joined through shared edges."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    m = len(F)
    a = F.ravel()
    b = np.roll(F, -1, axis=1).ravel()
    key = np.minimum(a, b) * (int(F.max()) + 1) + np.maximum(a, b)
    face = np.repeat(np.arange(m), 3)
    order = np.argsort(key, kind="stable")
    ks, fs = key[order], face[order]
    same = ks[1:] == ks[:-1]
    g = sp.coo_matrix((np.ones(int(same.sum())), (fs[:-1][same], fs[1:][same])), shape=(m, m))
    return connected_components(g, directed=False)[1]


def _tidy_faces(F: IntArray, sel: BoolArray) -> BoolArray:
    """A face set whose boundary is a set of simple loops: the largest edge-connected piece,
    with the faces around pinch vertices (two boundary paths through one vertex) added."""
    from ofdpath.geom import boundary_edges

    n = int(F.max()) + 1
    for _ in range(8):
        idx = np.flatnonzero(sel)
        comp = _edge_components(F[idx])
        big = np.argmax(np.bincount(comp))
        sel = np.zeros(len(F), bool)
        sel[idx[comp == big]] = True
        a, _, _ = boundary_edges(F[sel], n)
        out_deg = np.bincount(a, minlength=n)
        pinch = out_deg > 1
        if not pinch.any():
            return sel
        sel |= pinch[F].any(axis=1)
    return sel


def submesh_map(smap, faces: IntArray):
    """SurfaceMap of the sub-mesh ``smap.F[faces]``, vertices re-indexed, same UV and normals.

    Returns
    -------
    sub : flatten.SurfaceMap
    used : (k,) int64 — full-mesh vertex of each sub-mesh vertex.
    """
    from ofdpath.surface.locate import SurfaceMap

    F = smap.F[faces]
    used, inv = np.unique(F, return_inverse=True)
    Fs = inv.reshape(F.shape).astype(np.int64)
    sub = SurfaceMap(smap.V[used], Fs, smap.UV[used], smap.N[used])
    return sub, used


def _sub_curvature(curv, used: IntArray):
    if curv is None:
        return None
    vals = {f.name: getattr(curv, f.name) for f in dataclasses.fields(curv)}
    return type(curv)(**{k: (v[used] if isinstance(v, np.ndarray) and len(v) == len(curv.k1)
                             else v) for k, v in vals.items()})


def _reverse(tp) -> dict:
    """Arrays of a toolpath cut backwards (links moved to the arrival side)."""
    n = tp.n_cc
    link = np.empty(n, np.int8)
    link[0] = 2
    link[1:] = tp.link[::-1][:-1]
    return {"cc": tp.cc[::-1], "normal": tp.normal[::-1], "uv": tp.uv[::-1],
            "face": tp.face[::-1], "width_mm": tp.width_mm[::-1],
            "track": tp.track.max() - tp.track[::-1], "link": link}


def _arrays(tp) -> dict:
    return {"cc": tp.cc, "normal": tp.normal, "uv": tp.uv, "face": tp.face,
            "width_mm": tp.width_mm, "track": tp.track, "link": tp.link.copy()}


def plan_regions(result, regions: list[Region], *, width_fn=None, band_mm: float | None = None):
    """One toolpath through every region, each with its own strategy.

    Parameters
    ----------
    result : pipeline.Plan
        After ``pipeline.analyse``: ``smap``, ``field``, ``curvature``, ``config``.
    regions : list of Region
        From :func:`segment` on ``result.field``.
    width_fn : callable ``kappa -> w`` mm, optional
        Strip-width override passed to :func:`ofdpath.paths.tracks.plan_tracks`.
    band_mm : float, optional
        How far each region's faces reach into its neighbours (default half the flat strip
        width plus the longest mesh edge), mm.

    Returns
    -------
    tracks.Toolpath
        Strategy ``"regions"``; faces index the full mesh; a retract (link 2) starts every
        region; track ids non-decreasing. ``meta["regions"]``: per region the pattern,
        strategy, angle, faces, CC points and tracks, in cut order.
    """
    from scipy.spatial import cKDTree

    from ofdpath.paths.tracks import Toolpath, WidthModel, plan_tracks

    if not regions:
        raise ConfigError("regions: no region to plan")
    smap, config = result.smap, result.config
    tool = config.tool
    F, V = smap.F, smap.V
    flat = WidthModel(tool).flat
    if band_mm is None:
        e = np.linalg.norm(V[F] - V[np.roll(F, -1, axis=1)], axis=2)
        band_mm = 0.5 * flat + float(e.max())
    lab = _face_labels(smap, result.field, regions)
    cen = V[F].mean(axis=1)
    parts, info = [], []
    for k, reg in enumerate(regions):
        own = lab == k
        if not own.any():
            continue
        d, _ = cKDTree(cen[own]).query(cen, distance_upper_bound=band_mm)
        sel = _tidy_faces(F, own | np.isfinite(d))
        faces = np.flatnonzero(sel)
        sub, used = submesh_map(smap, faces)
        strategy = reg.strategy
        alpha = float(reg.alpha_deg) if reg.alpha_deg is not None else 0.0
        tp = plan_tracks(sub, strategy=strategy, tool=tool,
                         curv=_sub_curvature(result.curvature, used),
                         centre_uv=reg.centre_uv, alpha_deg=alpha,
                         chord_tol_mm=config.chord_tol_mm, max_step_mm=config.max_step_mm,
                         width_fn=width_fn)
        a = _arrays(tp)
        a["face"] = faces[tp.face]
        parts.append(a)
        info.append({"pattern": reg.pattern, "strategy": strategy,
                     "alpha_deg": reg.alpha_deg if strategy == "zigzag" else None,
                     "centre_uv": reg.centre_uv, "faces": int(own.sum()),
                     "faces_planned": int(len(faces)), "area_frac": reg.area_frac,
                     "cc_points": int(tp.n_cc), "tracks": int(tp.n_tracks)})
    # Nearest region next: from the end of the path so far to the nearer end of a region.
    order, seq = [0], [parts[0]]
    left = list(range(1, len(parts)))
    while left:
        end = seq[-1]["cc"][-1]
        d0 = [np.linalg.norm(parts[i]["cc"][0] - end) for i in left]
        d1 = [np.linalg.norm(parts[i]["cc"][-1] - end) for i in left]
        j = int(np.argmin(np.minimum(d0, d1)))
        i = left.pop(j)
        p = parts[i]
        if d1[j] < d0[j]:
            p = _reverse(Toolpath(**p, strategy="", n_tracks=0, length_mm=0.0))
        order.append(i)
        seq.append(p)
    off = 0
    for p in seq:
        p["link"] = np.asarray(p["link"], np.int8).copy()
        p["link"][0] = 2
        p["track"] = p["track"] - p["track"].min() + off
        off = int(p["track"].max()) + 1
    cat = {k: np.concatenate([p[k] for p in seq]) for k in seq[0]}
    tid = np.cumsum(np.concatenate([[True], cat["track"][1:] != cat["track"][:-1]])) - 1
    seg = np.linalg.norm(np.diff(cat["cc"], axis=0), axis=1)
    return Toolpath(cc=cat["cc"], normal=cat["normal"], uv=cat["uv"],
                    face=cat["face"].astype(np.int64), width_mm=cat["width_mm"],
                    track=tid.astype(np.int64), link=cat["link"].astype(np.int8),
                    strategy="regions", n_tracks=int(tid[-1] + 1),
                    length_mm=float(seg[cat["link"][1:] == 0].sum()),
                    meta={"regions": [info[i] for i in order], "band_mm": float(band_mm)})
