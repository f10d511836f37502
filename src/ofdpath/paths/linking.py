"""Cut order and links between the pieces of a track family.

:func:`order_pieces` — a greedy cut order (the nearest piece of a neighbouring track that a fed
link reaches, else a retract), so holes are cut around cell by cell; :func:`link_pieces` — the
pieces joined by short fed links along the surface (``link 1``, snapped onto the boundary where
the straight UV link would leave it, :func:`link_paths`) or retract-rapid-plunge (``link 2``),
as flat arrays for :func:`ofdpath.paths.toolpath.build_toolpath`.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon

from ofdpath._types import FloatArray, IntArray
from ofdpath.errors import ConfigError
from ofdpath.paths.toolpath import Piece
from ofdpath.paths.width import WidthModel

__all__ = ["domain_polygon", "link_paths", "link_pieces", "ordered_pieces", "order_pieces"]


def domain_polygon(smap):
    """The UV domain as a shapely polygon (outer loop minus the holes), or None if invalid."""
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


def ordered_pieces(per_track: list[list[Piece]], *, boustrophedon: bool) -> list[Piece]:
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
