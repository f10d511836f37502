"""Patches and setups: which placement of the part finishes which faces.

A closed part (or a selection the table cannot reach in one placement) is split into patches,
each one edge-connected surface reachable from one setup. A setup is a placement of the part
on the table: the part turned by a rotation about the pivot (``Placement.rotation``, part ->
setup coordinates). A face is reachable in a setup when its outward normal, in that setup's
coordinates, is within the machine's tilt range of +Z (A +-120 deg on the default table: the
table can bring it under the spindle).

:func:`split_setups` tries one setup first; if some faces face beyond its reach, two setups
(the second turned 180 deg about X) share the faces: the part is cut by a horizontal plane,
chosen among height quantiles for the shortest seam, each face goes to the setup of its side
when it reaches it there (else to the other one), small islands join their neighbour, and each
patch is grown across its seams by an overlap band so that no line between patches is left
uncut.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ofdpath._types import FloatArray, IntArray

__all__ = ["Placement", "SetupFaces", "PLACEMENTS", "reach_mask", "face_components",
           "split_setups", "REACH_MARGIN_DEG", "MIN_PATCH_SHARE"]

#: A face counts as reachable when its normal is this much inside the tilt range (the axis
#: stage tilts the tool off the normal by its lead and within its cone).
REACH_MARGIN_DEG = 5.0
#: A patch with less than this share of the area to finish joins a neighbour (or, reachable
#: from no other setup, is left unfinished and reported).
MIN_PATCH_SHARE = 0.02


@dataclass(frozen=True, eq=False)
class Placement:
    """How the part stands on the table in one setup.

    rotation : (3, 3) part coordinates -> this setup's part coordinates (before the part is
        placed on the table again: bounding-box bottom centre at the pivot).
    statement : the placement in words, for the operator.
    """

    rotation: FloatArray
    statement: str


PLACEMENTS = (
    Placement(np.eye(3), "as loaded (the part's +Z toward the spindle)"),
    Placement(np.diag([1.0, -1.0, -1.0]),
              "turned 180 deg about the part's X axis (upside down: its bottom toward the spindle)"),
)


@dataclass(frozen=True, eq=False)
class SetupFaces:
    """The faces one setup finishes: ``patches`` (each an array of part faces, overlap
    included), ``own`` (the faces assigned to this setup before the overlap)."""

    placement: Placement
    patches: tuple[IntArray, ...]
    own: IntArray


def reach_mask(normals: FloatArray, rotation: FloatArray, tilt_max_deg: float,
               margin_deg: float = REACH_MARGIN_DEG) -> np.ndarray:
    """Faces whose unit normal, turned by ``rotation``, lies within ``tilt_max_deg -
    margin_deg`` of +Z."""
    nz = (np.asarray(normals, float) @ np.asarray(rotation, float).T)[:, 2]
    return nz >= math.cos(math.radians(min(180.0, max(0.0, tilt_max_deg - margin_deg))))


def _face_edges(F: IntArray) -> tuple[IntArray, IntArray]:
    """Pairs of faces sharing an edge."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e.sort(axis=1)
    face = np.tile(np.arange(len(F)), 3)
    key = e[:, 0] * (int(F.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    k, f = key[order], face[order]
    same = np.flatnonzero(k[1:] == k[:-1])
    return f[same], f[same + 1]


def face_components(F: IntArray, mask: np.ndarray) -> tuple[int, IntArray]:
    """Edge-connected components of the faces ``mask``: ``(count, label)``, label -1 off the
    mask."""
    from ofdpath.surface.graph import components

    idx = np.flatnonzero(mask)
    label = np.full(len(F), -1, np.int64)
    if not len(idx):
        return 0, label
    a, b = _face_edges(F)
    both = mask[a] & mask[b]
    pos = np.full(len(F), -1, np.int64)
    pos[idx] = np.arange(len(idx))
    n, lab = components(pos[a[both]], pos[b[both]], len(idx))
    label[idx] = lab
    return int(n), label


def _seam_length(V: FloatArray, F: IntArray, label: IntArray, a: IntArray, b: IntArray) -> float:
    cut = (label[a] != label[b]) & (label[a] >= 0) & (label[b] >= 0)
    if not cut.any():
        return 0.0
    ca = V[F[a[cut]]].mean(axis=1)
    cb = V[F[b[cut]]].mean(axis=1)
    return float(np.linalg.norm(ca - cb, axis=1).sum())


def split_setups(V: FloatArray, F: IntArray, normals: FloatArray, areas: FloatArray,
                 finish: np.ndarray, *, tilt_max_deg: float, overlap_mm: float,
                 placements: tuple[Placement, ...] = PLACEMENTS
                 ) -> tuple[list[SetupFaces], IntArray]:
    """The setups and patches that finish the faces ``finish`` (bool per face) of a part.

    Parameters
    ----------
    V, F : the part (closed or open), outward / tool-side normals ``normals (m, 3)`` per face
        and ``areas (m,)``.
    finish : (m,) bool, the faces to finish.
    tilt_max_deg : the machine's tilt range (A +-120 deg: 120).
    overlap_mm : width of the band each patch reaches across a seam into its neighbour.

    Returns
    -------
    (setups, unreached): the setups in use, first one first, and the faces to finish that no
    setup reaches.
    """
    finish = np.asarray(finish, bool)
    reach = [reach_mask(normals, p.rotation, tilt_max_deg) & finish for p in placements]
    a, b = _face_edges(F)
    total = float(areas[finish].sum())
    if not (finish & ~reach[0]).any() or len(placements) == 1:
        label = np.where(reach[0], 0, -1)
    else:
        zc = V[F].mean(axis=1)[:, 2]
        best = None
        for q in np.linspace(0.2, 0.8, 13):
            cut = float(np.quantile(zc[finish], q))
            lab = np.where(zc >= cut, 0, 1)
            lab = np.where(reach[0] & (~reach[1] | (lab == 0)), 0,
                           np.where(reach[1], 1, -1))
            lab[~finish] = -1
            lab = _absorb_islands(F, areas, lab, reach, total)
            n0, _ = face_components(F, lab == 0)
            n1, _ = face_components(F, lab == 1)
            cost = _seam_length(V, F, lab, a, b) * (1 + 0.25 * (n0 + n1 - 2))
            if best is None or cost < best[0]:
                best = (cost, lab)
        label = best[1]
    unreached = np.flatnonzero(finish & (label < 0))
    setups: list[SetupFaces] = []
    cen = V[F].mean(axis=1)
    for s, pl in enumerate(placements):
        own = label == s
        if not own.any():
            continue
        grown = own.copy()
        other = (label >= 0) & ~own & reach[s]
        if other.any() and overlap_mm > 0:
            from scipy.spatial import cKDTree

            seam = np.unique(np.concatenate([a[own[a] & (label[b] >= 0) & ~own[b]],
                                             b[own[b] & (label[a] >= 0) & ~own[a]]]))
            if len(seam):
                d, _ = cKDTree(cen[seam]).query(cen[other], distance_upper_bound=overlap_mm)
                grown[np.flatnonzero(other)[np.isfinite(d)]] = True
        n, comp = face_components(F, grown)
        # Overlap faces that reach no face of this setup's own are no part of its patches.
        patches = [f for f in (np.flatnonzero(comp == c) for c in range(n)) if own[f].any()]
        patches = [_clean(F, f, reach[s], finish, areas, small_mm2=overlap_mm ** 2)
                   for f in patches]
        patches.sort(key=lambda f: -float(areas[f].sum()))
        setups.append(SetupFaces(placement=pl, patches=tuple(patches), own=np.flatnonzero(own)))
    return setups, unreached


def _pinches(F: IntArray, faces: IntArray) -> IntArray:
    """Vertices of the faces ``faces`` where several fans of them meet: more than two of
    their boundary edges end there (the part is a manifold)."""
    sub = F[faces]
    e = np.concatenate([sub[:, [0, 1]], sub[:, [1, 2]], sub[:, [2, 0]]])
    es = np.sort(e, axis=1)
    _, inv, cnt = np.unique(es, axis=0, return_inverse=True, return_counts=True)
    bnd = e[cnt[inv.ravel()] == 1]
    deg = np.bincount(bnd.ravel(), minlength=int(F.max()) + 1)
    return np.flatnonzero(deg > 2)


def _clean(F: IntArray, faces: IntArray, allowed: np.ndarray, finish: np.ndarray,
           areas: FloatArray, *, small_mm2: float) -> IntArray:
    """A patch made a manifold surface: faces whose three vertices all lie on the patch are
    added (notches one face deep); where fans meet at a vertex, that vertex's whole ring is
    added if this setup reaches it, else taken out; holes are filled where this setup reaches
    all of their faces, or where they are smaller than ``small_mm2`` (a face or a few of a
    scan that look past the tilt range while the ball sweeping around them cuts them)."""
    inp = np.zeros(len(F), bool)
    inp[faces] = True
    for _ in range(8):
        onv = np.zeros(int(F.max()) + 1, bool)
        onv[F[inp].ravel()] = True
        notch = allowed & ~inp & onv[F].all(axis=1)
        inp |= notch
        pin = _pinches(F, np.flatnonzero(inp))
        if len(pin):
            ring = np.isin(F, pin).any(axis=1)
            if (allowed | inp)[ring].all():
                inp |= ring
            else:
                inp &= ~ring
        # Holes this setup can finish (every face of them reachable) are filled.
        n, comp = face_components(F, ~inp)
        if n > 1:
            sizes = np.bincount(comp[comp >= 0])
            for c in np.flatnonzero(np.arange(n) != int(np.argmax(sizes))):
                hole = comp == c
                if allowed[hole].all() or (finish[hole].all()
                                           and float(areas[hole].sum()) < small_mm2):
                    inp |= hole
        if not len(pin) and not notch.any():
            break
    n, comp = face_components(F, inp)
    if n > 1:
        sizes = np.bincount(comp[comp >= 0])
        inp = comp == int(np.argmax(sizes))
    return np.flatnonzero(inp)


def _absorb_islands(F: IntArray, areas: FloatArray, lab: IntArray, reach: list[np.ndarray],
                    total: float) -> IntArray:
    """Components of a setup smaller than :data:`MIN_PATCH_SHARE` of ``total`` go to the
    other setup where it reaches all their faces; two passes."""
    lab = lab.copy()
    for _ in range(2):
        changed = False
        for s in (0, 1):
            n, comp = face_components(F, lab == s)
            if n <= 1:
                continue
            area = np.bincount(comp[comp >= 0], weights=areas[comp >= 0], minlength=n)
            keep = int(np.argmax(area))
            for c in np.flatnonzero(area < MIN_PATCH_SHARE * total):
                if c == keep:
                    continue
                f = np.flatnonzero(comp == c)
                if reach[1 - s][f].all():
                    lab[f] = 1 - s
                    changed = True
        if not changed:
            break
    return lab
