"""Toolpath tracks from TFI grid lines, spaced by the strip width: the paper's §2.3.

A *track family* is a one-parameter set of curves in the UV plane, ``uv = fn(s, t)``: ``s`` picks
the track, ``t in [0, 1]`` runs along it (the grid lines of :mod:`ofdpath.paths.grid`, or any level
sets of a scalar function). The planner works on families only, so every strategy (and the
baselines built on top of this module) shares the same machinery:

1. :func:`predict_levels` — the strip width ``w`` (eq 2.1, with the normal curvature ACROSS the
   track) at a lattice of samples gives how many tracks per unit of ``s`` are needed; the levels
   are placed by integrating that density (vectorised, no loop per track).
2. :func:`refine_levels` — the paper's rule: between every pair of neighbouring 3D tracks whose
   distance reaches ``w`` a grid line is inserted by bisection (all pairs of a level in one batch),
   then tracks whose two neighbours are already close enough are dropped.
3. :func:`sample_tracks` / :func:`cut_pieces` — dense samples mapped through
   ``SurfaceMap.to_3d``, split where they leave the domain (holes, non-convex outlines), and
   thinned to CC points by the chordal tolerance and the maximum step.
4. :func:`order_pieces` — a greedy cut order (the nearest piece of a neighbouring track that a
   fed link reaches, else a retract), so holes are cut around cell by cell;
   :func:`link_pieces` — the pieces joined by short fed links along the surface (``link 1``,
   snapped onto the boundary where the straight UV link would leave it, :func:`link_paths`) or
   retract-rapid-plunge (``link 2``), packed into a :class:`Toolpath` by :func:`build_toolpath`.

Strategies: ``contour`` (closed rings, O-grid ``ξ`` lines), ``spiral`` (one continuous piece
between the same rings), ``radial`` (O-grid rays, inserted hierarchically) and ``zigzag``
(H-grid lines at the angle ``α``, boustrophedon).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.config import ToolConfig
from ofdpath.errors import ConfigError
from ofdpath.geom import unit

__all__ = [
    "Toolpath",
    "TrackFamily",
    "WidthModel",
    "TrackSamples",
    "Piece",
    "STRATEGIES",
    "plan_tracks",
    "family_from_grid",
    "sample_tracks",
    "track_widths",
    "predict_levels",
    "refine_levels",
    "pair_ratio",
    "cut_pieces",
    "trim_redundant",
    "apply_trim",
    "decimate",
    "link_pieces",
    "link_paths",
    "order_pieces",
    "domain_polygon",
    "build_toolpath",
    "level_tracks",
]

STRATEGIES = ("contour", "spiral", "radial", "zigzag")

# Share of the strip width the predicted spacing uses: the check then only inserts where the
# prediction was wrong, not where rounding put a pair a hair above w.
_SAFETY = 0.995

# Tracks a link may go to from the end of a piece: after trimming, the piece that continues
# the cut is often a few tracks away.
_NEIGHBOURS = (1, -1, 2, -2, 3, -3, 4, -4)


# ----------------------------------------------------------------------------------------------
# Toolpath
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Toolpath:
    """CC points in cut order.

    Attributes
    ----------
    cc : (N, 3) float, mm — cutter-contact points on the surface.
    normal : (N, 3) float — unit surface normal (interpolated vertex normals) toward the tool.
    uv : (N, 2) float — parameter-plane position.
    face : (N,) int64 — mesh face of each point.
    width_mm : (N,) float — local strip width (eq 2.1 across the track).
    track : (N,) int64 — track id, non-decreasing in cut order.
    link : (N,) int8 — how the tool arrives at point i: 0 cutting along the track, 1 short link fed
        along the surface, 2 retract + rapid + plunge; ``link[0] == 2``.
    strategy : name of the strategy.
    n_tracks : number of distinct track ids (a spiral is one track; ``meta["laps"]`` counts its
        laps).
    length_mm : cutting length (segments arriving with ``link == 0``), mm.
    """

    cc: FloatArray
    normal: FloatArray
    uv: FloatArray
    face: IntArray
    width_mm: FloatArray
    track: IntArray
    link: np.ndarray
    strategy: str
    n_tracks: int
    length_mm: float
    meta: dict = field(default_factory=dict, compare=False)

    @property
    def n_cc(self) -> int:
        """Number of CC points."""
        return len(self.cc)

    @property
    def link_length_mm(self) -> float:
        """Length of the fed links (``link == 1``), mm."""
        d = np.linalg.norm(np.diff(self.cc, axis=0), axis=1)
        return float(d[self.link[1:] == 1].sum())

    @property
    def n_retracts(self) -> int:
        """Retract-rapid-plunge moves after the first plunge."""
        return int(np.count_nonzero(self.link[1:] == 2))

    def piece_id(self) -> IntArray:
        """(N,) int: continuous cutting piece of every point (a new piece at every link != 0)."""
        return np.cumsum(self.link != 0) - 1

    def pieces(self) -> Iterator[slice]:
        """Slices of the maximal runs cut without any link (spiral: one piece)."""
        starts = np.flatnonzero(self.link != 0)
        ends = np.append(starts[1:], self.n_cc)
        for a, b in zip(starts, ends):
            yield slice(int(a), int(b))

    def segments_per_track(self) -> IntArray:
        """(n_tracks,) int: number of continuous pieces each track is cut in."""
        first = self.link != 0
        ids, inv = np.unique(self.track, return_inverse=True)
        return np.bincount(inv, weights=first, minlength=len(ids)).astype(np.int64)

    def summary(self) -> dict:
        return {"strategy": self.strategy, "n_cc": self.n_cc, "n_tracks": self.n_tracks,
                "length_mm": self.length_mm, "link_length_mm": self.link_length_mm,
                "retracts": self.n_retracts}


# ----------------------------------------------------------------------------------------------
# Families and widths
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


class WidthModel:
    """Strip width at points of the surface for a feed along ``tangent`` (eq 2.1).

    Parameters
    ----------
    tool : ToolConfig
    curv : Curvature or None
        Per-vertex curvature of ``F``'s mesh; None = flat everywhere (``w = sqrt(8 h r)``).
    F : (m, 3) int64, faces the curvature belongs to.
    width_fn : callable ``kappa (k,) -> w (k,)`` in mm; default :func:`ofdpath.field.ofd.strip_width`.
    min_factor, max_factor : the width is clipped to ``[min, max] * sqrt(8 h r)`` (guards
        ``r κ → 1`` where eq 2.1 grows without bound and very sharp convex edges).
    """

    def __init__(self, tool: ToolConfig, curv=None, F: IntArray | None = None, *,
                 width_fn: Callable[[FloatArray], FloatArray] | None = None,
                 min_factor: float = 0.1, max_factor: float = 3.0) -> None:
        self.tool = tool
        self.curv = curv
        self.F = F
        self.flat = float(np.sqrt(8.0 * tool.scallop_mm * tool.radius_mm))
        if width_fn is None:
            def width_fn(kappa):
                from ofdpath.field.ofd import strip_width
                return strip_width(kappa, tool=tool)
        self.width_fn = width_fn
        self.lo, self.hi = min_factor * self.flat, max_factor * self.flat

    def across(self, face: IntArray, bary: FloatArray, normal: FloatArray,
               tangent: FloatArray) -> FloatArray:
        """Widths ``(k,)`` mm at points ``(face, bary)`` for feeds along ``tangent (k, 3)``."""
        k = len(face)
        kappa = np.zeros(k)
        ok = face >= 0
        if self.curv is not None and ok.any():
            from ofdpath.surface.curvature import interpolate

            perp = np.cross(normal[ok], tangent[ok])
            kappa[ok] = interpolate(self.curv, self.F, face[ok], bary[ok], perp)
        return self.of_curvature(kappa)

    def of_curvature(self, kappa: FloatArray) -> FloatArray:
        """Widths ``(k,)`` mm for normal curvatures ``kappa (k,)`` across the feed (eq 2.1,
        the paper's sign), clipped like :meth:`across`."""
        kappa = np.asarray(kappa, dtype=float).ravel()
        w = np.asarray(self.width_fn(np.nan_to_num(kappa, nan=0.0)), dtype=float).reshape(len(kappa))
        # NaN: the ball does not fit (r κ >= 1); those samples are unreachable anyway.
        w = np.where(np.isfinite(w), w, self.hi)
        return np.clip(w, self.lo, self.hi)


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


def _map(smap, uv: FloatArray):
    shp = uv.shape[:-1]
    P, face, bary, inside = smap.to_3d(uv.reshape(-1, 2))
    return (P.reshape(shp + (3,)), face.reshape(shp), bary.reshape(shp + (3,)),
            inside.reshape(shp))


def _tangents(P: FloatArray, closed: bool) -> FloatArray:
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


def track_widths(smap, width: WidthModel, face, bary, normal, tangent) -> FloatArray:
    """Strip width at samples of any shape ``(...)`` (NaN outside)."""
    shp = face.shape
    f = face.reshape(-1)
    w = np.full(len(f), np.nan)
    ok = f >= 0
    ok &= np.isfinite(tangent.reshape(-1, 3)).all(1)
    if ok.any():
        w[ok] = width.across(f[ok], bary.reshape(-1, 3)[ok], normal.reshape(-1, 3)[ok],
                             tangent.reshape(-1, 3)[ok])
    return w.reshape(shp)


def sample_tracks(smap, family: TrackFamily, s: FloatArray, *, step_mm: float,
                  width: WidthModel | None = None, max_samples: int = 20000) -> TrackSamples:
    """Sample the tracks at levels ``s`` on a common ``t`` lattice fine enough for ``step_mm``.

    A first pass of 65 samples per track measures the 3D speed ``|dP/dt|``; the lattice is then
    refined so that no two neighbouring samples are farther apart than ``step_mm`` (mm).
    """
    s = np.asarray(s, dtype=np.float64).ravel()
    t0 = np.linspace(0.0, 1.0, 65)
    P0, _, _, _ = _map(smap, family.fn(s[:, None], t0[None, :]))
    seg = np.linalg.norm(np.diff(P0, axis=1), axis=2)
    # Inside runs only; 3x for the speed variation between the coarse samples.
    longest = np.nanmax(seg) if np.isfinite(seg).any() else 0.0
    m = int(np.clip(np.ceil(1.5 * longest * 64 / max(step_mm, 1e-9)) + 1, 65, max_samples))
    t = np.linspace(0.0, 1.0, m)
    uv = family.fn(s[:, None], t[None, :])
    P, face, bary, inside = _map(smap, uv)
    nrm = np.full_like(P, np.nan)
    if inside.any():
        nrm[inside] = smap.normals_at(face[inside], bary[inside])
    tan = _tangents(P, family.closed)
    w = (track_widths(smap, width, face, bary, nrm, tan) if width is not None
         else np.full(face.shape, np.nan))
    return TrackSamples(s=s, t=t, uv=uv, P=P, face=face, bary=bary, inside=inside,
                        normal=nrm, tangent=tan, width=w)


# ----------------------------------------------------------------------------------------------
# Spacing
# ----------------------------------------------------------------------------------------------

def predict_levels(smap, family: TrackFamily, width: WidthModel, *, n_s: int = 129,
                   n_t: int = 257, safety: float = _SAFETY, s_range=(0.0, 1.0)) -> FloatArray:
    """Track levels ``s`` from the strip-width density (no loop per track).

    At a lattice ``(n_s, n_t)`` the distance rate across the tracks ``|∂P/∂s ⊥ T|`` (mm per unit
    ``s``, the part of ``∂P/∂s`` orthogonal to the track tangent) is divided by the local width:
    ``q(s) = max_t rate / w`` is the number of tracks needed per unit ``s``. Levels are put at
    equal steps ``safety`` of ``N(s) = ∫ q ds``, centred so that the first and last track are at
    most half a step from the ends of ``s_range``.
    """
    s0, s1 = map(float, s_range)
    S = np.linspace(s0, s1, n_s)
    T = np.linspace(0.0, 1.0, n_t)
    uv = family.fn(S[:, None], T[None, :])
    P, face, bary, inside = _map(smap, uv)
    nrm = np.full_like(P, np.nan)
    if inside.any():
        nrm[inside] = smap.normals_at(face[inside], bary[inside])
    tan = _tangents(P, family.closed)
    w = track_widths(smap, width, face, bary, nrm, tan)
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
    from scipy.spatial import cKDTree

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
        return _sample_on(smap, family, new, A.t, width)

    return _refine_with(sampler, A, drop=drop, max_levels=max_levels)


def _merge(A: TrackSamples, B: TrackSamples) -> TrackSamples:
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


def _sample_on(smap, family, s, t, width):
    s = np.asarray(s, float).ravel()
    uv = family.fn(s[:, None], t[None, :])
    P, face, bary, inside = _map(smap, uv)
    nrm = np.full_like(P, np.nan)
    if inside.any():
        nrm[inside] = smap.normals_at(face[inside], bary[inside])
    tan = _tangents(P, family.closed)
    w = track_widths(smap, width, face, bary, nrm, tan)
    return TrackSamples(s=s, t=t, uv=uv, P=P, face=face, bary=bary, inside=inside,
                        normal=nrm, tangent=tan, width=w)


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
        A = _merge(A, sampler(new))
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
    from scipy.spatial import cKDTree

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

@dataclass
class Piece:
    """One continuous run of dense samples inside the domain, in cut direction.

    ``track``: index of its track in the family order; ``closed``: a whole closed loop.
    Arrays are dense samples ``(k, ...)`` (thinned by :func:`decimate`).
    """

    track: int
    t0: float
    uv: FloatArray
    P: FloatArray
    face: IntArray
    bary: FloatArray
    normal: FloatArray
    width: FloatArray
    tangent: FloatArray
    closed: bool = False

    def reversed(self) -> "Piece":
        return Piece(self.track, self.t0, self.uv[::-1], self.P[::-1], self.face[::-1],
                     self.bary[::-1], self.normal[::-1], self.width[::-1],
                     -self.tangent[::-1], self.closed)

    def take(self, keep: IntArray) -> "Piece":
        return Piece(self.track, self.t0, self.uv[keep], self.P[keep], self.face[keep],
                     self.bary[keep], self.normal[keep], self.width[keep], self.tangent[keep],
                     self.closed)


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


# ----------------------------------------------------------------------------------------------
# Linking
# ----------------------------------------------------------------------------------------------

def _thin(p: Piece, chord_tol_mm: float, max_step_mm: float) -> Piece:
    return p.take(decimate(p.P, chord_tol_mm=chord_tol_mm, max_step_mm=max_step_mm))


def _with_widths(smap, pieces: list[Piece], width: WidthModel) -> list[Piece]:
    """Fill every piece's ``width`` at its (thinned) points, one batch for all pieces."""
    if not pieces:
        return pieces
    cat = lambda name: np.concatenate([getattr(p, name) for p in pieces])  # noqa: E731
    w = track_widths(smap, width, cat("face"), cat("bary"), cat("normal"), cat("tangent"))
    w = np.where(np.isfinite(w), w, width.flat)
    cuts = np.cumsum([len(p.face) for p in pieces])[:-1]
    for p, wp in zip(pieces, np.split(w, cuts)):
        p.width = wp
    return pieces


def domain_polygon(smap):
    """The UV domain as a shapely polygon (outer loop minus the holes), or None if invalid."""
    import shapely
    from shapely.geometry import Polygon

    loops = [np.asarray(lp, float) for lp in smap.boundary_uv]
    if not loops or len(loops[0]) < 3:
        return None
    poly = Polygon(loops[0], [lp for lp in loops[1:] if len(lp) >= 3])
    if not poly.is_valid:
        return None
    shapely.prepare(poly)
    return poly


def link_paths(smap, a_uv: FloatArray, b_uv: FloatArray, n: IntArray):
    """Fed link paths on the surface from ``a_uv[i]`` to ``b_uv[i]`` with ``n[i]`` segments.

    The straight UV segment is sampled; samples that fall outside the domain (a jagged or
    concave outline, a hole) are moved to the nearest domain point, so the link hugs the
    boundary instead of leaving the surface.

    Returns
    -------
    owner : (k,) int — link of each interior sample; uv (k, 2), P (k, 3), face (k,),
    bary (k, 3), normal (k, 3) of the samples (end points excluded);
    length_mm : (len(a_uv),) 3D length of each link polyline (end points included).
    """
    a_uv = np.asarray(a_uv, float).reshape(-1, 2)
    b_uv = np.asarray(b_uv, float).reshape(-1, 2)
    n = np.maximum(np.asarray(n, np.int64).reshape(-1), 1)
    owner = np.repeat(np.arange(len(n)), n - 1)
    first = np.repeat(np.cumsum(n - 1) - (n - 1), n - 1)
    frac = (np.arange(owner.size) - first + 1) / np.repeat(n, n - 1)
    uv = a_uv[owner] + frac[:, None] * (b_uv[owner] - a_uv[owner])
    if len(uv):
        face, bary = smap.locate(uv)
        snap = face < 0
        if snap.any():
            uv[snap], face[snap], bary[snap] = smap.nearest_inside(uv[snap])
            # A chord between two snapped samples can cut a boundary corner: snap its
            # midpoint too, a few rounds of bisection.
            for _ in range(6):
                same = owner[1:] == owner[:-1]
                mid = 0.5 * (uv[1:] + uv[:-1])
                chk = np.flatnonzero(same & (snap[1:] | snap[:-1]))
                if not len(chk):
                    break
                f_m, _ = smap.locate(mid[chk])
                out_m = chk[f_m < 0]
                if not len(out_m):
                    break
                uv_m, f_mm, b_mm = smap.nearest_inside(mid[out_m])
                pos = out_m + 1
                uv = np.insert(uv, pos, uv_m, axis=0)
                face = np.insert(face, pos, f_mm)
                bary = np.insert(bary, pos, b_mm, axis=0)
                snap = np.insert(snap, pos, True)
                owner = np.insert(owner, pos, owner[out_m])
            first = np.searchsorted(owner, owner)
        P = smap.point_at(face, bary)
        nrm = smap.normals_at(face, bary)
    else:
        P, face, bary, nrm = (np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 3)),
                              np.zeros((0, 3)))
    # Polyline length per link: a -> samples -> b.
    Pa = smap.to_3d(a_uv)[0]
    Pb = smap.to_3d(b_uv)[0]
    length = np.zeros(len(n))
    if len(uv):
        prev = np.where((np.arange(len(owner)) == first)[:, None], Pa[owner],
                        np.roll(P, 1, axis=0))
        np.add.at(length, owner, np.linalg.norm(P - prev, axis=1))
        last = np.searchsorted(owner, np.arange(len(n)), side="right") - 1
        has = np.bincount(owner, minlength=len(n)) > 0
        length[has] += np.linalg.norm(Pb[has] - P[last[has]], axis=1)
    if len(uv):
        none = ~has
    else:
        none = np.ones(len(n), bool)
    length[none] = np.linalg.norm(Pb[none] - Pa[none], axis=1)
    return owner, uv, P, face, bary, nrm, length


def link_pieces(smap, pieces: list[Piece], *, width: WidthModel, link_max_mm: float,
                step_mm: float, sample_mm: float | None = None) -> dict[str, np.ndarray]:
    """Join pieces (already in cut order and direction) into flat arrays with link flags.

    Consecutive pieces whose ends are within ``link_max_mm`` (3D) and whose straight UV segment
    can be followed on the surface are joined by a fed link (``link 1``, see :func:`link_paths`:
    the straight UV segment sampled every ``sample_mm`` (default ``0.05 sqrt(8 h r)``), outside
    samples moved onto the boundary, kept about every ``step_mm``, all boundary-hugging samples
    kept); the tool retracts (``link 2``) where that path is longer than ``2 link_max_mm``.
    """
    if not pieces:
        raise ConfigError("tracks: no track meets the surface domain (check the grid centre)")
    n = len(pieces)
    ends = np.array([p.uv[-1] for p in pieces[:-1]]).reshape(-1, 2)
    starts = np.array([p.uv[0] for p in pieces[1:]]).reshape(-1, 2)
    e3 = np.array([p.P[-1] for p in pieces[:-1]]).reshape(-1, 3)
    s3 = np.array([p.P[0] for p in pieces[1:]]).reshape(-1, 3)
    gap = np.linalg.norm(s3 - e3, axis=1)
    near = gap <= link_max_mm
    # Links are sampled every sample_mm (boundary snapping), then thinned to about step_mm.
    fine_mm = sample_mm if sample_mm is not None else 0.05 * width.flat
    nseg = np.maximum(np.ceil(gap / max(fine_mm, 1e-9)).astype(np.int64), 8)
    link_pts: list[tuple] = [None] * (n - 1)
    cand = np.flatnonzero(near)
    if len(cand):
        owner, uvl, P, face, bary, nrm, length = link_paths(smap, ends[cand], starts[cand],
                                                            nseg[cand])
        ok = length <= 2.0 * link_max_mm
        off = np.searchsorted(owner, np.arange(len(cand) + 1))
        for c_i, c in enumerate(cand):
            if not ok[c_i]:
                near[c] = False
                continue
            sl = np.arange(off[c_i], off[c_i + 1])
            # Thin the fine samples to about one every step_mm (keep the boundary-hugging ones).
            if len(sl):
                ds = np.linalg.norm(np.diff(P[sl], axis=0), axis=1)
                cum = np.concatenate([[0.0], np.cumsum(ds)])
                keep = np.flatnonzero(np.diff(np.floor(cum / max(step_mm, 1e-9)),
                                              prepend=-1) > 0)
                # Off the straight segment = moved onto the boundary.
                e = starts[c] - ends[c]
                rel = uvl[sl] - ends[c]
                off_line = np.abs(rel[:, 0] * e[1] - rel[:, 1] * e[0]) > 1e-12 * (e @ e + 1e-300)
                snapped = np.flatnonzero(off_line)
                # ... and the samples next to them, so no kept chord cuts a boundary corner.
                near_snap = np.clip(np.concatenate([snapped - 1, snapped, snapped + 1]), 0,
                                    len(sl) - 1)
                sl = sl[np.union1d(keep, near_snap)]
            link_pts[c] = (uvl[sl], P[sl], face[sl], bary[sl], nrm[sl])
    parts = {k: [] for k in ("uv", "P", "face", "bary", "normal", "width", "track", "link")}
    for i, p in enumerate(pieces):
        if i > 0 and near[i - 1] and link_pts[i - 1] is not None and len(link_pts[i - 1][0]):
            uvl, Pl, fl, bl, nl = link_pts[i - 1]
            k = len(uvl)
            for key, arr in (("uv", uvl), ("P", Pl), ("face", fl), ("bary", bl), ("normal", nl)):
                parts[key].append(arr)
            parts["width"].append(np.full(k, p.width[0]))
            parts["track"].append(np.full(k, p.track))
            parts["link"].append(np.ones(k, np.int8))
        k = len(p.uv)
        for key, arr in (("uv", p.uv), ("P", p.P), ("face", p.face), ("bary", p.bary),
                         ("normal", p.normal), ("width", p.width)):
            parts[key].append(arr)
        parts["track"].append(np.full(k, p.track))
        lk = np.zeros(k, np.int8)
        lk[0] = 2 if i == 0 or not near[i - 1] else 1
        parts["link"].append(lk)
    return {k: np.concatenate(v) for k, v in parts.items()}


def build_toolpath(arrays: dict[str, np.ndarray], strategy: str, **meta) -> Toolpath:
    """Pack linked arrays into a :class:`Toolpath` (track ids renumbered 0.. in cut order)."""
    track = arrays["track"]
    change = np.concatenate([[True], track[1:] != track[:-1]])
    tid = np.cumsum(change) - 1
    link = arrays["link"].astype(np.int8)
    link[0] = 2
    cc = arrays["P"]
    seg = np.linalg.norm(np.diff(cc, axis=0), axis=1)
    length = float(seg[link[1:] == 0].sum())
    return Toolpath(cc=cc, normal=unit(arrays["normal"]), uv=arrays["uv"],
                    face=arrays["face"].astype(np.int64), width_mm=arrays["width"],
                    track=tid.astype(np.int64), link=link, strategy=strategy,
                    n_tracks=int(tid[-1] + 1) if len(tid) else 0, length_mm=length, meta=meta)


# ----------------------------------------------------------------------------------------------
# Strategies
# ----------------------------------------------------------------------------------------------

def _outer(smap) -> FloatArray:
    loops = smap.boundary_uv
    if not loops:
        raise ConfigError("tracks: the surface has no boundary loop to build a grid on")
    return np.asarray(loops[0], float)


def _default_centre(smap, outer: FloatArray) -> FloatArray:
    from ofdpath.paths.grid import polygon_centroid

    c = polygon_centroid(outer)
    _, face, _, inside = smap.to_3d(c[None])
    if inside[0]:
        return c
    # The centroid may fall into a hole or outside a non-convex outline: nearest vertex in UV.
    d = np.linalg.norm(smap.UV - c, axis=1)
    return smap.UV[int(np.argmin(d))].copy()


def _grid_centre(smap, outer: FloatArray, centre_uv) -> FloatArray:
    """The O-grid centre: ``centre_uv`` if it lies on the surface, else pulled inside."""
    if centre_uv is None:
        return _default_centre(smap, outer)
    c = np.asarray(centre_uv, dtype=np.float64).reshape(-1)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ConfigError(f"centre_uv: expected two finite numbers, got {centre_uv!r}")
    from matplotlib.path import Path as _MplPath

    if _MplPath(outer).contains_point(c):
        return c
    # A detected centre off the domain: the nearest domain point, nudged toward the centroid
    # so that the rings around it do not start on the outline.
    from ofdpath.paths.grid import polygon_centroid

    q = smap.nearest_inside(c[None])[0][0]
    return q + 0.05 * (polygon_centroid(outer) - q)


def _ordered(per_track: list[list[Piece]], *, boustrophedon: bool) -> list[Piece]:
    """Pieces track by track (every other track reversed when ``boustrophedon``)."""
    out: list[Piece] = []
    flip = False
    for pieces in per_track:
        if not pieces:
            continue
        seq = pieces[::-1] if flip else pieces
        out.extend(p.reversed() if flip else p for p in seq)
        if boustrophedon:
            flip = not flip
    return out


def _roll_closed(p: Piece, start: int) -> Piece:
    """A closed piece re-started at sample ``start`` (the duplicate end point moves along)."""
    k = len(p.uv) - 1                     # the last sample repeats the first
    idx = np.concatenate([np.arange(start, k), np.arange(0, start), [start]])
    return p.take(idx)


def order_pieces(per_track: list[list[Piece]], *, link_max_mm: float, domain=None, smap=None,
                 neighbours: tuple[int, ...] = (1, -1), cyclic: bool = False) -> list[Piece]:
    """Greedy cut order: from the end of a piece, go on with the nearest unvisited piece of a
    neighbouring track when a fed link can reach it, else retract to the first unvisited piece.

    Pieces of one track are cut in either direction; closed pieces (rings) start at their sample
    nearest to the tool. On a domain with holes this cuts one side of a hole track after track
    (a boustrophedon cell) before it retracts to the other side, instead of retracting on every
    track. The loop is per piece, never per CC point.
    """
    import shapely

    tracks = [list(t) for t in per_track]
    K = len(tracks)
    visited = [np.zeros(len(t), bool) for t in tracks]
    remaining = sum(len(t) for t in tracks)
    out: list[Piece] = []
    cur: Piece | None = None

    def inside(a, b) -> bool:
        if domain is not None and shapely.covers(domain, shapely.linestrings(np.stack([a, b]))):
            return True
        if smap is None:
            return domain is None
        *_, length = link_paths(smap, a[None], b[None], np.array([16]))
        return bool(length[0] <= 2.0 * link_max_mm)

    while remaining:
        best = None
        if cur is not None:
            E3, Euv = cur.P[-1], cur.uv[-1]
            for dk in neighbours:
                k = cur.track + dk
                if cyclic:
                    k %= K
                if not 0 <= k < K:
                    continue
                for j, p in enumerate(tracks[k]):
                    if visited[k][j]:
                        continue
                    if p.closed:
                        d = np.linalg.norm(p.P[:-1] - E3, axis=1)
                        i = int(np.argmin(d))
                        cand = (float(d[i]), k, j, "roll", i)
                    else:
                        d0 = float(np.linalg.norm(p.P[0] - E3))
                        d1 = float(np.linalg.norm(p.P[-1] - E3))
                        cand = (d0, k, j, "fwd", 0) if d0 <= d1 else (d1, k, j, "rev", 0)
                    if cand[0] <= link_max_mm and (best is None or cand[0] < best[0]):
                        q = _orient(p, cand[3], cand[4])
                        if inside(Euv, q.uv[0]):
                            best = cand
        if best is None:
            # Retract: the first unvisited piece in track order.
            k = next(k for k in range(K) if not visited[k].all())
            j = int(np.argmin(visited[k]))
            p = tracks[k][j]
            mode, i = "fwd", 0
            if cur is not None and not p.closed:
                if np.linalg.norm(p.P[-1] - cur.P[-1]) < np.linalg.norm(p.P[0] - cur.P[-1]):
                    mode = "rev"
            best = (0.0, k, j, mode, i)
        _, k, j, mode, i = best
        visited[k][j] = True
        remaining -= 1
        cur = _orient(tracks[k][j], mode, i)
        out.append(cur)
    return out


def _orient(p: Piece, mode: str, i: int) -> Piece:
    if mode == "rev":
        return p.reversed()
    if mode == "roll":
        return _roll_closed(p, i) if i else p
    return p


def plan_tracks(smap, *, strategy: str, tool: ToolConfig, curv=None,
                centre_uv=None, alpha_deg: float = 0.0, chord_tol_mm: float = 0.005,
                max_step_mm: float | None = None, spiral: bool = False,
                width_fn: Callable[[FloatArray], FloatArray] | None = None,
                link_max_mm: float | None = None, refine: bool = True,
                trim: bool = False) -> Toolpath:
    """Plan the tracks of one strategy on a surface map.

    Parameters
    ----------
    smap : flatten.SurfaceMap
        The UV <-> surface maps (its ``boundary_uv[0]`` is the outer outline; other loops are
        holes, which split the tracks).
    strategy : ``"contour"``, ``"spiral"``, ``"radial"`` or ``"zigzag"``.
    tool : ToolConfig — ball radius and scallop height for eq 2.1.
    curv : Curvature or None — per-vertex curvature of ``smap``'s mesh (None: flat widths).
    centre_uv : (2,) O-grid centre (contour, spiral, radial); default the UV centroid.
    alpha_deg : zigzag line direction in UV, degrees from +u.
    chord_tol_mm, max_step_mm : CC spacing along a track: chordal deviation and the longest
        step (default ``min(2, 2 sqrt(8 h r))`` mm).
    spiral : with ``strategy="contour"``, cut the rings as one spiral instead.
    width_fn : ``kappa -> w`` override of :func:`ofdpath.field.ofd.strip_width`.
    link_max_mm : longest fed link between pieces (default 2 strip widths, flat).
    refine : run the paper's bisection check after the predicted spacing.
    trim : EXPERIMENTAL, off by default: drop the stretches of contour/zigzag tracks that their
        neighbours already cover (:func:`trim_redundant`). It shortens an off-centre contour on
        the demo surface three-fold with full coverage, but leaves gaps on the crown 19.stl.

    Returns
    -------
    Toolpath
    """
    if strategy not in STRATEGIES:
        raise ConfigError(f"--strategy: expected one of {', '.join(STRATEGIES)}, got {strategy!r}")
    for name, v in (("--chord-tol", chord_tol_mm), ("--max-step", max_step_mm)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise ConfigError(f"{name}: must be a positive number of mm, got {v!r}")
    if not np.isfinite(alpha_deg):
        raise ConfigError(f"--angle: must be finite, got {alpha_deg!r}")
    from ofdpath.paths import grid as G

    width = WidthModel(tool, curv, smap.F, width_fn=width_fn)
    wflat = width.flat
    max_step = float(max_step_mm) if max_step_mm is not None else min(2.0, 2.0 * wflat)
    dense = min(max_step, wflat) / 4.0
    # The spacing check measures point-to-polyline distances, so it can sample coarser.
    coarse = min(max_step, wflat) / 2.0
    link_max = float(link_max_mm) if link_max_mm is not None else 2.0 * wflat
    outer = _outer(smap)
    domain = domain_polygon(smap)
    if strategy == "contour" and spiral:
        strategy = "spiral"

    if strategy == "zigzag":
        grid = G.h_grid(outer, alpha_deg)
        fam = family_from_grid(grid, along="xi", name="zigzag")
        A = level_tracks(smap, fam, width, step_mm=coarse, refine=refine)
        drop = trim_redundant(A) if trim else np.zeros_like(A.inside)
        A = apply_trim(sample_tracks(smap, fam, A.s, step_mm=dense), A, drop)
        per = cut_pieces(A, closed=False)
        order = order_pieces(per, link_max_mm=link_max, domain=domain, smap=smap,
                                     neighbours=_NEIGHBOURS if trim else (1, -1))
    else:
        c = _grid_centre(smap, outer, centre_uv)
        grid = G.o_grid(c, outer)
        if strategy in ("contour", "spiral"):
            fam = family_from_grid(grid, along="eta", reverse_s=True, name="contour")
            A = level_tracks(smap, fam, width, step_mm=coarse, refine=refine)
            if strategy == "contour":
                drop = trim_redundant(A) if trim else np.zeros_like(A.inside)
                A = apply_trim(sample_tracks(smap, fam, A.s, step_mm=dense), A, drop)
                per = cut_pieces(A, closed=True)
                order = order_pieces(per, link_max_mm=link_max, domain=domain, smap=smap,
                                     neighbours=_NEIGHBOURS if trim else (1, -1))
            else:
                S = _spiral_samples(smap, fam, A.s, width, step_mm=dense)
                per = cut_pieces(S, closed=False)
                order = _ordered(per, boustrophedon=False)
        else:  # radial
            fam = family_from_grid(grid, along="xi", name="radial")
            A = _radial_rays(smap, fam, width, step_mm=dense)
            per = cut_pieces(A, closed=False)
            order = order_pieces(per, link_max_mm=max(link_max, 8.0 * wflat), domain=domain,
                                 smap=smap, cyclic=True)
            link_max = max(link_max, 8.0 * wflat)
    order = _with_widths(smap, [_thin(p, chord_tol_mm, max_step) for p in order], width)
    arrays = link_pieces(smap, order, width=width, link_max_mm=link_max, step_mm=max_step)
    meta = {"levels": np.asarray(A.s), "grid": grid.kind}
    if strategy == "spiral":
        meta["laps"] = len(A.s) + 1
    return build_toolpath(arrays, strategy, **meta)


def _spiral_samples(smap, fam: TrackFamily, levels: FloatArray, width: WidthModel, *,
                    step_mm: float) -> TrackSamples:
    """One spiral through the ring levels, sampled as a single track.

    Lap ``j`` runs once around while the level goes linearly from ring ``j − 1`` to ring ``j``,
    so the gap between two laps at any angle is a blend of two ring gaps (each within ``w``).
    The first lap starts next to the boundary and the last one winds into the centre, so the
    spiral never touches itself.
    """
    L = np.asarray(levels, float)
    a = np.concatenate([[0.1 * L[0]], L])
    b = np.concatenate([L, [L[-1] + 0.9 * (1.0 - L[-1])]])
    ring = sample_tracks(smap, fam, L, step_mm=step_mm, width=None)
    t = ring.t
    S = a[:, None] + (b - a)[:, None] * t[None, :]
    uv = fam.fn(S, t[None, :])                                 # (laps, m, 2)
    # Chain the laps (drop each lap's duplicate last sample) into one track.
    uv1 = np.concatenate([uv[:, :-1].reshape(-1, 2), uv[-1:, -1]], 0)[None]
    P, face, bary, inside = _map(smap, uv1)
    nrm = np.full_like(P, np.nan)
    if inside.any():
        nrm[inside] = smap.normals_at(face[inside], bary[inside])
    tan = _tangents(P, False)
    tt = np.linspace(0.0, 1.0, uv1.shape[1])
    return TrackSamples(s=np.array([0.0]), t=tt, uv=uv1, P=P, face=face, bary=bary,
                        inside=inside, normal=nrm, tangent=tan, width=np.full(face.shape, np.nan))


def _radial_rays(smap, fam: TrackFamily, width: WidthModel, *, step_mm: float,
                 k0: int = 8, max_levels: int = 12) -> TrackSamples:
    """Rays of the O-grid inserted level by level where two neighbours are farther than ``w``.

    A ray inserted at level ``L`` starts (toward the centre) only where its two neighbours are
    more than ``w`` apart, so the rays do not crowd at the centre. Outside its span a ray is
    marked outside.
    """
    eta = np.arange(k0) / k0
    base = sample_tracks(smap, fam, eta, step_mm=step_mm, width=width)
    t = base.t
    A = base
    for _ in range(max_levels):
        K = len(A.s)
        j = (np.arange(K) + 1) % K
        d = np.linalg.norm(A.P[j] - A.P, axis=-1)             # partner distance at equal ξ
        both = A.inside & A.inside[j]
        wmin = np.fmin(A.width, A.width[j])
        over = both & (d > _SAFETY * wmin)
        need = over.any(axis=1)
        if not need.any():
            break
        gaps = np.flatnonzero(need)
        s_next = np.where(j == 0, A.s[0] + 1.0, A.s[j])
        new_s = 0.5 * (A.s[gaps] + s_next[gaps])
        first = np.argmax(over[gaps], axis=1)
        start = np.maximum(first - 1, 0)
        B = _sample_on(smap, fam, np.mod(new_s, 1.0), t, width)
        span = np.arange(len(t))[None, :] >= start[:, None]
        B.inside &= span
        for key in ("P", "bary", "normal", "tangent"):
            getattr(B, key)[~B.inside] = np.nan
        B.face[~B.inside] = -1
        B.width[~B.inside] = np.nan
        A = _merge(A, B)
    return A
