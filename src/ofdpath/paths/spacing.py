"""Track families and their spacing by the strip width: the paper's §2.3.

A *track family* is a one-parameter set of curves in the UV plane, ``uv = fn(s, t)``: ``s`` picks
the track, ``t in [0, 1]`` runs along it (the grid lines of :mod:`ofdpath.paths.grid`, or any level
sets of a scalar function). Every strategy (and the baselines) shares this machinery:

1. :func:`predict_levels` — the strip width ``w`` (eq 2.1, with the normal curvature ACROSS the
   track) at a lattice of samples gives how many tracks per unit of ``s`` are needed; the levels
   are placed by integrating that density (vectorised, no loop per track).
2. :func:`refine_levels` — the paper's rule: between every pair of neighbouring 3D tracks whose
   distance reaches ``w`` a grid line is inserted by bisection (all pairs of a level in one batch),
   then tracks whose two neighbours are already close enough are dropped.
3. :func:`sample_tracks` / :func:`cut_pieces` — dense samples mapped through
   ``SurfaceMap.to_3d``, split where they leave the domain (holes, non-convex outlines), and
   thinned to CC points by the chordal tolerance and the maximum step (:func:`decimate`).
   :func:`trim_redundant` (experimental) drops stretches that the neighbours already cover.

The pieces are then ordered and linked by :mod:`ofdpath.paths.linking`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.errors import ConfigError
from ofdpath.geom import unit
from ofdpath.paths.toolpath import Piece
from ofdpath.paths.width import WidthModel, track_widths

__all__ = [
    "SAFETY",
    "TrackFamily",
    "TrackSamples",
    "family_from_grid",
    "map_uv",
    "unit_tangents",
    "sample_tracks",
    "sample_on_lattice",
    "predict_levels",
    "pair_ratio",
    "refine_levels",
    "merge_samples",
    "level_tracks",
    "trim_redundant",
    "apply_trim",
    "cut_pieces",
    "decimate",
]

# Share of the strip width the predicted spacing uses: the check then only inserts where the
# prediction was wrong, not where rounding put a pair a hair above w.
SAFETY = 0.995


# ----------------------------------------------------------------------------------------------
# Families
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TrackFamily:
    """A one-parameter set of UV curves ``uv = fn(s, t)``, ``s, t in [0, 1]``.

    ``fn`` takes broadcastable arrays ``s (...)`` and ``t (...)`` and returns ``(..., 2)``.
    ``closed``: every track is a closed loop (``fn(s, 0) == fn(s, 1)``).
    ``degenerate_end``: the track at ``s = 1`` collapses to a point (the O-grid centre), so the
    last track must lie within half a strip of it.
    """

    fn: Callable[[FloatArray, FloatArray], FloatArray] = field(repr=False)
    closed: bool = False
    name: str = "family"
    degenerate_end: bool = False


def family_from_grid(grid, *, along: str = "eta", reverse_s: bool = False,
                     name: str | None = None) -> TrackFamily:
    """Tracks as grid lines of a :class:`ofdpath.paths.grid.Grid`.

    ``along="eta"``: tracks are the lines ``ξ = s`` (O-grid rings), ``t = η``.
    ``along="xi"``: tracks are the lines ``η = s`` (O-grid rays, H-grid lines), ``t = ξ``.
    ``reverse_s``: ``s = 1 − ξ`` (or ``1 − η``), e.g. rings from the boundary inward.
    """
    g = grid.fn
    if along == "eta":
        def fn(s, t):
            s = np.asarray(s, float)
            return g(1.0 - s if reverse_s else s, t)
        closed = bool(grid.periodic_eta)
    elif along == "xi":
        def fn(s, t):
            s = np.asarray(s, float)
            return g(t, 1.0 - s if reverse_s else s)
        closed = False
    else:
        raise ConfigError(f"along: expected 'eta' or 'xi', got {along!r}")
    degenerate = grid.kind in ("o", "c") and along == "eta" and reverse_s
    return TrackFamily(fn=fn, closed=closed, name=name or f"{grid.kind}-{along}",
                       degenerate_end=degenerate)


# ----------------------------------------------------------------------------------------------
# Sampling
# ----------------------------------------------------------------------------------------------

@dataclass
class TrackSamples:
    """Tracks sampled on one common ``t`` lattice.

    Attributes
    ----------
    s : (K,) float — track levels.  t : (m,) float — the common samples along the tracks.
    uv : (K, m, 2), P : (K, m, 3) (NaN outside), face : (K, m) int (-1 outside),
    bary : (K, m, 3), inside : (K, m) bool, normal : (K, m, 3), tangent : (K, m, 3) unit 3D
    tangent along increasing ``t``, width : (K, m) mm (``nan`` outside).
    """

    s: FloatArray
    t: FloatArray
    uv: FloatArray
    P: FloatArray
    face: IntArray
    bary: FloatArray
    inside: BoolArray
    normal: FloatArray
    tangent: FloatArray
    width: FloatArray


def map_uv(smap, uv: FloatArray):
    shp = uv.shape[:-1]
    P, face, bary, inside = smap.to_3d(uv.reshape(-1, 2))
    return (P.reshape(shp + (3,)), face.reshape(shp), bary.reshape(shp + (3,)),
            inside.reshape(shp))


def unit_tangents(P: FloatArray, closed: bool) -> FloatArray:
    """Unit tangents along axis -2 of ``P (..., m, 3)`` (central differences, NaN-tolerant)."""
    if closed:
        d = np.roll(P, -1, axis=-2) - np.roll(P, 1, axis=-2)
        # Closed loops sampled with t = 0 and t = 1 both present: skip the duplicate.
        d[..., 0, :] = P[..., 1, :] - P[..., -2, :]
        d[..., -1, :] = d[..., 0, :]
    else:
        d = np.empty_like(P)
        d[..., 1:-1, :] = P[..., 2:, :] - P[..., :-2, :]
        d[..., 0, :] = P[..., 1, :] - P[..., 0, :]
        d[..., -1, :] = P[..., -1, :] - P[..., -2, :]
    # At the ends of inside runs one side is NaN: fall back to the one-sided difference.
    fwd = np.concatenate([P[..., 1:, :] - P[..., :-1, :], np.full_like(P[..., :1, :], np.nan)], -2)
    bwd = np.concatenate([np.full_like(P[..., :1, :], np.nan), P[..., 1:, :] - P[..., :-1, :]], -2)
    bad = ~np.isfinite(d).all(-1)
    d = np.where(bad[..., None], np.where(np.isfinite(fwd).all(-1, keepdims=True), fwd, bwd), d)
    return unit(d)


def sample_tracks(smap, family: TrackFamily, s: FloatArray, *, step_mm: float,
                  width: WidthModel | None = None, max_samples: int = 20000) -> TrackSamples:
    """Sample the tracks at levels ``s`` on a common ``t`` lattice fine enough for ``step_mm``.

    A first pass of 65 samples per track measures the 3D speed ``|dP/dt|``; the lattice is then
    refined so that no two neighbouring samples are farther apart than ``step_mm`` (mm).
    """
    s = np.asarray(s, dtype=np.float64).ravel()
    t0 = np.linspace(0.0, 1.0, 65)
    P0, _, _, _ = map_uv(smap, family.fn(s[:, None], t0[None, :]))
    seg = np.linalg.norm(np.diff(P0, axis=1), axis=2)
    # Inside runs only; 3x for the speed variation between the coarse samples.
    longest = np.nanmax(seg) if np.isfinite(seg).any() else 0.0
    m = int(np.clip(np.ceil(1.5 * longest * 64 / max(step_mm, 1e-9)) + 1, 65, max_samples))
    return sample_on_lattice(smap, family, s, np.linspace(0.0, 1.0, m), width)


def sample_on_lattice(smap, family: TrackFamily, s: FloatArray, t: FloatArray,
                      width: WidthModel | None) -> TrackSamples:
    """The tracks at levels ``s`` sampled at the parameters ``t`` (widths NaN without a
    width model)."""
    s = np.asarray(s, float).ravel()
    uv = family.fn(s[:, None], t[None, :])
    P, face, bary, inside = map_uv(smap, uv)
    nrm = np.full_like(P, np.nan)
    if inside.any():
        nrm[inside] = smap.normals_at(face[inside], bary[inside])
    tan = unit_tangents(P, family.closed)
    w = (track_widths(smap, width, face, bary, nrm, tan) if width is not None
         else np.full(face.shape, np.nan))
    return TrackSamples(s=s, t=t, uv=uv, P=P, face=face, bary=bary, inside=inside,
                        normal=nrm, tangent=tan, width=w)


# ----------------------------------------------------------------------------------------------
# Spacing
# ----------------------------------------------------------------------------------------------

def predict_levels(smap, family: TrackFamily, width: WidthModel, *, n_s: int = 129,
                   n_t: int = 257, safety: float = SAFETY, s_range=(0.0, 1.0)) -> FloatArray:
    """Track levels ``s`` from the strip-width density (no loop per track).

    At a lattice ``(n_s, n_t)`` the distance rate across the tracks ``|∂P/∂s ⊥ T|`` (mm per unit
    ``s``, the part of ``∂P/∂s`` orthogonal to the track tangent) is divided by the local width:
    ``q(s) = max_t rate / w`` is the number of tracks needed per unit ``s``. Levels are put at
    equal steps ``safety`` of ``N(s) = ∫ q ds``, centred so that the first and last track are at
    most half a step from the ends of ``s_range``.
    """
    s0, s1 = map(float, s_range)
    S = np.linspace(s0, s1, n_s)
    lat = sample_on_lattice(smap, family, S, np.linspace(0.0, 1.0, n_t), width)
    P, inside, tan, w = lat.P, lat.inside, lat.tangent, lat.width
    dS = S[1] - S[0]
    dPs = np.full_like(P, np.nan)
    dPs[1:-1] = (P[2:] - P[:-2]) / (2 * dS)
    fwd = (P[1:] - P[:-1]) / dS
    # One-sided differences where a neighbour row is outside (near the boundary, at the ends).
    dPs[:-1] = np.where(np.isfinite(dPs[:-1]).all(-1, keepdims=True), dPs[:-1], fwd)
    dPs[1:] = np.where(np.isfinite(dPs[1:]).all(-1, keepdims=True), dPs[1:], fwd)
    along = np.einsum("stc,stc->st", dPs, tan)
    perp = np.linalg.norm(dPs - along[..., None] * tan, axis=-1)
    ratio = perp / w
    ratio = np.where(np.isfinite(ratio), ratio, 0.0)
    q = ratio.max(axis=1)
    if family.closed is False and not inside.any():
        raise ConfigError("tracks: the grid does not meet the surface domain")
    # Rows with no inside sample need no track but the count must not be zero either.
    N = np.concatenate([[0.0], np.cumsum(0.5 * (q[1:] + q[:-1]) * dS)])
    total = float(N[-1])
    if total <= 0:
        return np.array([(s0 + s1) / 2])
    n = int(np.ceil(max(total - 1.0, 0.0) / safety)) + 1
    margin = 0.5 * (total - (n - 1) * safety)
    if family.degenerate_end:
        # The far end is a point: the last track within half a strip of it, then equal steps.
        n = int(np.ceil(max(total - 0.5, 0.0) / safety)) + 1
        margin = min(0.5, total)
        targets = np.minimum(margin + safety * np.arange(n), total - 0.45)
        targets = np.unique(np.maximum(targets, 0.0))
    else:
        targets = margin + safety * np.arange(n)
    return np.interp(targets, N, S)


def pair_ratio(A: TrackSamples, i: IntArray, j: IntArray) -> FloatArray:
    """Worst ``distance / w`` between tracks ``i[k]`` and ``j[k]`` of the same sampling.

    Both directions are measured (a Hausdorff distance weighted by the local width ``w`` of the
    measuring point), as point-to-polyline distances in 3D. Only points whose partner at the
    same ``t`` on the other track is inside count, so the ends of tracks cut by the boundary at
    different places are not gaps. Pairs that do not overlap give 0.

    All pairs are answered by one KD-tree: the samples of track ``k`` are lifted to the 4D
    points ``(x, y, z, k L)`` with ``L`` far larger than the part, so the nearest neighbour of
    ``(q, j L)`` is always a sample of track ``j``.
    """
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    out = np.zeros(len(i))
    if not len(i):
        return out
    K, m = A.inside.shape
    flat_ok = A.inside.reshape(-1)
    gidx = np.flatnonzero(flat_ok)
    if not len(gidx):
        return out
    P = A.P.reshape(-1, 3)
    ext = np.ptp(P[gidx], axis=0).max() if len(gidx) > 1 else 1.0
    L = 8.0 * (float(ext) + 1.0)
    tree = cKDTree(np.column_stack([P[gidx], (gidx // m) * L]))
    W = A.width.reshape(-1)
    for x, y in ((i, j), (j, i)):
        both = A.inside[x] & A.inside[y]                         # (pairs, m)
        pk, ti = np.nonzero(both)
        if not len(pk):
            continue
        gq = x[pk] * m + ti
        Q = P[gq]
        _, nn = tree.query(np.column_stack([Q, y[pk] * L]))
        g = gidx[nn]
        best = np.linalg.norm(Q - P[g], axis=1)
        row = g // m
        for off in (-1, 1):
            h = g + off
            ok = (h >= 0) & (h < K * m)
            h = np.clip(h, 0, K * m - 1)
            ok &= (h // m == row) & flat_ok[h]
            e = P[h] - P[g]
            e = np.where(ok[:, None], e, 0.0)
            L2 = np.einsum("ij,ij->i", e, e)
            u = np.clip(np.einsum("ij,ij->i", Q - P[g], e) / np.where(L2 > 0, L2, 1.0), 0, 1)
            d = np.linalg.norm(Q - (P[g] + u[:, None] * e), axis=1)
            best = np.where(ok, np.minimum(best, d), best)
        r = best / W[gq]
        r = np.where(np.isfinite(r), r, 0.0)
        np.maximum.at(out, pk, r)
    return out


def refine_levels(smap, family: TrackFamily, width: WidthModel, s: FloatArray, *,
                  step_mm: float, drop: bool = True, max_levels: int = 6) -> TrackSamples:
    """The paper's spacing rule on predicted levels ``s``; returns the final sampled tracks.

    Every neighbouring pair whose distance reaches ``w`` (:func:`pair_ratio` > 1) gets a grid
    line in the middle (bisection; all pairs of one level in a batch, then only the new pairs
    are checked again). Then a track whose two neighbours are within ``w`` of each other is
    dropped (non-adjacent ones in one batch, repeated). Work is linear in the number of tracks
    per level.
    """
    s = np.unique(np.asarray(s, float))
    A = sample_tracks(smap, family, s, step_mm=step_mm, width=width)

    def sampler(new):
        return sample_on_lattice(smap, family, new, A.t, width)

    return _refine_with(sampler, A, drop=drop, max_levels=max_levels)


def merge_samples(A: TrackSamples, B: TrackSamples) -> TrackSamples:
    """Union of two samplings (resampling the coarser one is avoided by padding ``t``)."""
    if len(A.t) != len(B.t):
        raise ValueError("tracks: samplings on different t lattices cannot be merged")
    order = np.argsort(np.concatenate([A.s, B.s]), kind="stable")
    cat = {k: np.concatenate([getattr(A, k), getattr(B, k)])[order]
           for k in ("s", "uv", "P", "face", "bary", "inside", "normal", "tangent", "width")}
    return TrackSamples(t=A.t, **cat)


def _subset(A: TrackSamples, mask: BoolArray) -> TrackSamples:
    kw = {k: getattr(A, k)[mask]
          for k in ("s", "uv", "P", "face", "bary", "inside", "normal", "tangent", "width")}
    return TrackSamples(t=A.t, **kw)


def level_tracks(smap, family: TrackFamily, width: WidthModel, *, step_mm: float,
                 n_s: int = 129, refine: bool = True) -> TrackSamples:
    """Levels of a family spaced by the strip width, sampled: :func:`predict_levels`, then
    :func:`refine_levels` (unless ``refine`` is False)."""
    s = predict_levels(smap, family, width, n_s=n_s)
    if not refine:
        return sample_tracks(smap, family, s, step_mm=step_mm, width=width)
    return refine_levels(smap, family, width, s, step_mm=step_mm)


def _refine_with(sampler, A: TrackSamples, *, drop: bool, max_levels: int = 6,
                 tol: float = 1e-6) -> TrackSamples:
    check = np.arange(len(A.s) - 1)
    for _ in range(max_levels):
        if not len(check):
            break
        r = pair_ratio(A, check, check + 1)
        bad = check[r > 1.0 + tol]
        if not len(bad):
            break
        new = 0.5 * (A.s[bad] + A.s[bad + 1])
        A = merge_samples(A, sampler(new))
        pos = np.searchsorted(A.s, new)
        check = np.unique(np.concatenate([pos - 1, pos]))
        check = check[(check >= 0) & (check < len(A.s) - 1)]
    if drop and len(A.s) > 2:
        for _ in range(8):
            k = np.arange(1, len(A.s) - 1)
            r = pair_ratio(A, k - 1, k + 1)
            # A pair that does not overlap (r == 0) says nothing: keep the middle track.
            cand = k[(r > 0) & (r <= 1.0)]
            if not len(cand):
                break
            run = np.concatenate([[False], np.diff(cand) == 1])
            starts = np.flatnonzero(~run)
            grp = np.cumsum(~run) - 1
            rank = np.arange(len(cand)) - starts[grp]
            mask = np.ones(len(A.s), bool)
            mask[cand[rank % 2 == 0]] = False
            A = _subset(A, mask)
    return A


def trim_redundant(A: TrackSamples, *, factor: float = 0.95, min_run_mm: float | None = None,
                   ) -> BoolArray:
    """Parts of tracks that their neighbours already cover: ``(K, m)`` bool, True = drop.

    Where tracks crowd (an off-centre O-grid, a stretched flattening) a whole track is rarely
    redundant, but stretches of it are. A sample is redundant when the nearest remaining samples
    on the lower and on the upper side are within ``factor * w`` of each other through it
    (``d_lower + d_upper``). To never drop two neighbours at the same place, the tracks are
    treated hierarchically: pass ``p`` trims tracks ``k ≡ 2^(p−1) (mod 2^p)`` against the
    remaining samples of the tracks between ``k − 2^(p−1)`` and ``k + 2^(p−1)`` (finer classes,
    already trimmed, and the two coarser tracks, still whole). The first and the last track
    are never trimmed. Runs shorter than ``min_run_mm`` (default 3 w) are kept.
    One KD-tree per pass (the 16 nearest remaining samples, sorted by side); no loop per
    sample. A side without a remaining sample among them counts as far (nothing is dropped).
    """
    K, m = A.inside.shape
    keep = A.inside.copy()
    drop = np.zeros_like(keep)
    if K < 3:
        return drop
    Pf = A.P.reshape(-1, 3)
    wmed = float(np.nanmedian(A.width)) if np.isfinite(A.width).any() else 1.0
    min_run = 3.0 * wmed if min_run_mm is None else float(min_run_mm)
    p = 1
    while 2 ** (p - 1) < K - 1:
        half = 2 ** (p - 1)
        ks = np.arange(half, K, 2 ** p)
        ks = ks[ks + half <= K - 1]
        p += 1
        if not len(ks):
            continue
        # Remaining samples of every other track (tracks of this class are >= 2 half apart).
        others = keep.copy()
        others[ks] = False
        g = np.flatnonzero(others.reshape(-1))
        if not len(g):
            break
        tree = cKDTree(Pf[g])
        rows, cols = np.nonzero(keep[ks])
        if not len(rows):
            continue
        kq = ks[rows]
        Q = A.P[kq, cols]
        bound = factor * float(np.nanmax(A.width[kq, cols]))
        d, nn = tree.query(Q, k=16, distance_upper_bound=bound)
        found = np.isfinite(d)
        tk = np.where(found, g[np.minimum(nn, len(g) - 1)] // m, -1)
        lower = found & (tk < kq[:, None]) & (tk >= (kq - half)[:, None])
        upper = found & (tk > kq[:, None]) & (tk <= (kq + half)[:, None])
        dl = np.where(lower, d, np.inf)
        du = np.where(upper, d, np.inf)
        il, iu = dl.argmin(axis=1), du.argmin(axis=1)
        r_ = np.arange(len(kq))
        okl, oku = np.isfinite(dl[r_, il]), np.isfinite(du[r_, iu])
        ql = Pf[g[np.minimum(nn[r_, il], len(g) - 1)]]
        qu = Pf[g[np.minimum(nn[r_, iu], len(g) - 1)]]
        # The gap left when this sample goes: the two remaining neighbours must be close to
        # each other (not only each to the sample: both could lie on one side of it).
        gap = np.where(okl & oku, np.linalg.norm(ql - qu, axis=1), np.inf)
        side = [np.where(okl, dl[r_, il], np.inf), np.where(oku, du[r_, iu], np.inf)]
        with np.errstate(invalid="ignore"):
            side[0] = np.maximum(side[0], gap - side[1])
        red = np.zeros((len(ks), m), bool)
        red[rows, cols] = side[0] + side[1] <= factor * A.width[kq, cols]
        for r, k in enumerate(ks):
            run = red[r]
            if not run.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate([[0], run.view(np.int8), [0]])))
            for a, b in zip(edges[::2], edges[1::2]):
                seg = A.P[k, a:b]
                length = float(np.nansum(np.linalg.norm(np.diff(seg, axis=0), axis=1)))
                if length < min_run:
                    run[a:b] = False
            drop[k] |= run
            keep[k] &= ~run
    return drop


def apply_trim(B: TrackSamples, A: TrackSamples, drop: BoolArray) -> TrackSamples:
    """Carry a trim mask of samples ``A`` over to a resampling ``B`` of the same levels."""
    if not drop.any():
        return B
    lut = {float(v): i for i, v in enumerate(A.s)}
    ins = B.inside.copy()
    for kb, sv in enumerate(B.s):
        ka = lut.get(float(sv))
        if ka is None or not drop[ka].any():
            continue
        # Nearest-sample transfer, so a dropped stretch keeps its ends.
        idx = np.clip(np.round(B.t * (len(A.t) - 1)).astype(np.int64), 0, len(A.t) - 1)
        ins[kb] &= ~drop[ka][idx]
    B.inside = ins
    return B


# ----------------------------------------------------------------------------------------------
# Pieces, CC points
# ----------------------------------------------------------------------------------------------

def cut_pieces(A: TrackSamples, closed: bool) -> list[list[Piece]]:
    """Split every sampled track into its inside runs (holes and outlines cut them).

    Returns one list of pieces per track, in increasing ``t``. A closed track that is inside all
    the way round is one closed piece; a closed track cut somewhere is rotated so that its first
    piece starts after a cut (the run through ``t = 0`` is not split in two).
    """
    out: list[list[Piece]] = []
    K, m = A.inside.shape
    for k in range(K):
        ins = A.inside[k]
        w = A.width[k]
        idx = np.arange(m)
        if closed and ins.all():
            sl = [idx]
            is_closed = True
        else:
            is_closed = False
            if closed and ins[0] and ins[-1] and not ins.all():
                # Rotate so the run through t = 0 stays in one piece (drop the duplicate end).
                first_out = int(np.argmin(ins))
                idx = np.concatenate([np.arange(first_out, m - 1), np.arange(0, first_out)])
            v = ins[idx]
            edges = np.flatnonzero(np.diff(np.concatenate([[0], v.view(np.int8), [0]])))
            sl = [idx[a:b] for a, b in zip(edges[::2], edges[1::2]) if b - a >= 2]
        pieces = [Piece(k, float(A.t[q[0]]), A.uv[k, q], A.P[k, q], A.face[k, q], A.bary[k, q],
                        A.normal[k, q], w[q], A.tangent[k, q], is_closed) for q in sl]
        out.append(pieces)
    return out


def decimate(P: FloatArray, *, chord_tol_mm: float, max_step_mm: float) -> IntArray:
    """Indices of the dense polyline ``P (k, 3)`` kept as CC points.

    The local curvature of the polyline (turning angle over the sample spacing) gives the
    longest step with chordal deviation ``chord_tol_mm``: ``l = sqrt(8 δ / κ)``, capped by
    ``max_step_mm``; points are taken where the running sum of ``spacing / l`` passes an
    integer. The first and last samples are always kept.
    """
    k = len(P)
    if k <= 2:
        return np.arange(k)
    e = np.diff(P, axis=0)
    L = np.linalg.norm(e, axis=1)
    u = e / np.where(L > 0, L, 1.0)[:, None]
    cosang = np.clip(np.einsum("ij,ij->i", u[1:], u[:-1]), -1.0, 1.0)
    kappa = np.zeros(k)
    kappa[1:-1] = np.arccos(cosang) / np.maximum(0.5 * (L[1:] + L[:-1]), 1e-12)
    # A kink is felt by the segments on both sides of it.
    kap_seg = np.maximum(kappa[1:], kappa[:-1])
    with np.errstate(divide="ignore"):
        lmax = np.where(kap_seg > 0, np.sqrt(8.0 * chord_tol_mm / kap_seg), np.inf)
    lmax = np.minimum(lmax, max_step_mm)
    budget = np.concatenate([[0.0], np.cumsum(L / lmax)])
    # A new point every time the budget passes an integer: keep the sample before the step.
    cell = np.floor(budget + 1e-12).astype(np.int64)
    take = np.flatnonzero(np.diff(cell) > 0)        # segment i crosses: keep sample i (and i+1)
    keep = np.zeros(k, bool)
    keep[[0, k - 1]] = True
    keep[take] = True
    keep[np.minimum(take + 1, k - 1)] = True
    return np.flatnonzero(keep)
