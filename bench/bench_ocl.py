"""Tool axis vs a 3-axis OpenCAMLib finish, verified against the same scallop bar.

Machine time (the LinuxCNC 2.9 model, eq 2.9 beside it) of every tool-axis mode on auto's
tracks, auto's own pick, and a drop-cutter zigzag made with OpenCAMLib held to the same bar.

Per surface (demo, the crown 19.stl, nefertiti.off fitted to 80 mm, a height field), all with
the defaults r 2 mm, h 0.1 mm, F0 35 mm/s:

* ``auto``: what ``pipeline.plan`` with the default config cuts (strategy and axis chosen by
  the pipeline, verified; repaired if it misses the scallop bar). The ``auto's tracks`` rows
  cut its tracks with each tool-axis mode (``bench_axis.stages_after_tracks``).
* ``OCL-x`` / ``OCL-y``: OpenCAMLib drop-cutter (``ocl.BallCutter`` d = 2 r, through
  ``ocl.PathDropCutter``) on parallel lines along x / along y over the placed part's XY
  extent (the mesh the plans are verified on), alternating direction, a point every
  ``--sampling`` mm plus adaptive midpoints where the chord would leave the drop-cutter
  surface by more than 0.004 mm. Where the ball touches nothing (outside the part's outline)
  the line is trimmed; consecutive pieces are joined as the pipeline joins tracks: a fed link
  (the straight XY segment, dropped by OCL, never below the chord) when the ends are within
  2 flat strip widths and the link path within twice that, else retract-rapid-plunge. The
  cutter-location points (tool tip, axis +Z, A = C = 0) go through our kinematics
  (``ik``, ``refine_path``), time (``timing.machining_time``, eq 2.8 and accelerations), G-code
  (``gcode.write_program``, as the pipeline writes it), the machine's time (the LinuxCNC 2.9
  model, ``controller_model.predict_time`` of the program text) and verifier (``verify.verify_program``, the same sample count and
  seed as the pipeline's). The stepover (number of lines) is bisected until the verifier
  reports the pipeline's bar (``pipeline.SCALLOP_OK_BAR`` of the reachable samples within h).
  Where no stepover meets it (samples a vertical tool never finishes: steep walls,
  undercuts), the "3-axis bar" is used: of the reachable samples, at most 1 - bar may miss h
  besides those that a fine finish (0.25 flat strip widths) misses too; the rows say so.

Run: .venv/bin/python bench/bench_ocl.py [--only demo|19|nefertiti|hf] [--samples 200000]
Needs the ``bench`` extra (``pip install opencamlib==2023.1.11``). Progress goes to stderr.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from ofdpath.field.ofd import flat_strip_width

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_axis import stages_after_tracks  # noqa: E402

# The shared meshes: $OFDPATH_DATA, else shared/data beside the repository.
DATA = Path(os.environ.get("OFDPATH_DATA",
                          Path(__file__).resolve().parents[2] / "shared" / "data"))
FINE_STRIP_FACTOR = 0.25  # the finest stepover tried, in flat strip widths sqrt(8 h r)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- surfaces

def height_field_fn(x, y):
    return 8.0 * np.sin(x / 9.0) * np.cos(y / 13.0) + 0.002 * (x - 50.0) ** 2


def surfaces(only: str | None):
    from ofdpath.surface.intake import from_arrays, load_mesh
    from ofdpath.surface.builtin import demo_surface, height_field

    if only in (None, "demo"):
        V, F = demo_surface()
        yield "demo", from_arrays(V, F, name="demo")
    for key, fname, kw in (("19", "19.stl", {}), ("nefertiti", "nefertiti.off", {"fit_mm": 80.0})):
        if only in (None, key):
            if (DATA / fname).exists():
                yield key, load_mesh(DATA / fname, **kw)
            else:
                _log(f"skipped {fname}: not in {DATA} (set OFDPATH_DATA)")
    if only in (None, "hf"):
        V, F = height_field(height_field_fn, (0.0, 100.0), (0.0, 100.0), 201, 201)
        yield "hf", from_arrays(V, F, name="height-field")


# --------------------------------------------------------------------------- OpenCAMLib

class TiledDropCutter:
    """OpenCAMLib drop-cutter on arbitrary XY points, the mesh split into XY tiles.

    The cost per point of OCL's batch drop-cutter grows with the number of triangles of the
    surface it is given (this build: ~12 ms per point on 80 000 triangles), so every tile of
    the XY plane gets its own ``STLSurf`` holding exactly the triangles whose XY box meets the
    tile grown by the ball radius: every triangle under the cutter of a point of the tile is
    in it, and the result is the same as on the whole mesh. Each tile keeps an
    ``ocl.PathDropCutter`` (its kd-tree is built once); a batch of points is given to it as a
    path of lines from point 2i to point 2i+1 with a sampling longer than any line, so that
    exactly the given points are dropped (in order).
    """

    def __init__(self, V, F, radius_mm: float, *, points_per_mm2: float):
        import opencamlib as ocl

        self.ocl = ocl
        self.T = np.asarray(V, float)[np.asarray(F)]
        self.r = float(radius_mm)
        self.cutter = ocl.BallCutter(2.0 * self.r, 30.0)
        self.lo = self.T[:, :, :2].min(axis=1)
        self.hi = self.T[:, :, :2].max(axis=1)
        self.origin = self.lo.min(axis=0) - self.r
        ext = np.ptp(np.concatenate([self.lo, self.hi]), axis=0) + 2 * self.r
        rho = len(self.T) / max(float(ext[0] * ext[1]), 1e-9)  # triangles per mm² in XY
        # Measured cost model of this build: ~0.15 µs per point and triangle of its tile,
        # ~0.3 ms per tile and batch.
        t = np.linspace(0.5, 10.0, 96)
        cost = points_per_mm2 * 0.15e-6 * (t + 2 * self.r) ** 2 * rho + 0.3e-3 / t ** 2
        self.tile = float(t[np.argmin(cost)])
        self.zfloor = float(self.T[:, :, 2].min()) - self.r - 10.0
        self._pdc: dict[int, object] = {}
        self.n_cols = int(np.ceil((ext[1] + 2 * self.tile) / self.tile)) + 2
        self.points = 0
        self.seconds = 0.0

    def _cutter(self, key: int):
        pdc = self._pdc.get(key)
        if pdc is None:
            ocl = self.ocl
            i, j = divmod(key, self.n_cols)
            x0 = self.origin[0] + i * self.tile - self.r - 1e-6
            y0 = self.origin[1] + j * self.tile - self.r - 1e-6
            x1, y1 = x0 + self.tile + 2 * self.r + 2e-6, y0 + self.tile + 2 * self.r + 2e-6
            sel = np.flatnonzero((self.hi[:, 0] >= x0) & (self.lo[:, 0] <= x1)
                                 & (self.hi[:, 1] >= y0) & (self.lo[:, 1] <= y1))
            if not len(sel):  # nothing under any cutter of this tile (OCL's kd-tree needs one)
                self._pdc[key] = (None, None)
                return None
            s = ocl.STLSurf()
            P, Tr = ocl.Point, ocl.Triangle
            for a, b, c in self.T[sel].tolist():
                s.addTriangle(Tr(P(*a), P(*b), P(*c)))
            pdc = ocl.PathDropCutter()
            pdc.setSTL(s)
            pdc.setCutter(self.cutter)
            pdc.setZ(self.zfloor)
            pdc.setSampling(1e9)
            self._pdc[key] = (pdc, s)  # the surface must outlive the cutter
        return self._pdc[key][0]

    def drop(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """Tool-tip z of the ball dropped onto the mesh at every ``xy (n, 2)``, and whether it
        touched anything (False: no triangle under the cutter, z is meaningless)."""
        ocl = self.ocl
        t0 = time.perf_counter()
        xy = np.asarray(xy, float).reshape(-1, 2)
        z = np.full(len(xy), self.zfloor)
        if len(xy):
            ij = np.floor((xy - self.origin) / self.tile).astype(np.int64)
            key = ij[:, 0] * self.n_cols + ij[:, 1]
            order = np.argsort(key, kind="stable")
            ks = key[order]
            starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
            ends = np.r_[starts[1:], len(ks)]
            Pt, Ln = ocl.Point, ocl.Line
            for a, b in zip(starts, ends):
                idx = order[a:b]
                pdc = self._cutter(int(ks[a]))
                if pdc is None:
                    continue
                q = xy[idx].tolist()
                if len(q) % 2:
                    q.append(q[-1])
                path = ocl.Path()
                for (ax, ay), (bx, by) in zip(q[0::2], q[1::2]):
                    path.append(Ln(Pt(ax, ay, 0.0), Pt(bx, by, 0.0)))
                pdc.setPath(path)
                pdc.run()
                cl = pdc.getCLPoints()
                z[idx] = [p.z for p in cl[: len(idx)]]
        self.points += len(xy)
        self.seconds += time.perf_counter() - t0
        return z, z > self.zfloor + 1e-6


def refine_chords(dropper: TiledDropCutter, P, key, link, *, tol_mm: float, min_step_mm: float,
                  rounds: int = 6):
    """Adaptive sampling along the pieces (as OCL's AdaptivePathDropCutter subdivides): where
    the chord between two tool tips can leave the drop-cutter surface by more than ``tol_mm``
    (estimated from the second difference of z, then measured at the inserted midpoint), the
    midpoint is dropped and inserted, halves again while they deviate, down to
    ``min_step_mm``. Returns the refined ``P, key, link`` (inserted points cut, link 0)."""
    inner = np.zeros(len(P), bool)  # segment i -> i+1 lies inside a piece
    inner[:-1] = link[1:] == 0
    d2 = np.zeros(len(P))
    mid = inner[:-1] & inner[1:]  # point i+1 has both neighbours on its piece
    d2[1:-1][mid[: len(P) - 2]] = np.abs(P[:-2, 2] - 2 * P[1:-1, 2] + P[2:, 2])[mid[: len(P) - 2]]
    est = np.maximum(d2, np.r_[d2[1:], 0.0]) / 8.0  # chord error of segment i -> i+1
    seg = np.flatnonzero(inner & (est > tol_mm))
    A, B = P[seg], P[seg + 1]
    ka, kb = key[seg], key[seg + 1]
    new_p, new_k = [], []
    for _ in range(rounds):
        if not len(A):
            break
        M = 0.5 * (A + B)
        zm, touch = dropper.drop(M[:, :2])
        dev = np.where(touch, zm - M[:, 2], 0.0)
        M[:, 2] = np.where(touch, zm, M[:, 2])
        km = 0.5 * (ka + kb)
        ins = touch & (np.abs(dev) > 0.25 * tol_mm)
        new_p.append(M[ins])
        new_k.append(km[ins])
        # Halves of the segments that deviated go on while longer than the minimum step.
        go = ins & (np.abs(dev) > tol_mm) & (0.5 * np.linalg.norm(B[:, :2] - A[:, :2], axis=1) > min_step_mm)
        A, B, ka, kb = (np.concatenate([A[go], M[go]]), np.concatenate([M[go], B[go]]),
                        np.concatenate([ka[go], km[go]]), np.concatenate([km[go], kb[go]]))
    if new_p:
        P = np.concatenate([P] + new_p)
        key = np.concatenate([key] + new_k)
        link = np.concatenate([link, np.zeros(sum(len(k) for k in new_k), np.int8)])
        o = np.argsort(key, kind="stable")
        P, key, link = P[o], key[o], link[o]
    return P, key, link


def zigzag_cl(dropper: TiledDropCutter, bbox, *, along: str, n_lines: int, step_mm: float,
              link_max_mm: float, tol_mm: float = 0.004):
    """Drop-cutter zigzag over an XY box: tool tips (n, 3) in cut order and link codes.

    Lines of constant y (``along="x"``) or x, ``n_lines`` of them from one side of the box to
    the other, every other one reversed; points every ``step_mm`` or less, refined where the
    chord would leave the drop-cutter surface (:func:`refine_chords`). Runs of points where
    the ball touches the part are the pieces; the pipeline's link rule joins them.
    """
    (x0, y0), (x1, y1) = bbox
    a0, a1, c0, c1 = (x0, x1, y0, y1) if along == "x" else (y0, y1, x0, x1)
    m = int(np.ceil((a1 - a0) / step_mm))
    a = np.linspace(a0, a1, m + 1)
    c = np.linspace(c0, c1, n_lines)
    A = np.tile(a, (n_lines, 1))
    A[1::2] = A[1::2, ::-1]  # alternating direction
    C = np.repeat(c[:, None], m + 1, axis=1)
    row = np.repeat(np.arange(n_lines), m + 1)
    xy = np.column_stack([A.ravel(), C.ravel()] if along == "x" else [C.ravel(), A.ravel()])
    z, touch = dropper.drop(xy)
    keep = np.flatnonzero(touch)
    if not len(keep):
        return np.zeros((0, 3)), np.zeros(0, np.int8), 0
    P = np.column_stack([xy[keep], z[keep]])
    key = keep.astype(float)
    link = np.zeros(len(keep), np.int8)
    # A new piece where the row changes or the ball lifted off the part in between.
    brk = np.flatnonzero((row[keep][1:] != row[keep][:-1]) | (keep[1:] != keep[:-1] + 1)) + 1
    link[0] = 2
    link[brk] = 2
    P, key, link = refine_chords(dropper, P, key, link, tol_mm=tol_mm, min_step_mm=step_mm / 32)
    brk = np.flatnonzero(link == 2)[1:]
    ins_key, ins_pts = [], []
    if len(brk):
        pa, pb = P[brk - 1], P[brk]
        gap = np.linalg.norm(pb - pa, axis=1)
        near = np.flatnonzero(gap <= link_max_mm)
        if len(near):
            # The link path: the straight XY segment, ball dropped on it by OCL (never below
            # the chord between the two ends, so over air it stays a straight feed).
            dxy = np.linalg.norm(pb[near, :2] - pa[near, :2], axis=1)
            k = np.maximum(np.ceil(dxy / step_mm).astype(np.int64) - 1, 0)
            owner = np.repeat(np.arange(len(near)), k)
            starts = np.cumsum(k) - k
            f = (np.arange(len(owner)) - starts[owner] + 1) / (k[owner] + 1)
            q = pa[near][owner] + f[:, None] * (pb[near][owner] - pa[near][owner])
            zq, tq = dropper.drop(q[:, :2])
            q[:, 2] = np.where(tq, np.maximum(q[:, 2], zq), q[:, 2])
            # Path length of every link: a -> samples -> b.
            pts = np.concatenate([pa[near], q, pb[near]])
            own = np.concatenate([np.arange(len(near)), owner, np.arange(len(near))])
            pos = np.concatenate([np.zeros(len(near)), f, np.ones(len(near))])
            o = np.lexsort((pos, own))
            seg = np.linalg.norm(np.diff(pts[o], axis=0), axis=1)
            same = own[o][1:] == own[o][:-1]
            length = np.bincount(own[o][1:][same], seg[same], minlength=len(near))
            fed = length <= 2.0 * link_max_mm
            link[brk[near[fed]]] = 1
            take = fed[owner]
            kb_, ka_ = key[brk[near]], key[brk[near] - 1]
            ins_key.append(ka_[owner[take]] + f[take] * (kb_ - ka_)[owner[take]])
            ins_pts.append(q[take])
    if ins_key:
        keys = np.concatenate([key] + ins_key)
        allp = np.concatenate([P] + ins_pts)
        alll = np.concatenate([link, np.ones(sum(len(k) for k in ins_key), np.int8)])
        o = np.argsort(keys, kind="stable")
        P, link = allp[o], alll[o]
    return P, link, int(len(brk))


# --------------------------------------------------------------------------- our stages

def _vertex_normal_at(mesh, face, point):
    """Vertex normals of ``mesh`` interpolated at points on faces (barycentric)."""
    V, F, N = mesh.V, mesh.F, mesh.vertex_normals
    a, b, c = V[F[face, 0]], V[F[face, 1]], V[F[face, 2]]
    v0, v1, v2 = b - a, c - a, point - a
    d00, d01, d11 = np.sum(v0 * v0, 1), np.sum(v0 * v1, 1), np.sum(v1 * v1, 1)
    d20, d21 = np.sum(v2 * v0, 1), np.sum(v2 * v1, 1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-300)
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    w0 = 1.0 - w1 - w2
    n = w0[:, None] * N[F[face, 0]] + w1[:, None] * N[F[face, 1]] + w2[:, None] * N[F[face, 2]]
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def realise_cl(res, tip, link, *, samples: int, verify: bool = True) -> dict:
    """A 3-axis program from tool tips (axis +Z) through our kinematics, time, G-code and
    verifier, as ``pipeline.realise`` does after the cutter-location stage."""
    from ofdpath.machine.controller_model import predict_time
    from ofdpath.machine.gcode import retract_heights, write_program
    from ofdpath.machine.ik import ik, top_z
    from ofdpath.machine.refine import refine_path
    from ofdpath.machine.timing import machining_time
    from ofdpath.check.verify import verify_program
    from ofdpath.plan.realise import RETRACT_CLEARANCE_MM, program_feeds

    config, machine, mesh = res.config, res.machine, res.mesh
    tool = config.tool
    r = tool.radius_mm
    axis = np.tile([0.0, 0.0, 1.0], (len(tip), 1))
    centre = tip + r * axis
    # The contact: the closest point of the surface to the ball centre (as for every lifted
    # or inserted point of the pipeline); "lift": how far the centre is from contact + r n.
    _, face, cc = res.distance.closest(centre)
    n_s = _vertex_normal_at(mesh, face, cc)
    lift_mm = np.linalg.norm(centre - (cc + r * n_s), axis=1)
    joints = ik(machine, tip, axis, tool_radius_mm=r, axis_tol_deg=config.axis_tol_deg, link=link)
    ref = refine_path(machine, joints, link, tool_radius_mm=r, centres=centre, tol_mm=config.kin_tol_mm)
    joints = ref.joints
    cc, centre, lift_mm, link = ref.take(cc), ref.take(centre), ref.take(lift_mm), ref.take_link(link)
    pivot = np.asarray(machine.pivot_offset_mm, float)
    safe_z = float(np.linalg.norm(mesh.V - pivot, axis=1).max() + pivot[2]) + 2 * r + 2.0 + 10.0
    # Retracts as the pipeline's where the table does not turn: up until the tip clears the
    # part's top by r + the clearance.
    clear_z = np.full(len(joints), safe_z)
    rets = np.flatnonzero(link == 2)
    if len(rets):
        clear_z[rets] = top_z(machine, mesh.V, joints[rets]) + r + RETRACT_CLEARANCE_MM
    retract_z = retract_heights(joints, link, safe_z, clear_z)
    # l_k as pipeline.realise: CC path, or the ball-centre step where the ball rides off
    # its contact (groove rims, edges).
    l_cc = np.linalg.norm(np.diff(cc, axis=0), axis=1)
    l_c = np.linalg.norm(np.diff(centre, axis=0), axis=1)
    big = lift_mm > 0.05 * r
    length = np.where(big[1:] | big[:-1] | (l_cc <= 0.05 * l_c), l_c, l_cc)
    timing = machining_time(machine, cc, joints, tool.feed_mm_s, link, safe_z_mm=safe_z,
                            length_mm=length, retract_z_mm=retract_z)
    # The program as the pipeline writes it (feed words, G64 P from --kin-tol, retract
    # heights), timed on the LinuxCNC 2.9 model like every program of the pipeline.
    feed_in, duration = program_feeds(timing, tool.feed_mm_s)
    text = write_program(joints, feed_in, link, machine=machine, safe_z_mm=safe_z,
                         feed_mode=config.feed_mode, duration_s=duration,
                         blend_tol_mm=config.kin_tol_mm, clear_z_mm=clear_z,
                         comments=["ofdpath bench_ocl: OpenCAMLib drop-cutter zigzag, 3-axis"])
    out = {"n_cc": int(len(joints)), "length_mm": timing.length_mm,
           "time_s": float(predict_time(text, machine).time_s), "time_eq29_s": timing.time_s,
           "time_accel_s": timing.time_accel_s, "retracts": int(np.sum(link == 2)),
           "max_abs_a_deg": float(np.abs(joints[:, 3]).max()),
           "max_abs_c_deg": float(np.abs(joints[:, 4]).max()), "centre": centre}
    if verify:
        out["verify"] = verify_program(mesh, text, tool=tool, machine=machine, samples=samples,
                                       seed=config.seed)
    return out


def _figures(v) -> dict:
    return {"max_scallop_mm": v.max_scallop_mm, "scallop_ok": v.scallop_ok_fraction,
            "max_gouge_mm": v.max_gouge_mm, "reachable": v.reachable_fraction,
            "uncut": v.uncut_fraction}


# --------------------------------------------------------------------------- stepover search

def ocl_finish(res, dropper, *, along: str, samples: int, step_mm: float, max_evals: int = 9,
               rel_tol: float = 0.02) -> dict:
    """The coarsest drop-cutter zigzag (fewest lines) whose verification meets the bar."""
    from ofdpath.check.verify import SCALLOP_OK_BAR

    tool = res.config.tool
    h = tool.scallop_mm
    w0 = flat_strip_width(tool)
    lo, hi = res.mesh.V[:, :2].min(axis=0), res.mesh.V[:, :2].max(axis=0)
    width = float((hi - lo)[1] if along == "x" else (hi - lo)[0])

    def lines_for(s):
        return max(2, int(np.ceil(width / s - 1e-9)) + 1)

    evals: dict[int, dict] = {}
    fine_set = None  # samples a fine 3-axis finish does finish (None: the verifier's own bar)

    def run(k):
        if k not in evals:
            t0 = time.perf_counter()
            tip, link, _ = zigzag_cl(dropper, (lo, hi), along=along, n_lines=k, step_mm=step_mm,
                                     link_max_mm=2.0 * w0)
            prog = realise_cl(res, tip, link, samples=samples)
            prog["stepover_mm"] = width / (k - 1)
            prog["lines"] = k
            evals[k] = prog
            v = prog["verify"]
            _log(f"    OCL-{along}: {k} lines, stepover {width / (k - 1):.4f} mm: "
                 f"ok {100 * v.scallop_ok_fraction:.3f} %, max scallop {v.max_scallop_mm:.3f}, "
                 f"uncut {100 * v.uncut_fraction:.2f} %, {prog['time_s']:.1f} s "
                 f"({time.perf_counter() - t0:.1f} s wall)")
        return evals[k]

    def residual_set(v):
        return (v.reachable & v.counted) if fine_set is None else fine_set

    def ok_of(k):
        """The verifier's scallop-ok fraction; with the 3-axis bar, 1 minus the share of the
        reachable samples that the fine finish finishes and this one does not (so that, as
        for the pipeline, 1 - bar of the reachable samples may miss h on top of what no
        3-axis finish reaches)."""
        v = run(k)["verify"]
        if fine_set is None:
            return v.scallop_ok_fraction
        n_rc = max(int((v.reachable & v.counted).sum()), 1)
        return 1.0 - float(np.count_nonzero(v.residual[fine_set] > h + 1e-9) / n_rc)

    def predict(k):
        """Lines for the stepover at which the bar quantile of the residuals would be h
        (scallop ~ stepover²), or None where too many samples are uncut to tell."""
        e = run(k)
        v = e["verify"]
        res_s = np.sort(v.residual[residual_set(v)])
        if not len(res_s):
            return None
        # The residual that the bar lets (1 - bar) x (reachable samples) exceed.
        miss = (1.0 - SCALLOP_OK_BAR) * int((v.reachable & v.counted).sum())
        q = res_s[max(0, min(len(res_s) - 1, int(math.floor(len(res_s) - miss))))]
        if not np.isfinite(q) or q <= 0:
            return None
        s = e["stepover_mm"] * min(max(math.sqrt(h / q), 0.5), 2.0)
        return lines_for(s)

    def bracket():
        passing = [k for k in evals if ok_of(k) >= SCALLOP_OK_BAR]
        k_pass = min(passing) if passing else None
        failing = [k for k in evals if ok_of(k) < SCALLOP_OK_BAR and (k_pass is None or k < k_pass)]
        return k_pass, (max(failing) if failing else None)

    k_fine = lines_for(FINE_STRIP_FACTOR * w0)
    k: int | None = lines_for(w0)
    while True:
        if k is not None:
            run(k)
        k_pass, k_fail = bracket()
        k = None
        if len(evals) >= max_evals:
            break
        if k_pass is None:  # everything tried so far misses the bar: more lines
            nxt = predict(k_fail)
            if nxt is None or nxt >= k_fine:
                if k_fine not in evals:
                    k = k_fine
                elif fine_set is None:
                    # Even the fine finish misses it: the bar on what a 3-axis finish finishes.
                    v = run(k_fine)["verify"]
                    fine_set = v.reachable & v.counted & (v.residual <= h + 1e-9)
                else:
                    break
                continue
            k = max(nxt, k_fail + max(1, int(0.1 * k_fail)))
            continue
        if k_fail is None:  # everything tried so far meets the bar: fewer lines
            nxt = predict(k_pass)
            if nxt is None or nxt >= k_pass:
                nxt = int(k_pass / 1.1)
            nxt = max(2, min(nxt, k_pass - 1))
            if nxt in evals or nxt == k_pass:
                break
            k = nxt
            continue
        if k_pass - k_fail <= max(1, int(rel_tol * k_pass)):
            break
        k = (k_fail + k_pass + 1) // 2  # bisection
        if k in evals:
            break
    k_pass, _ = bracket()
    if k_pass is None:  # out of evaluations: the finest run made
        k_pass = max(evals)
    out = dict(evals[k_pass])
    out["evals"] = len(evals)
    out["bar_on_3axis"] = fine_set is not None
    out["finishable"] = (float(fine_set.sum() / max((out["verify"].reachable & out["verify"].counted).sum(), 1))
                         if fine_set is not None else None)
    out["ok_bar_set"] = ok_of(k_pass)
    return out


def holder_collisions(res, centre) -> int:
    """Points of a vertical-axis program whose shank or holder meets the part (our ray-cast
    check of the tool-axis stage); drop-cutter only looks at the ball."""
    from ofdpath.machine.axis import Clearance

    axis = np.tile([0.0, 0.0, 1.0], (len(centre), 1))
    return int(Clearance(res.mesh.V, res.mesh.F, res.config.tool).collides(centre, axis).sum())


# --------------------------------------------------------------------------- table

COLS = ("row", "axis", "stepover mm", "n points", "length mm", "time s (LinuxCNC model)",
        "time s (eq 2.9)", "time s (accel)", "max scallop mm", "scallop ok %", "max gouge mm", "reachable %",
        "uncut %")


def _fmt_row(cells: dict) -> str:
    def f(c, v):
        if v is None or v == "":
            return "–"
        if isinstance(v, str):
            return v
        if c in ("scallop ok %", "reachable %", "uncut %"):
            return f"{100 * v:.2f}"
        if c in ("max scallop mm", "max gouge mm"):
            return f"{v:.3f}"
        if c == "stepover mm":
            return f"{v:.3f}"
        if c in ("n points",):
            return str(int(v))
        return f"{v:.1f}"

    return "| " + " | ".join(f(c, cells.get(c)) for c in COLS) + " |"


def bench_surface(name: str, mesh, *, samples: int, sampling: float | None) -> dict:
    from ofdpath.config import PlanConfig, ToolConfig
    from ofdpath.machine.axis import AXIS_MODES
    from ofdpath.check.verify import GOUGE_BAR_MM, SCALLOP_OK_BAR
    from ofdpath.machine.controller_model import predict_time
    from ofdpath.plan import plan
    t_start = time.perf_counter()
    tool = ToolConfig()  # r 2 mm, h 0.1 mm, F0 35 mm/s
    # auto's pick: plan() in full with the default config (verification, repair or widening).
    auto = plan(mesh, PlanConfig(tool=tool, verify_samples=samples))
    t_auto = time.perf_counter() - t_start
    rows = [{"row": f"auto ({auto.program.strategy})", "axis": auto.program.axes.mode, "n points": len(auto.program.cc),
             "length mm": auto.program.timing.length_mm,
             "time s (LinuxCNC model)": auto.program.controller.time_s,
             "time s (eq 2.9)": auto.program.timing.time_s,
             "time s (accel)": auto.program.timing.time_accel_s,
             **_named(_figures(auto.program.verify))}]
    _log(f"  {name}: auto = {auto.program.strategy} / {auto.program.axes.mode}, "
         f"{auto.program.controller.time_s:.1f} s (model), {auto.program.timing.time_s:.1f} s (eq 2.9) "
         f"({t_auto:.1f} s wall)")
    for mode in AXIS_MODES:
        t0 = time.perf_counter()
        fig = stages_after_tracks(auto, mode, samples=samples)
        rows.append({"row": f"auto's tracks ({auto.program.strategy})", "axis": mode,
                     "n points": fig["n_cc"], "length mm": fig["length_mm"],
                     "time s (LinuxCNC model)": predict_time(fig["program"], auto.analysis.machine).time_s,
                     "time s (eq 2.9)": fig["time_s"], "time s (accel)": fig["time_accel_s"],
                     **_named({k: fig[k] for k in ("max_scallop_mm", "scallop_ok", "max_gouge_mm",
                                                   "reachable")}),
                     "uncut %": fig["uncut"]})
        _log(f"  {name}: {mode} {rows[-1]['time s (LinuxCNC model)']:.1f} s (model), "
             f"{fig['time_s']:.1f} s (eq 2.9) ({time.perf_counter() - t0:.1f} s wall)")
    t_modes = time.perf_counter() - t_start - t_auto

    # OpenCAMLib on the placed mesh the plans were made and are verified on.
    t0 = time.perf_counter()
    step = sampling if sampling is not None else 0.2
    dropper = TiledDropCutter(auto.analysis.mesh.V, auto.analysis.mesh.F, tool.radius_mm,
                              points_per_mm2=1.0 / (flat_strip_width(tool) * step))
    ocl_rows = {}
    notes = []
    for along in ("x", "y"):
        o = ocl_finish(auto.analysis, dropper, along=along, samples=samples, step_mm=step)
        vv = o["verify"]
        ocl_rows[along] = o
        coll = holder_collisions(auto.analysis, o["centre"])
        label = f"OCL-{along}" + (" (3-axis bar)" if o["bar_on_3axis"] else "")
        rows.append({"row": label, "axis": "3-axis (A=C=0)", "stepover mm": o["stepover_mm"],
                     "n points": o["n_cc"], "length mm": o["length_mm"],
                     "time s (LinuxCNC model)": o["time_s"],
                     "time s (eq 2.9)": o["time_eq29_s"], "time s (accel)": o["time_accel_s"],
                     **_named(_figures(vv))})
        # Sanity: drop-cutter never gouges; the program has points and never tilts.
        assert o["n_cc"] > 0, f"{name} OCL-{along}: empty program"
        if vv.max_gouge_mm > GOUGE_BAR_MM or o["max_abs_a_deg"] > 1e-6 or o["max_abs_c_deg"] > 1e-6:
            print(f"WARNING: {name} OCL-{along}: max gouge {vv.max_gouge_mm:.4f} mm "
                  f"(bar {GOUGE_BAR_MM} mm), |A| max {o['max_abs_a_deg']:.2g}, "
                  f"|C| max {o['max_abs_c_deg']:.2g} deg")
        sane = (o["n_cc"] > 0 and vv.max_gouge_mm <= GOUGE_BAR_MM and o["max_abs_a_deg"] <= 1e-6
                and o["max_abs_c_deg"] <= 1e-6)
        note = (f"OCL-{along}: {o['lines']} lines, sampling {step:g} mm, {o['retracts']} retracts, "
                f"{o['evals']} stepovers verified; ")
        if o["bar_on_3axis"]:
            note += (f"no stepover reaches {100 * SCALLOP_OK_BAR:.1f} % of the reachable samples "
                     f"(a {FINE_STRIP_FACTOR:g}-strip-width 3-axis finish finishes "
                     f"{100 * o['finishable']:.1f} % of them): 3-axis bar, at most "
                     f"{100 * (1 - SCALLOP_OK_BAR):.1f} % of the reachable samples missed "
                     f"beyond those ({100 * (1 - o['ok_bar_set']):.2f} % missed); ")
        note += (f"shank/holder would hit the part at {coll} of {o['n_cc']} points (not removed); "
                 f"sanity (points > 0, gouge <= {GOUGE_BAR_MM:g} mm, A = C = 0): "
                 + ("ok" if sane else "FAILED"))
        notes.append(note)
    best = min(ocl_rows, key=lambda a: ocl_rows[a]["time_s"])
    for r in rows:
        if r["row"].startswith(f"OCL-{best}"):
            r["row"] += " ◀"
    t_ocl = time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    print(f"\n## {name}: {len(mesh.V)} vertices, {len(mesh.F)} faces, "
          f"{auto.analysis.mesh.area_mm2:.0f} mm², bbox {np.round(auto.analysis.mesh.bbox_mm, 1).tolist()} mm; "
          f"r {tool.radius_mm:g} mm, h {tool.scallop_mm:g} mm, F0 {tool.feed_mm_s:g} mm/s, "
          f"{samples} verification samples\n")
    print("| " + " | ".join(COLS) + " |")
    print("|" + "---|" * len(COLS))
    for r in rows:
        print(_fmt_row(r))
    print()
    for n in notes:
        print(f"- {n}")
    t_best = ocl_rows[best]["time_s"]
    print(f"- auto / best OCL (OCL-{best}, by the machine's time): "
          f"{auto.program.controller.time_s / t_best:.3f} (LinuxCNC model), "
          f"{auto.program.timing.time_s / ocl_rows[best]['time_eq29_s']:.3f} (eq 2.9), "
          f"{auto.program.timing.time_accel_s / ocl_rows[best]['time_accel_s']:.3f} (accel)")
    print(f"- wall: auto {t_auto:.1f} s, axis modes {t_modes:.1f} s, OCL {t_ocl:.1f} s "
          f"(drop-cutter {dropper.seconds:.1f} s for {dropper.points} points, tile "
          f"{dropper.tile:.2f} mm), total {wall:.1f} s")
    sys.stdout.flush()
    return {"wall_s": wall}


def _named(fig: dict) -> dict:
    names = {"max_scallop_mm": "max scallop mm", "scallop_ok": "scallop ok %",
             "max_gouge_mm": "max gouge mm", "reachable": "reachable %", "uncut": "uncut %"}
    return {names[k]: v for k, v in fig.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("demo", "19", "nefertiti", "hf"), default=None)
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--sampling", type=float, default=0.2,
                    help="OCL point spacing along a line before the adaptive refinement, mm")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    for name, mesh in surfaces(args.only):
        bench_surface(name, mesh, samples=args.samples, sampling=args.sampling)
    print(f"\nwall {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
