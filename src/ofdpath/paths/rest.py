"""Rest passes: extra tracks through the surface samples a simulation left above h.

Where the tracks of a strategy leave ridges above the scallop height that a tighter spacing
everywhere does not remove (a flattening stretched far beyond its average, tracks bent round
a collision, points dropped where no axis was clear), the repair visits those samples
directly: the failing samples, thinned to one per cube of half the flat strip width, are put
in Hilbert order in the parameter plane and cut as short tracks (fed links across small
gaps, retracts across large ones). The ball then touches each such sample, and a strip of
half the strip width round it, so the ridge between two passes is cut down.
"""

from __future__ import annotations

import numpy as np

from ofdpath._types import FloatArray, IntArray
from ofdpath.geom import barycentric
from ofdpath.paths.baselines import hilbert_curve
from ofdpath.paths.toolpath import Toolpath
from ofdpath.field.ofd import flat_strip_width

#: Hilbert order of the parameter-plane grid that orders the rest points.
HILBERT_ORDER = 10
#: Gaps between rest points up to this many flat strip widths are crossed by a fed link
#: (lifted clear where it would dip, a retract where nothing clears it), longer ones by a
#: retract.
LINK_WIDTHS = 16.0


def hilbert_rank(uv: FloatArray, order: int = HILBERT_ORDER) -> IntArray:
    """Position of each point ``uv (k, 2)`` along a Hilbert curve over the points' bounding
    square (``2**order`` cells a side)."""
    uv = np.asarray(uv, float)
    lo = uv.min(axis=0)
    span = max(float(np.ptp(uv, axis=0).max()), 1e-12)
    n = 1 << order
    ij = np.clip(((uv - lo) / span * n).astype(np.int64), 0, n - 1)
    cells = hilbert_curve(order)
    d_of = np.empty(n * n, np.int64)
    d_of[cells[:, 0] * n + cells[:, 1]] = np.arange(n * n)
    return d_of[ij[:, 0] * n + ij[:, 1]]


def rest_points(analysis, verify, *, spacing_mm: float | None = None,
                target_ok: float | None = None):
    """The failing samples of ``verify``, thinned and ordered for a rest pass.

    With ``target_ok`` (a share of the reachable counted samples) only as many of the failing
    spots are visited as bring the program to it: the ordered points are cut into stretches
    (runs of points within 2.5 spacings of the next, at most :data:`STRETCH_POINTS` long),
    and the stretches with the most failing samples per point (counting the way there as
    :data:`STRETCH_LINK_POINTS` more) are taken first, until the samples they hold would lift
    the share within h to ``target_ok``. The simulation of the
    repaired program says whether it did.

    Returns ``(cc (k, 3), normal (k, 3), uv (k, 2), face (k,))`` in cut order, or None when
    every reachable counted sample is within h.
    """
    h = float(verify.scallop_mm)
    use = verify.reachable & verify.counted
    bad = use & ~(verify.residual <= h)
    if not bad.any():
        return None
    s = 0.5 * flat_strip_width(analysis.config.tool) if spacing_mm is None else float(spacing_mm)
    P = verify.points[bad]
    key = np.floor(P / s).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    held = np.bincount(inv.reshape(-1), minlength=len(first))  # failing samples per cube
    keep_order = np.argsort(first)
    P, held = P[first[keep_order]], held[keep_order]
    _, face, C = analysis.distance.closest(P)
    smap = analysis.smap
    bary = barycentric(C, smap.V[smap.F[face]])
    uv = smap.to_uv(face, bary)
    normal = smap.normals_at(face, bary)
    cc = smap.point_at(face, bary)
    ok = np.isfinite(uv).all(axis=1) & np.isfinite(normal).all(axis=1)
    cc, normal, uv, face, held = cc[ok], normal[ok], uv[ok], face[ok], held[ok]
    if not len(cc):
        return None
    order = np.argsort(hilbert_rank(uv), kind="stable")
    cc, normal, uv, face, held = cc[order], normal[order], uv[order], face[order], held[order]
    if target_ok is not None:
        need = (float(target_ok) - float(verify.scallop_ok_fraction)) * int(use.sum())
        take = enough_stretches(cc, held, 2.5 * s, need)
        if not take.any():
            return None
        cc, normal, uv, face = cc[take], normal[take], uv[take], face[take]
    return cc, normal, uv, face


#: Longest stretch of rest points (see :func:`rest_points`) chosen or left as one.
STRETCH_POINTS = 8
#: What reaching a stretch costs, in rest points (a link or a retract to it): stretches are
#: ranked by their failing samples per (points + this).
STRETCH_LINK_POINTS = 4


def enough_stretches(P: FloatArray, held: IntArray, reach: float, need: float) -> np.ndarray:
    """Mask of the ordered points ``P`` of the stretches that hold at least ``need`` failing
    samples (``held`` per point), the stretches with the most samples per point (and way
    there) first; all points when they hold fewer, none when nothing is needed."""
    n = len(P)
    if need <= 0 or n == 0:
        return np.zeros(n, bool)
    gap = np.linalg.norm(np.diff(P, axis=0), axis=1)
    run = np.concatenate([[0], np.cumsum(gap > reach)])
    # Position within the run, cut every STRETCH_POINTS.
    start = np.concatenate([[0], np.flatnonzero(np.diff(run)) + 1])
    pos = np.arange(n) - np.repeat(start, np.diff(np.concatenate([start, [n]])))
    part = np.concatenate([[0], np.cumsum((np.diff(run) != 0)
                                          | (pos[1:] % STRETCH_POINTS == 0))])
    mass = np.bincount(part, weights=held)
    size = np.bincount(part)
    rank = np.lexsort((-mass, -mass / (size + STRETCH_LINK_POINTS)))
    total = np.cumsum(mass[rank])
    take = rank[: int(np.searchsorted(total, need)) + 1]
    return np.isin(part, take)


def with_rest_pass(analysis, toolpath, verify, *, spacing_mm: float | None = None,
                   target_ok: float | None = None, retract_s: float | None = None):
    """``toolpath`` followed by a rest pass through the samples ``verify`` found above h
    (:func:`rest_points`, as many as ``target_ok`` needs), or None when there are none.

    Consecutive rest points closer than 2.5 spacings are cut in one track; gaps up to
    :data:`LINK_WIDTHS` flat strip widths are crossed by a fed link, longer ones by a retract,
    and so are gaps a fed link at F0 would take longer over than ``retract_s`` (the time of a
    retract of the program, say).
    """
    pts = rest_points(analysis, verify, spacing_mm=spacing_mm, target_ok=target_ok)
    if pts is None:
        return None
    cc, normal, uv, face = pts
    w = flat_strip_width(analysis.config.tool)
    s = 0.5 * w if spacing_mm is None else float(spacing_mm)
    fed_max = LINK_WIDTHS * w
    if retract_s is not None and retract_s > 0:
        fed_max = min(fed_max, max(2.5 * s, float(retract_s) * analysis.config.tool.feed_mm_s))
    gap = np.linalg.norm(np.diff(cc, axis=0), axis=1)
    link = np.full(len(cc), 2, np.int8)
    link[1:] = np.where(gap <= 2.5 * s, 0, np.where(gap <= fed_max, 1, 2))
    tp = toolpath
    track = int(tp.track.max()) + 1 + np.cumsum(link != 0) - 1
    def cat(a, b):
        return np.concatenate([np.asarray(a), np.asarray(b)])

    n_rest = len(cc)
    meta = dict(tp.meta)
    meta["rest_points"] = int(meta.get("rest_points", 0)) + n_rest
    return Toolpath(cc=cat(tp.cc, cc), normal=cat(tp.normal, normal), uv=cat(tp.uv, uv),
                    face=cat(tp.face, face).astype(np.int64),
                    width_mm=cat(tp.width_mm, np.full(n_rest, w)),
                    track=cat(tp.track, track).astype(np.int64),
                    link=cat(tp.link, link).astype(np.int8), strategy=tp.strategy,
                    n_tracks=int(tp.n_tracks + np.count_nonzero(link != 0)),
                    length_mm=float(tp.length_mm + gap[link[1:] == 0].sum()), meta=meta)
