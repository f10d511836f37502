"""Independent cut simulation: does a program meet the scallop height and never gouge?

The ball cutter is moved as the machine moves it: the joints ``X Y Z`` and the two rotary axes
are interpolated linearly between program points (no TCP), every sub-point goes through the
machine's forward kinematics and gives a ball centre in part coordinates. The swept volume of
the ball along a feed move is then a chain of capsules (segments of centres, radius r).

On dense, area-uniform samples of the design surface (SPEC §5):

- **residual height** at a sample ``p`` with normal ``n``: the smallest ``t`` with
  ``p + t n`` inside a capsule, i.e. where the normal line first meets the swept envelope.
  ``t > 0`` is material left (scallop), ``t < 0`` material removed below the surface (gouge).
  A sample that no capsule meets within ``max_height_mm`` is *uncut*.
- **reachable**: a ball of radius r centred at ``p + (r + h) n`` meets no other part of the
  surface (closest-point distance to the mesh >= r, libigl AABB).
- **counted**: farther than r from the mesh boundary.
- **judged**: reachable and counted, the samples the scallop bar is measured on. A verdict
  needs at least :data:`MIN_JUDGED_SAMPLES` of them and :data:`MIN_JUDGED_FRACTION` of the
  samples drawn; with fewer (a sliver, a ball as wide as the part) the verification fails.

Gouges are also measured on the ball centres directly: ``r - d`` with ``d`` the exact distance
from a centre to the mesh. Rapids are checked with the ball and the shank; tilt-axis positions
beyond the machine's limits are counted.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ofdpath import _jit
from ofdpath._grid import hash_grid
from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.errors import ConfigError, ProgramError
from ofdpath.geom import boundary_edges, face_cross
from ofdpath.check.sweep import sweep_residuals
from ofdpath.machine.dropcutter import axial_lift
from ofdpath.machine.gcode import read_program
from ofdpath.machine.ik import fk
from ofdpath.surface.proximity import MeshDistance, mesh_cached, ray_mesh

#: Default relative slack of the reachability test (distance >= r (1 - eps)).
REACH_EPS = 1e-3


#: The quality bar of every program (SPEC §5): share of the reachable samples within h, and
#: the deepest cut below the design surface that counts as no gouge.
SCALLOP_OK_BAR = 0.995
GOUGE_BAR_MM = 0.01

#: The least evidence a verdict rests on: the samples the scallop bar is judged on (reachable
#: and at least r from the boundary) must number at least :data:`MIN_JUDGED_SAMPLES` and at
#: least :data:`MIN_JUDGED_FRACTION` of the samples drawn. The bar lets 0.5 % of them miss,
#: one sample in 200: on fewer the fraction cannot tell a pass from a miss, and a verdict on
#: under 1 % of the surface (a sliver, a ball as wide as the part) speaks for almost none of it.
#: Without that evidence a verification fails (:attr:`VerifyResult.evidence_problem` says why).
MIN_JUDGED_SAMPLES = 200
MIN_JUDGED_FRACTION = 0.01


@dataclass
class VerifyResult:
    """Outcome of one verification; :meth:`to_json` gives the ``verify.json`` keys (SPEC §3).

    Scalars (mm unless named otherwise) follow the ``verify.json`` keys. The per-sample arrays
    are kept for plots and for repairs: ``points (n, 3)``, ``normals (n, 3)``, ``residual (n,)``
    (signed height in mm, ``+inf`` uncut), ``reachable (n,)`` and ``counted (n,)`` bool.
    ``gouge_centres (k, 3)`` and ``gouge_depth_mm (k,)`` list the ball centres of feed moves
    that come closer than ``r - gouge_tol_mm`` to the surface.
    """

    max_scallop_mm: float
    scallop_ok_fraction: float
    reachable_fraction: float
    uncut_fraction: float
    max_gouge_mm: float
    gouge_fraction: float
    rapid_contacts: int
    a_limit_violations: int
    samples: int
    time_s: float
    scallop_mm: float = 0.0
    radius_mm: float = 0.0
    counted_samples: int = 0
    judged_samples: int = 0
    points: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    normals: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    residual: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    reachable: BoolArray = field(default_factory=lambda: np.zeros(0, bool), repr=False)
    counted: BoolArray = field(default_factory=lambda: np.zeros(0, bool), repr=False)
    gouge_centres: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    gouge_depth_mm: FloatArray = field(default_factory=lambda: np.zeros(0), repr=False)
    timings_s: dict[str, float] = field(default_factory=dict, repr=False)

    JSON_KEYS = ("max_scallop_mm", "scallop_ok_fraction", "reachable_fraction",
                 "uncut_fraction", "max_gouge_mm", "gouge_fraction", "rapid_contacts",
                 "a_limit_violations", "samples", "time_s")

    def to_json(self) -> dict[str, Any]:
        """The ``verify.json`` object: exactly the keys of SPEC §3, plain Python numbers."""
        out: dict[str, Any] = {}
        for k in self.JSON_KEYS:
            v = getattr(self, k)
            out[k] = int(v) if k in ("rapid_contacts", "a_limit_violations", "samples") \
                else round(float(v), 6)
        return out

    @property
    def evidence_problem(self) -> str | None:
        """Why too few samples were judged for a verdict (:data:`MIN_JUDGED_SAMPLES`,
        :data:`MIN_JUDGED_FRACTION`), as one phrase; None when there are enough."""
        need = max(MIN_JUDGED_SAMPLES, math.ceil(MIN_JUDGED_FRACTION * self.samples))
        if self.judged_samples >= need:
            return None
        r = f"{self.radius_mm:g}"
        if self.counted_samples < need:
            what = (f"only {self.counted_samples} of {self.samples} samples lie r = {r} mm or "
                    "more from the mesh boundary")
        else:
            what = (f"only {self.judged_samples} of the {self.counted_samples} samples r = {r} mm "
                    f"or more from the boundary can be reached by the {r} mm ball")
        return (f"{what}, fewer than the {need} a verdict needs (part too small or too thin "
                "for the ball, or too few samples)")

    @property
    def passed(self) -> bool:
        """SPEC §5: scallop <= h on >= :data:`SCALLOP_OK_BAR` of the reachable samples, no gouge
        > :data:`GOUGE_BAR_MM`, no rapid touching the part, no tilt past the limits; and enough
        samples judged for that to mean something (:attr:`evidence_problem`)."""
        return (self.evidence_problem is None
                and self.scallop_ok_fraction >= SCALLOP_OK_BAR and self.max_gouge_mm <= GOUGE_BAR_MM
                and self.rapid_contacts == 0 and self.a_limit_violations == 0)


# --------------------------------------------------------------------------- surface samples


def surface_samples(V: FloatArray, F: IntArray, N: FloatArray, n: int, *,
                    seed: int = 0) -> tuple[FloatArray, FloatArray, IntArray]:
    """Area-uniform random points on a mesh, stratified per face.

    Each face receives ``floor(n a_f / A)`` points plus one more with the probability of the
    remainder, so the count per face follows its area exactly up to one point.

    Parameters
    ----------
    V : (nv, 3) float, F : (nf, 3) int, N : (nv, 3) float unit vertex normals
    n : int, wanted number of samples (the result has n up to rounding)

    Returns
    -------
    P : (m, 3) float, points in mm
    normals : (m, 3) float, unit normals interpolated from N (face normal where that degenerates)
    face : (m,) int64, the face of each point
    """
    rng = np.random.default_rng(seed)
    tri = V[F]
    cr = face_cross(V, F)
    area = 0.5 * np.linalg.norm(cr, axis=1)
    total = float(area.sum())
    if not total > 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    expect = n * area / total
    cnt = np.floor(expect).astype(np.int64)
    cnt += rng.random(len(F)) < (expect - cnt)
    face = np.repeat(np.arange(len(F), dtype=np.int64), cnt)
    u = rng.random(len(face))
    v = rng.random(len(face))
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    w0 = 1.0 - u - v
    t = tri[face]
    P = w0[:, None] * t[:, 0] + u[:, None] * t[:, 1] + v[:, None] * t[:, 2]
    fn = N[F[face]]
    nn = w0[:, None] * fn[:, 0] + u[:, None] * fn[:, 1] + v[:, None] * fn[:, 2]
    ln = np.linalg.norm(nn, axis=1)
    bad = ln < 1e-9
    if bad.any():
        fcr = cr[face[bad]]
        nn[bad] = fcr
        ln[bad] = np.linalg.norm(fcr, axis=1)
    nn /= np.maximum(ln, 1e-300)[:, None]
    return P, nn, face


def boundary_distance(V: FloatArray, F: IntArray, P: FloatArray, *, upper_mm: float,
                      face: IntArray | None = None) -> FloatArray:
    """Euclidean distance from each point to the mesh boundary, capped at ``upper_mm``.

    The boundary edges are densified at spacing ``upper_mm / 40``, which overestimates a
    distance near ``upper_mm`` by at most ``upper_mm / 12800``.

    Parameters
    ----------
    V : (nv, 3) float, F : (nf, 3) int
    P : (m, 3) float, points in mm
    upper_mm : float, the cap (the distance that matters)
    face : (m,) int, optional
        The face each point lies in. Then only points of faces that can be within
        ``upper_mm`` of the boundary are queried (a point is no nearer to the boundary than a
        vertex of its face minus the face's longest edge).

    Returns
    -------
    (m,) float mm; ``upper_mm`` for points farther (or for a closed mesh).
    """
    # scipy.spatial costs 1.1 s of import (python -X importtime, after numpy and scipy.sparse),
    # and the planner imports this module for its quality bars whether it verifies or not.
    from scipy.spatial import cKDTree

    out = np.full(len(P), float(upper_mm))
    ea, eb, _ = boundary_edges(F)
    if len(ea) == 0 or len(P) == 0:
        return out
    a, b = V[ea], V[eb]
    step = upper_mm / 40.0
    k = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(np.int64))
    seg = np.repeat(np.arange(len(ea)), k + 1)
    off = np.arange(len(seg)) - np.repeat(np.cumsum(k + 1) - (k + 1), k + 1)
    s = off / k[seg]
    tree = cKDTree(a[seg] + s[:, None] * (b - a)[seg])
    todo = np.arange(len(P))
    if face is not None:
        tri = V[F]
        edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
        cap = upper_mm + 2.0 * float(edge.max()) + 1e-6
        dv, _ = tree.query(V, distance_upper_bound=cap, workers=-1)
        lower = np.minimum(dv, cap)[F].max(axis=1) - edge
        todo = np.flatnonzero(lower[np.asarray(face)] < upper_mm)
    d, _ = tree.query(P[todo], distance_upper_bound=upper_mm, workers=-1)
    out[todo] = np.minimum(d, upper_mm)
    return out


def _mesh_distance(tree_pack, Q: FloatArray) -> FloatArray:
    """Exact closest-point distance (mm) from points ``Q (m, 3)`` to the mesh."""
    return tree_pack.distance(Q)


def reachable_samples(tree_pack, P: FloatArray, normals: FloatArray, *, radius_mm: float,
                      scallop_mm: float, eps: float = REACH_EPS) -> BoolArray:
    """SPEC §5 reachability: the ball at ``p + (r + h) n`` meets no other part of the surface."""
    c = P + (radius_mm + scallop_mm) * normals
    return _mesh_distance(tree_pack, c) >= radius_mm * (1.0 - eps)


def judged_samples(V: FloatArray, F: IntArray, N: FloatArray, samples: int, *, seed: int,
                   radius_mm: float, scallop_mm: float, tree=None):
    """The surface samples of a verification and what does not depend on the program:
    ``(points (m, 3), normals (m, 3), counted (m,), reachable (m,))`` (:func:`surface_samples`,
    at least r from the boundary, :func:`reachable_samples`), read-only.

    They depend on the surface, the ball, the scallop height, the number of samples and the
    seed only, and every program of a plan is verified on the same ones: they are computed
    once per mesh (``proximity.mesh_cached``, keyed by the mesh arrays, the vertex normals'
    content and those figures), which at a million triangles saves most of each verification
    after the first.
    """
    if tree is None:
        tree = MeshDistance(V, F)
    N = np.ascontiguousarray(N, np.float64)
    kind = (f"verify-samples n={int(samples)} seed={int(seed)} r={float(radius_mm)!r} "
            f"h={float(scallop_mm)!r} normals={hash(N.tobytes())}")
    if tree.V is not V or tree.F is not F:
        # Samples of a selection, reach against the whole part: the selection is in the key.
        kind += (f" design={hash(np.ascontiguousarray(V).tobytes())}"
                 f",{hash(np.ascontiguousarray(F).tobytes())}")

    def build():
        P, Nrm, face = surface_samples(V, F, N, samples, seed=seed)
        counted = boundary_distance(V, F, P, upper_mm=radius_mm, face=face) >= radius_mm
        reachable = reachable_samples(tree, P, Nrm, radius_mm=radius_mm, scallop_mm=scallop_mm)
        out = (P, Nrm, counted, reachable)
        for a in out:
            a.setflags(write=False)
        return out

    return mesh_cached(kind, tree.V, tree.F, build)


def _judged(V, F, N, obstacle, samples: int, seed: int, r: float, h: float):
    """The obstacle (the whole part, or the surface itself), its distance tree and
    :func:`judged_samples` on the surface judged for reach against it."""
    VO, FO = (V, F) if obstacle is None else (np.asarray(obstacle[0], np.float64),
                                              np.asarray(obstacle[1], np.int64))
    tree = MeshDistance(VO, FO)
    return VO, FO, tree, judged_samples(V, F, N, samples, seed=seed, radius_mm=r,
                                        scallop_mm=h, tree=tree)


# --------------------------------------------------------------------------- cutter motion


def move_steps(machine, j0: FloatArray, j1: FloatArray, *, radius_mm: float, tol_mm: float,
               max_piece_mm: float, max_sub: int = 20000) -> IntArray:
    """Steps of the moves ``j0 -> j1`` in :func:`subdivide_moves` ((m,) int64, each >= 1; a
    move has one sub-point more than steps), without making the sub-points."""
    j0 = np.asarray(j0, float).reshape(-1, 5)
    j1 = np.asarray(j1, float).reshape(-1, 5)
    pivot = float(np.linalg.norm(np.asarray(getattr(machine, "pivot_offset_mm", (0, 0, 0)),
                                            float)))
    dm = np.linalg.norm(j1[:, :3] - j0[:, :3], axis=1)
    theta = np.radians(np.abs(j1[:, 3] - j0[:, 3]) + np.abs(j1[:, 4] - j0[:, 4]))
    rho = np.maximum(np.linalg.norm(j0[:, :3], axis=1), np.linalg.norm(j1[:, :3], axis=1)) \
        + pivot + radius_mm
    n_dev = np.ceil(np.sqrt((theta**2 * rho + 2 * theta * dm) / (8 * tol_mm)))
    n_len = np.ceil((dm + theta * rho) / max_piece_mm)
    return np.clip(np.maximum(n_dev, n_len), 1, max_sub).astype(np.int64)


def subdivide_moves(machine, j0: FloatArray, j1: FloatArray, *, radius_mm: float, tol_mm: float,
                    max_piece_mm: float, max_sub: int = 20000,
                    min_steps: int = 1) -> tuple[IntArray, FloatArray]:
    """Joint-space sub-points of the moves ``j0 -> j1`` (linear in every joint).

    The number of steps of a move bounds the chord error of the ball-centre path in part
    coordinates: a point moving linearly in machine coordinates seen from the rotating part has
    ``|p''| <= theta^2 rho + 2 theta |dm|`` (theta the rotary travel in radians, rho its distance
    from the pivot), so ``n >= sqrt(|p''| / (8 tol))`` steps keep it within ``tol``; the steps
    are also at most ``max_piece_mm`` long (:func:`move_steps`), and at least ``min_steps``.

    Returns
    -------
    move : (q,) int64, the move of each sub-point (sub-points of a move are consecutive,
        ``n_i + 1`` of them including both ends)
    J : (q, 5) float, the sub-point joints
    """
    j0 = np.asarray(j0, float).reshape(-1, 5)
    j1 = np.asarray(j1, float).reshape(-1, 5)
    n = move_steps(machine, j0, j1, radius_mm=radius_mm, tol_mm=tol_mm,
                   max_piece_mm=max_piece_mm, max_sub=max_sub)
    n = np.maximum(n, min_steps)
    move = np.repeat(np.arange(len(j0), dtype=np.int64), n + 1)
    k = np.arange(len(move)) - np.repeat(np.cumsum(n + 1) - (n + 1), n + 1)
    s = k / n[move]
    J = j0[move] + s[:, None] * (j1 - j0)[move]
    return move, J


def ball_centres(machine, J: FloatArray, radius_mm: float) -> tuple[FloatArray, FloatArray]:
    """Ball centres and unit tool axes of the joints ``J (q, 5)``: two (q, 3), part coordinates
    (mm)."""
    tip, axis = fk(machine, J)
    tip = np.asarray(tip, float)
    axis = np.asarray(axis, float)
    return tip + radius_mm * axis, axis


def _tilt_limits(machine) -> tuple[float, float]:
    lim = getattr(machine, "tilt_limits_deg", (-120.0, 120.0))
    return float(lim[0]), float(lim[1])


# --------------------------------------------------------------------------- ray vs capsules


# The kernel is plain Python here and compiled with numba on first use (cached on disk), so
# importing this module does not import numba. `prange` is rebound to numba's when compiled.
prange = range


def _entry_py(px, py, pz, nx, ny, nz, ax, ay, az, bx, by, bz, r2):
    # Lowest t with p + t n inside the capsule [a, b] of radius^2 r2 (inf: the line misses).
    best = np.inf
    wx, wy, wz = px - ax, py - ay, pz - az
    # sphere at a
    wn = wx * nx + wy * ny + wz * nz
    disc = wn * wn - (wx * wx + wy * wy + wz * wz - r2)
    if disc >= 0.0:
        best = -wn - math.sqrt(disc)
    # sphere at b
    vx, vy, vz = px - bx, py - by, pz - bz
    vn = vx * nx + vy * ny + vz * nz
    disc = vn * vn - (vx * vx + vy * vy + vz * vz - r2)
    if disc >= 0.0:
        t = -vn - math.sqrt(disc)
        if t < best:
            best = t
    # cylinder body (entry point must project inside the segment)
    dx, dy, dz = bx - ax, by - ay, bz - az
    L2 = dx * dx + dy * dy + dz * dz
    if L2 > 1e-24:
        wd = (wx * dx + wy * dy + wz * dz) / L2
        nd = (nx * dx + ny * dy + nz * dz) / L2
        upx, upy, upz = wx - wd * dx, wy - wd * dy, wz - wd * dz
        unx, uny, unz = nx - nd * dx, ny - nd * dy, nz - nd * dz
        A = unx * unx + uny * uny + unz * unz
        if A > 1e-18:
            B = upx * unx + upy * uny + upz * unz
            C = upx * upx + upy * upy + upz * upz - r2
            disc = B * B - A * C
            if disc >= 0.0:
                t = (-B - math.sqrt(disc)) / A
                s = wd + t * nd
                if s >= 0.0 and s <= 1.0 and t < best:
                    best = t
    return best


def _inside_py(qx, qy, qz, ax, ay, az, bx, by, bz, r2):
    # Is q inside the capsule [a, b] of radius^2 r2?
    dx, dy, dz = bx - ax, by - ay, bz - az
    wx, wy, wz = qx - ax, qy - ay, qz - az
    L2 = dx * dx + dy * dy + dz * dz
    s = 0.0
    if L2 > 1e-24:
        s = (wx * dx + wy * dy + wz * dz) / L2
        s = min(1.0, max(0.0, s))
    ex, ey, ez = wx - s * dx, wy - s * dy, wz - s * dz
    return ex * ex + ey * ey + ez * ez <= r2


def _residual_py(P, Nn, A, B, M, order, ukeys, starts, origin, cs, reach, r, tmin, tmax,
                 out):
    # For each sample, the lowest entry t of its normal line into any capsule, over the
    # window [tmin[i], tmax]; candidates come from the 27 hash cells around the window midpoint.
    r2 = r * r
    reach2 = reach * reach
    W = np.int64(1 << 20)
    OFF = np.int64(1 << 19)
    nk = ukeys.shape[0]
    for i in prange(P.shape[0]):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        nx, ny, nz = Nn[i, 0], Nn[i, 1], Nn[i, 2]
        lo = tmin[i]
        tc = 0.5 * (lo + tmax)
        # Candidates: piece midpoints within reach of the window's midpoint.
        mx, my, mz = px + tc * nx, py + tc * ny, pz + tc * nz
        ci = np.int64(math.floor((mx - origin[0]) / cs))
        cj = np.int64(math.floor((my - origin[1]) / cs))
        ck = np.int64(math.floor((mz - origin[2]) / cs))
        best = np.inf
        qx, qy, qz = px + lo * nx, py + lo * ny, pz + lo * nz
        for di in range(-1, 2):
            for dj in range(-1, 2):
                for dk in range(-1, 2):
                    key = (ci + di + OFF) + W * ((cj + dj + OFF) + W * (ck + dk + OFF))
                    pos = np.searchsorted(ukeys, key)
                    if pos >= nk or ukeys[pos] != key:
                        continue
                    for q in range(starts[pos], starts[pos + 1]):
                        s = order[q]
                        ex, ey, ez = M[s, 0] - mx, M[s, 1] - my, M[s, 2] - mz
                        if ex * ex + ey * ey + ez * ez > reach2:
                            continue
                        t = _entry_py(px, py, pz, nx, ny, nz, A[s, 0], A[s, 1], A[s, 2],
                                      B[s, 0], B[s, 1], B[s, 2], r2)
                        if t > tmax or t >= best:
                            continue
                        if t < lo:
                            # Entered below the window: counts only if still inside there.
                            if _inside_py(qx, qy, qz, A[s, 0], A[s, 1], A[s, 2],
                                          B[s, 0], B[s, 1], B[s, 2], r2):
                                best = lo
                        else:
                            best = t
        out[i] = best


def _kernel():
    """The numba-compiled ray-capsule kernel (compiled once per process, cached on disk)."""
    return _jit.compiled(globals(), ("_residual_py",), parallel=("_residual_py",),
                         helpers={"_entry_py": "_entry_py", "_inside_py": "_inside_py"})[0]


def residual_heights(P: FloatArray, normals: FloatArray, A: FloatArray, B: FloatArray, *,
                     radius_mm: float, t_min_mm: float | FloatArray,
                     t_max_mm: float) -> FloatArray:
    """Signed height where each sample's normal line first enters the swept capsules.

    Parameters
    ----------
    P, normals : (m, 3) float, samples and unit normals
    A, B : (k, 3) float, capsule axis segments (ball-centre pieces), radius ``radius_mm``;
        pieces should be shorter than about ``radius_mm`` for a fast candidate search
    t_min_mm, t_max_mm : the window along the normal (``t_min_mm`` one value or one per
        sample); an entry below ``t_min_mm`` counts as ``t_min_mm`` when the capsule still
        contains that point, one above ``t_max_mm`` is ignored

    Returns
    -------
    (m,) float mm, ``+inf`` where no capsule is met within the window.
    """
    m = len(P)
    out = np.full(m, np.inf)
    if m == 0 or len(A) == 0:
        return out
    A = np.ascontiguousarray(A, float)
    B = np.ascontiguousarray(B, float)
    t_lo = np.ascontiguousarray(np.broadcast_to(np.asarray(t_min_mm, float), (m,)))
    t_min_mm = float(t_lo.min())    # the widest window sizes the hash cells
    mid = 0.5 * (A + B)
    half = 0.5 * float(np.linalg.norm(B - A, axis=1).max())
    # A capsule that meets the window (the normal segment t_min..t_max) has its piece
    # midpoint within `reach` of the window's midpoint.
    reach = radius_mm + 0.5 * (t_max_mm - t_min_mm) + half + 1e-9
    cs = reach
    origin = np.minimum(mid.min(axis=0), P.min(axis=0)) - 2 * cs - abs(t_min_mm) - abs(t_max_mm)
    # Keys hold 2^19 cells per axis: coarser cells for a part that is huge against r.
    span = float((np.maximum(mid.max(axis=0), P.max(axis=0)) - origin).max()) + 2 * reach
    g = hash_grid(mid, cs, origin, span)
    kern = _kernel()
    kern(np.ascontiguousarray(P, float), np.ascontiguousarray(normals, float), A, B,
         np.ascontiguousarray(mid), g.order, g.ukeys, g.starts, g.origin,
         g.cs, float(reach), float(radius_mm), t_lo, float(t_max_mm), out)
    return out


def wall_thickness(V: FloatArray, F: IntArray, P: FloatArray, normals: FloatArray, *,
                   upper_mm: float) -> FloatArray:
    """Thickness of the part below each sample: the distance along ``-n`` to the next
    crossing of the surface (the far side of a thin wall or sheet), at most ``upper_mm``."""
    mesh = ray_mesh(V, F)
    out = np.full(len(P), float(upper_mm))
    if len(P) == 0:
        return out
    start = 1e-4 * max(1.0, float(upper_mm))
    origins = P - start * normals
    loc, idx, _ = mesh.ray.intersects_location(origins, -normals, multiple_hits=False)
    if len(idx):
        d = np.sum((loc - origins[idx]) * -normals[idx], axis=1) + start
        out[idx] = np.minimum(out[idx], d)
    return out


def _thin_walls(V, F, P, Nrm, A, B, residual, *, radius_mm, t_low, t_mid, hmax, gouge_tol_mm):
    """Re-measure the samples that read as gouged where the part is thinner than the window.

    Below a sample the part ends at the far side of its wall; the search window goes down to
    half the wall's thickness, since the material beyond belongs to the other side's samples.
    On a thin sheet (the ears of a head) the ball cutting one face sits within r/2 behind the
    other, which the fixed window read as a gouge of r/2 there.
    """
    flag = np.flatnonzero(np.isfinite(residual) & (residual < -gouge_tol_mm))
    if not len(flag) or not len(A):
        return residual
    tau = wall_thickness(V, F, P[flag], Nrm[flag], upper_mm=-2.0 * t_low)
    thin = tau < -2.0 * t_low
    if not thin.any():
        return residual
    g = flag[thin]
    res = residual_heights(P[g], Nrm[g], A, B, radius_mm=radius_mm, t_min_mm=-0.5 * tau[thin],
                           t_max_mm=t_mid)
    miss = np.isinf(res)
    if miss.any() and hmax > t_mid:
        res[miss] = residual_heights(P[g][miss], Nrm[g][miss], A, B, radius_mm=radius_mm,
                                     t_min_mm=t_mid, t_max_mm=hmax)
    out = residual.copy()
    out[g] = res
    return out


# --------------------------------------------------------------------------- verification


#: The most cutter positions one verification simulates (the sub-points of every feed and
#: rapid move, :func:`subdivide_moves`; a ball's feed positions are at most 0.5 mm apart, so
#: 10 million are 5 km of cut). A position costs up to about 250 bytes while the feed moves are
#: judged: a program that needs more (thousands of moves metres long) is refused before any is
#: made. The plans of ``../shared/data`` need under 100 000.
MAX_SIM_POSITIONS = 10_000_000


def _feed_positions(machine, joints: np.ndarray, rapid: np.ndarray, tool,
                    tol_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The simulated positions of the program's feed moves: ``(move (k,), joints (k, 5))``,
    each feed move subdivided as :func:`subdivide_moves` does for the cutter's size (none:
    empty arrays)."""
    feed = np.flatnonzero(~rapid[1:]) + 1
    if not len(feed):
        return np.zeros(0, np.int64), np.zeros((0, 5))
    return subdivide_moves(machine, joints[feed - 1], joints[feed],
                           radius_mm=float(tool.radius_mm), tol_mm=tol_mm,
                           max_piece_mm=_feed_piece_mm(tool))


def _feed_piece_mm(tool) -> float:
    """Longest step between the simulated positions of a feed move (mm)."""
    if not getattr(tool, "is_ball", True):
        return SWEEP_STEP_MM
    return min(0.25 * float(tool.radius_mm), 0.5)


def _rapid_piece_mm(tool) -> float:
    """Longest step between the simulated positions of a rapid move (mm)."""
    if not getattr(tool, "is_ball", True):
        return 0.25 * float(tool.radius_mm)
    return 0.5 * min(float(tool.radius_mm), 0.5 * float(tool.shank_diameter_mm))


def check_positions(machine, joints: FloatArray, rapid: BoolArray, *, tool, tol_mm: float,
                    name: str = "program", lines: IntArray | None = None,
                    limit: int | None = None) -> int:
    """The cutter positions the simulation of ``joints`` visits (the sub-points of every move,
    counted without making them); ProgramError naming the program and the line of the move at
    which they pass ``limit`` (default :data:`MAX_SIM_POSITIONS`)."""
    limit = MAX_SIM_POSITIONS if limit is None else int(limit)
    joints = np.asarray(joints, np.float64)
    rapid = np.asarray(rapid, bool).ravel()
    r = float(tool.radius_mm)
    count = np.zeros(len(joints), np.int64)
    feed = np.flatnonzero(~rapid[1:]) + 1
    if len(feed):
        count[feed] = move_steps(machine, joints[feed - 1], joints[feed], radius_mm=r,
                                 tol_mm=tol_mm, max_piece_mm=_feed_piece_mm(tool)) + 1
    ids = np.flatnonzero(rapid)
    if len(ids):
        start = np.where(ids > 0, ids - 1, ids)
        count[ids] = move_steps(machine, joints[start], joints[ids], radius_mm=r, tol_mm=tol_mm,
                                max_piece_mm=_rapid_piece_mm(tool)) + 1
    total = np.cumsum(count)
    if len(total) and total[-1] > limit:
        i = int(np.argmax(total > limit))
        where = f"line {int(lines[i])}" if lines is not None else f"move {i + 1}"
        raise ProgramError(
            f"{name}: {where}: the simulation would need more than {limit:,} cutter positions "
            f"by this move ({int(total[-1]):,} for the whole program, one every "
            f"{_feed_piece_mm(tool):g} mm of feed); split the program into shorter ones")
    return int(total[-1]) if len(total) else 0



def verify_moves(V: FloatArray, F: IntArray, N: FloatArray, joints: FloatArray,
                 rapid: BoolArray, *, tool, machine, samples: int = 200000, seed: int = 0,
                 tol_mm: float = 0.002, gouge_tol_mm: float = 0.01,
                 max_height_mm: float | None = None,
                 obstacle: tuple[FloatArray, IntArray] | None = None, name: str = "program",
                 lines: IntArray | None = None) -> VerifyResult:
    """Simulate the ball cutter along machine moves and measure scallop, gouges and reach.

    Parameters
    ----------
    V : (nv, 3) float, F : (nf, 3) int, N : (nv, 3) float
        The design surface in part coordinates, unit vertex normals toward the tool.
    joints : (M, 5) float
        Machine joints after each program move: X Y Z (mm, tool tip), tilt and rotary (deg).
    rapid : (M,) bool
        True where move ``i`` (from ``joints[i-1]`` to ``joints[i]``) is a rapid (G0).
    tool : ToolConfig
        Ball radius r, scallop bar h, shank size (for rapids).
    machine : Machine
        Forward kinematics, tilt limits.
    samples : int
        Number of surface samples.
    tol_mm : float
        Chord tolerance of the ball-centre path between sub-points.
    gouge_tol_mm : float
        Depth below the surface that counts as a gouge (and as a rapid contact).
    max_height_mm : float, optional
        Height above a sample beyond which it counts as uncut (default: r). Below the surface
        the search goes down to r/2, or half the wall's thickness where the part is thinner
        (:func:`wall_thickness`): a sample cut deeper counts as a gouge of that depth there
        (the exact depth of such gouges comes from the ball centres, ``max_gouge_mm``).
    obstacle : (V, F), optional
        The whole part when ``V, F`` are a selection of its faces: samples are drawn on the
        selection, but reachability, gouges (ball centres against every face), thin walls and
        rapid contacts are measured against the whole part.
    name, lines : str, (M,) int, optional
        The program and the line of each move, named when the program needs more than
        :data:`MAX_SIM_POSITIONS` cutter positions.

    Returns
    -------
    VerifyResult

    Raises
    ------
    ProgramError
        Joints that are not finite or not (M, 5), or a program whose moves need more than
        :data:`MAX_SIM_POSITIONS` cutter positions (:func:`check_positions`).
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}

    def lap(name: str, t0: float) -> float:
        t1 = time.perf_counter()
        timings[name] = round(t1 - t0, 4)
        return t1

    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    N = np.asarray(N, np.float64)
    joints = np.asarray(joints, np.float64)
    rapid = np.asarray(rapid, bool).ravel()
    if joints.ndim != 2 or joints.shape[1] != 5:
        raise ProgramError(f"program: expected joints of shape (M, 5), got {joints.shape}")
    if len(rapid) != len(joints):
        raise ProgramError(f"program: {len(rapid)} rapid flags for {len(joints)} moves")
    if not np.isfinite(joints).all():
        raise ProgramError("program: non-finite axis value")
    samples = int(samples)
    if samples < 1:
        raise ConfigError(f"--samples: must be a positive integer, got {samples}")
    check_positions(machine, joints, rapid, tool=tool, tol_mm=tol_mm, name=name, lines=lines)
    if not getattr(tool, "is_ball", True):
        return _verify_inclined(V, F, N, joints, rapid, tool=tool, machine=machine,
                                samples=samples, seed=seed, tol_mm=tol_mm,
                                gouge_tol_mm=gouge_tol_mm, max_height_mm=max_height_mm,
                                t_start=t_start, obstacle=obstacle)
    r = float(tool.radius_mm)
    h = float(tool.scallop_mm)
    hmax = r if max_height_mm is None else float(max_height_mm)

    t0 = time.perf_counter()
    VO, FO, tree, (P, Nrm, counted, reachable) = _judged(V, F, N, obstacle, samples, seed, r, h)
    t0 = lap("samples", t0)

    # Feed moves -> chains of ball centres -> capsules.
    A = np.zeros((0, 3))
    B = np.zeros((0, 3))
    move, J = _feed_positions(machine, joints, rapid, tool, tol_mm)
    centres, _ = ball_centres(machine, J, r)
    if len(centres):
        same = move[1:] == move[:-1]
        A, B = centres[:-1][same], centres[1:][same]
    t0 = lap("motion", t0)

    max_gouge = 0.0
    gouge_centres = np.zeros((0, 3))
    gouge_depth = np.zeros(0)
    if len(centres):
        depth = r - _mesh_distance(tree, centres)
        max_gouge = max(0.0, float(depth.max()))
        g = depth > gouge_tol_mm
        gouge_centres, gouge_depth = centres[g], depth[g]
    t0 = lap("gouge", t0)

    # Two windows along the normal: most samples of a sound program are cut within 2h, which
    # needs only the nearby capsules; the rest are searched again up to `hmax`. (No capsule
    # meets the first window of those, so none can enter the second one from below.)
    t_low, t_mid = -0.5 * r, min(2.0 * h, hmax)
    residual = residual_heights(P, Nrm, A, B, radius_mm=r, t_min_mm=t_low, t_max_mm=t_mid)
    miss = np.flatnonzero(np.isinf(residual))
    if len(miss) and hmax > t_mid:
        residual[miss] = residual_heights(P[miss], Nrm[miss], A, B, radius_mm=r,
                                          t_min_mm=t_mid, t_max_mm=hmax)
    residual = _thin_walls(VO, FO, P, Nrm, A, B, residual, radius_mm=r, t_low=t_low,
                           t_mid=t_mid, hmax=hmax, gouge_tol_mm=gouge_tol_mm)
    t0 = lap("residual", t0)

    rapid_contacts = _rapid_contacts(tree, machine, joints, rapid, tool=tool, tol_mm=tol_mm,
                                     clearance_tol_mm=gouge_tol_mm)
    t0 = lap("rapids", t0)

    return _result(P, Nrm, residual, reachable, counted, h=h, r=r, gouge_tol_mm=gouge_tol_mm,
                   max_gouge=max_gouge, rapid_contacts=rapid_contacts, joints=joints, machine=machine,
                   gouge_centres=gouge_centres, gouge_depth=gouge_depth, timings=timings,
                   t_start=t_start)


#: Step (mm) between the verified positions of a flat or bull-nose cutter (:mod:`ofdpath.check.sweep`).
SWEEP_STEP_MM = 0.1


def _verify_inclined(V, F, N, joints, rapid, *, tool, machine, samples, seed, tol_mm,
                     gouge_tol_mm, max_height_mm, t_start, obstacle=None) -> VerifyResult:
    """:func:`verify_moves` for a flat or bull-nose cutter: the cutter at positions
    :data:`SWEEP_STEP_MM` apart along the feed moves (:func:`ofdpath.check.sweep.sweep_residuals`),
    gouges from the drop-cutter of those positions against the mesh, rapids likewise.
    A sample is reachable where a ball of the cutter's radius R fits (as for a ball of R)."""
    timings: dict[str, float] = {}

    def lap(name: str, t0: float) -> float:
        t1 = time.perf_counter()
        timings[name] = round(t1 - t0, 4)
        return t1

    R = float(tool.radius_mm)
    rc = float(tool.corner_radius_mm)
    h = float(tool.scallop_mm)
    hmax = R if max_height_mm is None else float(max_height_mm)
    t0 = time.perf_counter()
    VO, FO, tree, (P, Nrm, counted, reachable) = _judged(V, F, N, obstacle, samples, seed, R, h)
    t0 = lap("samples", t0)
    _, J = _feed_positions(machine, joints, rapid, tool, tol_mm)
    tips, axes = ball_centres(machine, J, 0.0)
    t0 = lap("motion", t0)
    max_gouge = 0.0
    gouge_centres = np.zeros((0, 3))
    gouge_depth = np.zeros(0)
    if len(tips):
        # The mesh's vertices and edges inside the cutter (the samples see the faces).
        sub = slice(None, None, max(1, int(round(0.5 / SWEEP_STEP_MM))))
        # Depths below 0 count as none (max_gouge is at least 0).
        depth = axial_lift(tool, VO, FO, tips[sub], axes[sub], reach_mm=R, floor_mm=0.0,
                           least_mm=0.0)
        depth = np.where(np.isfinite(depth), depth, 0.0)
        max_gouge = max(0.0, float(depth.max()))
        g = depth > gouge_tol_mm
        gouge_centres, gouge_depth = tips[sub][g], depth[g]
    t0 = lap("gouge", t0)
    t_low, t_mid = -0.5 * R, min(2.0 * h, hmax)
    residual = sweep_residuals(P, Nrm, tips, axes, radius_mm=R, corner_mm=rc, t_min_mm=t_low,
                               t_max_mm=t_mid)
    miss = np.flatnonzero(np.isinf(residual))
    if len(miss) and hmax > t_mid:
        residual[miss] = sweep_residuals(P[miss], Nrm[miss], tips, axes, radius_mm=R,
                                         corner_mm=rc, t_min_mm=t_mid, t_max_mm=hmax)
    t0 = lap("residual", t0)
    rapid_contacts = _rapid_contacts_inclined(VO, FO, machine, joints, rapid, tool=tool,
                                              tol_mm=tol_mm, clearance_tol_mm=gouge_tol_mm)
    t0 = lap("rapids", t0)
    return _result(P, Nrm, residual, reachable, counted, h=h, r=R, gouge_tol_mm=gouge_tol_mm,
                   max_gouge=max_gouge, rapid_contacts=rapid_contacts, joints=joints, machine=machine,
                   gouge_centres=gouge_centres, gouge_depth=gouge_depth, timings=timings,
                   t_start=t_start)


def _rapid_contacts_inclined(V, F, machine, joints, rapid, *, tool, tol_mm: float,
                             clearance_tol_mm: float) -> int:
    """Rapid moves whose flat or bull-nose cutter (or shank, within its footprint) cuts into
    the surface: drop-cutter lifts of the sub-positions above ``clearance_tol_mm``."""
    ids = np.flatnonzero(rapid)
    if len(ids) == 0:
        return 0
    R = float(tool.radius_mm)
    start = np.where(ids > 0, ids - 1, ids)
    move, J = subdivide_moves(machine, joints[start], joints[ids], radius_mm=R, tol_mm=tol_mm,
                              max_piece_mm=_rapid_piece_mm(tool))
    tips, axes = ball_centres(machine, J, 0.0)
    lift = axial_lift(tool, V, F, tips, axes, reach_mm=float(tool.shank_length_mm), floor_mm=0.0)
    hit = np.isfinite(lift) & (lift > clearance_tol_mm)
    return int(len(np.unique(move[hit])))


def _result(P, Nrm, residual, reachable, counted, *, h, r, gouge_tol_mm, max_gouge,
            rapid_contacts, joints, machine, gouge_centres, gouge_depth, timings,
            t_start) -> VerifyResult:
    """The verdict's figures from the residual heights of the samples (and the tilt positions
    outside the machine's range)."""
    lo, hi = _tilt_limits(machine)
    tilt = joints[:, 3]
    a_viol = int(np.count_nonzero((tilt < lo - 1e-6) | (tilt > hi + 1e-6)))
    n_counted = int(counted.sum())
    rc = reachable & counted
    n_rc = int(rc.sum())
    res_rc = residual[rc]
    finite = np.isfinite(res_rc)
    max_scallop = float(res_rc[finite].max()) if finite.any() else 0.0
    ok = float(np.count_nonzero(res_rc <= h + 1e-9) / n_rc) if n_rc else 1.0
    uncut = float(np.count_nonzero(~finite) / n_rc) if n_rc else 0.0
    reach_frac = float(n_rc / n_counted) if n_counted else 1.0
    res_c = residual[counted]
    gouge_frac = float(np.count_nonzero(res_c < -gouge_tol_mm) / n_counted) if n_counted else 0.0
    if n_counted and np.isfinite(res_c).any():
        max_gouge = max(max_gouge, float(-res_c[np.isfinite(res_c)].min()))
    timings["total"] = round(time.perf_counter() - t_start, 4)
    return VerifyResult(
        max_scallop_mm=max(0.0, max_scallop), scallop_ok_fraction=ok,
        reachable_fraction=reach_frac, uncut_fraction=uncut, max_gouge_mm=max_gouge,
        gouge_fraction=gouge_frac, rapid_contacts=rapid_contacts, a_limit_violations=a_viol,
        samples=len(P), time_s=time.perf_counter() - t_start, scallop_mm=h, radius_mm=r,
        counted_samples=n_counted, judged_samples=n_rc,
        points=P, normals=Nrm, residual=residual, reachable=reachable, counted=counted,
        gouge_centres=gouge_centres, gouge_depth_mm=gouge_depth, timings_s=timings)


#: Sub-points of rapid moves simulated at a time: bounds the memory of the ball and shank
#: distance queries whatever the program's length.
RAPID_CHUNK_POINTS = 100_000

#: The first part of a retract that leaves the surface (mm of ball-centre travel): the ball is
#: still lifting off the point it cut, the mirror of the fed plunge over the last approach
#: distance (``G0 Z<z + 2>``, then ``G1 Z<z>``, :func:`ofdpath.machine.gcode.write_program`).
#: :func:`rapid_clearance` measures every rapid beyond it.
LIFT_OFF_MM = 2.0


def _rapid_points_clearance(tree, c: FloatArray, axis: FloatArray, *, r: float, rs: float,
                            ls: float) -> FloatArray:
    """Least clearance (mm) of the ball (centres ``c``) and the shank from the surface, (q,).

    The shank is a cylinder of radius ``rs`` from the ball centre up the axis, covered by
    spheres of its radius at half-radius spacing from one radius up. Where the ball centre is
    farther than ``ls + rs + r`` from the surface the shank is not queried and the value is a
    lower bound (at least r).
    """
    dc = _mesh_distance(tree, c)
    clear = dc - r
    z = np.arange(rs, ls + 1e-9, 0.5 * rs) if ls > rs else np.zeros(0)
    if len(z):
        near = dc < ls + rs + r
        clear[~near] = np.minimum(clear[~near], dc[~near] - ls - rs)
        idx = np.flatnonzero(near)
        if len(idx):
            Q = (c[idx, None, :] + z[None, :, None] * axis[idx, None, :]).reshape(-1, 3)
            d = _mesh_distance(tree, Q).reshape(len(idx), len(z))
            clear[idx] = np.minimum(clear[idx], d.min(axis=1) - rs)
    return clear


def _rapid_reach(tree, machine, joints: FloatArray, rapid: BoolArray, *, tool, tol_mm: float,
                 lift_off_mm: float) -> tuple[IntArray, FloatArray, FloatArray]:
    """The rapid moves ``ids`` and, per move, the least clearance of the ball and shank over
    all its sub-points and over those past the lift-off (``lift_off_mm`` of ball-centre travel
    from the start of a rapid that follows a fed move; +inf when none is past it). The moves
    are simulated :data:`RAPID_CHUNK_POINTS` sub-points at a time."""
    r = float(tool.radius_mm)
    rs = 0.5 * float(tool.shank_diameter_mm)
    ls = float(tool.shank_length_mm)
    ids = np.flatnonzero(rapid)
    least = np.full(len(ids), np.inf)
    beyond = np.full(len(ids), np.inf)
    if len(ids) == 0:
        return ids, least, beyond
    start = np.where(ids > 0, ids - 1, ids)  # the first move: its end point only
    leaves = (ids > 0) & ~rapid[start]
    piece = _rapid_piece_mm(tool)
    steps = move_steps(machine, joints[start], joints[ids], radius_mm=r, tol_mm=tol_mm,
                       max_piece_mm=piece) + 1
    block = (np.cumsum(steps) - 1) // RAPID_CHUNK_POINTS
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(block)) + 1, [len(ids)]])
    for m0, m1 in zip(cuts[:-1].tolist(), cuts[1:].tolist()):
        sl = slice(m0, m1)
        move, J = subdivide_moves(machine, joints[start[sl]], joints[ids[sl]], radius_mm=r,
                                  tol_mm=tol_mm, max_piece_mm=piece)
        c, axis = ball_centres(machine, J, r)
        clear = _rapid_points_clearance(tree, c, axis, r=r, rs=rs, ls=ls)
        lo = np.full(m1 - m0, np.inf)
        np.minimum.at(lo, move, clear)
        least[sl] = lo
        first = np.searchsorted(move, move)
        past = ~leaves[sl][move] | (np.linalg.norm(c - c[first], axis=1) >= lift_off_mm - 1e-9)
        lo = np.full(m1 - m0, np.inf)
        np.minimum.at(lo, move[past], clear[past])
        beyond[sl] = lo
    return ids, least, beyond


def _rapid_contacts(tree, machine, joints: FloatArray, rapid: BoolArray, *, tool,
                    tol_mm: float, clearance_tol_mm: float) -> int:
    """Number of rapid moves whose ball or shank comes into the surface: the ball or a sphere
    of the shank (:func:`_rapid_points_clearance`) deeper than ``clearance_tol_mm`` in it, so a
    rapid that ends with the ball touching the surface does not count."""
    _, least, _ = _rapid_reach(tree, machine, joints, rapid, tool=tool, tol_mm=tol_mm,
                               lift_off_mm=LIFT_OFF_MM)
    return int(np.count_nonzero(least < -clearance_tol_mm))


def rapid_clearance(mesh, program, *, tool, machine, name: str = "program", part=None,
                    tol_mm: float = 0.002, lift_off_mm: float = LIFT_OFF_MM) -> FloatArray:
    """The least clearance (mm) of the ball cutter and its shank from the whole surface along
    every rapid move of a program, as the verifier simulates it (joint-linear motion, exact
    distances to the mesh's triangles), past the lift-off of a retract (:data:`LIFT_OFF_MM`).

    Parameters
    ----------
    mesh : Mesh, program : str or Moves, tool : ToolConfig (a ball), machine : Machine
        As :func:`verify_program`; ``part`` (the whole part of a selection) is the surface
        measured against when given.

    Returns
    -------
    (M,) float
        Per program move: its least clearance past the lift-off for a rapid, NaN for a fed
        move. Sub-points are ``0.5 min(r, shank radius)`` apart, so the clearance between two
        of them is at most a quarter of that smaller.
    """
    moves = read_program(program, machine, name=name) if isinstance(program, str) else program
    joints = np.asarray(moves.joints, float)
    rapid = np.asarray(moves.rapid, bool).ravel()
    if not getattr(tool, "is_ball", True):
        raise ConfigError("rapid_clearance: measures a ball cutter's rapids only")
    solid = part if part is not None else mesh
    tree = MeshDistance(solid.V, solid.F)
    ids, _, beyond = _rapid_reach(tree, machine, joints, rapid, tool=tool, tol_mm=tol_mm,
                                  lift_off_mm=lift_off_mm)
    out = np.full(len(joints), np.nan)
    out[ids] = beyond
    return out


def prepare_samples(mesh, *, tool, samples: int = 200000, seed: int = 0, part=None) -> None:
    """Compute the judged samples (:func:`judged_samples`) that :func:`verify_program` of this
    surface, cutter, samples and seed will use, once per mesh: the planner calls it before it
    forks the workers that verify its programs, so that they share them."""
    obstacle = None if part is None else (part.V, part.F)
    _judged(np.asarray(mesh.V, np.float64), np.asarray(mesh.F, np.int64),
            np.asarray(mesh.vertex_normals, np.float64), obstacle, int(samples), seed,
            float(tool.radius_mm), float(tool.scallop_mm))


def verify_program(mesh, program, *, tool, machine, samples: int = 200000, seed: int = 0,
                   name: str = "program", part=None, **kwargs) -> VerifyResult:
    """Verify a G-code program (text, or moves already read) against a ``Mesh``.

    Parameters
    ----------
    mesh : Mesh
        The design surface as planned (part coordinates, e.g. ``surface.stl`` of a plan).
    program : str or Moves
        Program text (read with :func:`ofdpath.machine.gcode.read_program`) or an object with
        ``joints (M, 5)`` and ``rapid (M,)``.
    tool, machine, samples, seed, **kwargs
        As :func:`verify_moves`.
    name : str
        Names the program in error messages.
    part : Mesh, optional
        The whole part when ``mesh`` is a selection of its faces (``obstacle`` of
        :func:`verify_moves`).
    """
    if isinstance(program, str):
        moves = read_program(program, machine, name=name)
    else:
        moves = program
    joints = np.asarray(moves.joints, float)
    if not np.isfinite(joints).all():
        raise ProgramError(f"{name}: non-finite axis value")
    if joints.size == 0:
        raise ProgramError(f"{name}: no motion lines")
    if part is not None:
        kwargs["obstacle"] = (part.V, part.F)
    lines = getattr(moves, "line", None)
    return verify_moves(mesh.V, mesh.F, mesh.vertex_normals, joints, moves.rapid, tool=tool,
                        machine=machine, samples=samples, seed=seed, name=name,
                        lines=None if lines is None else np.asarray(lines), **kwargs)
