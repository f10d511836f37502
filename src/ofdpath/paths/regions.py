"""Tracks of a surface whose orientation field holds several patterns: each region (from
:func:`ofdpath.field.regions.segment`) planned with its own strategy, and the pieces joined.

Each region's faces are those whose UV centroid falls in it, grown by a band of half a strip
(plus one face) into the neighbours so that the tracks of neighbouring regions overlap and
leave no gap at the border. The sub-mesh keeps the full mesh's UV (neighbours meet), is
planned with :func:`ofdpath.paths.strategies.plan_tracks`, and the toolpaths are joined nearest region
next with a retract between regions.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ofdpath._types import BoolArray, IntArray
from ofdpath.errors import ConfigError
from ofdpath.field.regions import Region, face_labels
from ofdpath.paths.strategies import plan_tracks
from ofdpath.paths.toolpath import Toolpath
from ofdpath.paths.width import WidthModel
from ofdpath.geom import boundary_edges
from ofdpath.surface.locate import SurfaceMap

__all__ = ["plan_regions", "submesh_map"]


# ----------------------------------------------------------------------------------------------
# planning
# ----------------------------------------------------------------------------------------------

def _edge_components(F: IntArray) -> IntArray:
    """Component id of every face, faces joined through shared edges."""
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
    sub : surface.locate.SurfaceMap
    used : (k,) int64 — full-mesh vertex of each sub-mesh vertex.
    """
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


def plan_regions(analysis, regions: list[Region], *, width_fn=None, band_mm: float | None = None):
    """One toolpath through every region, each with its own strategy.

    Parameters
    ----------
    analysis : ofdpath.plan.products.Analysis
        Its ``smap``, ``field``, ``curvature`` and ``config`` are used.
    regions : list of Region
        From :func:`ofdpath.field.regions.segment` on ``analysis.field``.
    width_fn : callable ``kappa -> w`` mm, optional
        Strip-width override passed to :func:`ofdpath.paths.strategies.plan_tracks`.
    band_mm : float, optional
        How far each region's faces reach into its neighbours (default half the flat strip
        width plus the longest mesh edge), mm.

    Returns
    -------
    paths.toolpath.Toolpath
        Strategy ``"regions"``; faces index the full mesh; a retract (link 2) starts every
        region; track ids non-decreasing. ``meta["regions"]``: per region the pattern,
        strategy, angle, faces, CC points and tracks, in cut order.
    """
    if not regions:
        raise ConfigError("regions: no region to plan")
    smap, config = analysis.smap, analysis.config
    tool = config.tool
    F, V = smap.F, smap.V
    flat = WidthModel(tool).flat
    if band_mm is None:
        e = np.linalg.norm(V[F] - V[np.roll(F, -1, axis=1)], axis=2)
        band_mm = 0.5 * flat + float(e.max())
    lab = face_labels(smap, analysis.field, regions)
    cen = V[F].mean(axis=1)
    parts, info = [], []
    for k, reg in enumerate(regions):
        own = lab == k
        if not own.any():
            continue
        # The other regions' faces within the band (the region's own are in it already).
        near = own.copy()
        d, _ = cKDTree(cen[own]).query(cen[~own], distance_upper_bound=band_mm)
        near[~own] = np.isfinite(d)
        sel = _tidy_faces(F, near)
        faces = np.flatnonzero(sel)
        sub, used = submesh_map(smap, faces)
        strategy = reg.strategy
        alpha = float(reg.alpha_deg) if reg.alpha_deg is not None else 0.0
        tp = plan_tracks(sub, strategy=strategy, tool=tool,
                         curv=_sub_curvature(analysis.curvature, used),
                         centre_uv=reg.centre_uv, alpha_deg=alpha,
                         chord_tol_mm=config.chord_tol_mm, max_step_mm=config.max_step_mm,
                         width_fn=width_fn, axis=analysis.tool_axis)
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
