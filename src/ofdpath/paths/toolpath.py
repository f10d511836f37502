"""The track stage's product: CC points in cut order (:class:`Toolpath`), and the pieces it is
linked from (:class:`Piece`).

Every track generator (the strategies of :mod:`ofdpath.paths.strategies`, the baselines, the
iso-scallop rings, the regions and the rest passes) returns a :class:`Toolpath`; the machine
stages (tool axis, kinematics, G-code) read nothing else of the tracks. :func:`build_toolpath`
packs the flat arrays of :func:`ofdpath.paths.linking.link_pieces` into one.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ofdpath._types import FloatArray, IntArray
from ofdpath.geom import unit

__all__ = ["Toolpath", "Piece", "build_toolpath"]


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
