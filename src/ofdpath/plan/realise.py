"""Realise a toolpath: tool axes -> cutter location -> kinematics -> time -> G-code
-> the controller's time (-> verification). The one place where a :class:`Toolpath` becomes a
:class:`Program`; every strategy, baseline and repair goes through it, so programs differ only
in their tracks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ofdpath.check.verify import subdivide_moves, verify_program
from ofdpath.errors import ConfigError, MachineError
from ofdpath.geom import barycentric, unit
from ofdpath.machine.axis import (AxisConfig, Clearance, fixed_cutter_axes, lean_directions,
                                  inclined_axes, tool_axes)
from ofdpath.machine.cutter import (RAPID_CLEARANCE_MM, clear_retracts, lift_clear, ray_clear,
                                    refine_segments, retract_ends)
from ofdpath.machine.controller_model import predict_time
from ofdpath.machine.dropcutter import axial_lift, drop_clear, refine_drop
from ofdpath.machine.gcode import retract_heights, write_program
from ofdpath.machine.ik import fk, ik, machine_coords, tool_axis, top_z_over_turns
from ofdpath.machine.refine import Refined, refine_path
from ofdpath.machine.shape import AXIS_HOLD_DEG, held_lead_margin, lead_for, tip_from_contact
from ofdpath.machine.stepped import hold_rotaries
from ofdpath.machine.timing import Timing, machining_time
from ofdpath.paths.toolpath import Toolpath
from ofdpath.surface.proximity import support_points
from ofdpath.surface.curvature import interpolate
from ofdpath.plan.products import Analysis, Program
from ofdpath.plan.stages import StageTimer

__all__ = ["realise", "verified", "program_feeds", "clear_motion", "RETRACT_CLEARANCE_MM"]

#: Where the table stands still over a retract, the tool tip clears the part's top in its pose
#: by this much plus the ball's radius (mm).
RETRACT_CLEARANCE_MM = 2.0


def program_feeds(timing: Timing, f0_mm_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The feed and the planned duration of the move into every point, (N,) each, for
    :func:`ofdpath.machine.gcode.write_program`.

    Every fed move's F word is written from its planned (eq 2.8) duration, so that the
    controller's rate gives that time. The feed serves only where a duration cannot: a move
    with no travel at all and a turn in place (no contact travel, so eq 2.8's feed is 0) keep
    F0, never a zero feed.
    """
    still = timing.segment_time_s <= 0
    turn = ~(timing.feed_mm_s > 0)
    feed_in = np.concatenate([[f0_mm_s], np.where(still | turn, f0_mm_s, timing.feed_mm_s)])
    duration = np.concatenate([[1.0], np.where(still, 1.0, timing.segment_time_s)])
    return feed_in, duration


#: Sub-positions of the joint-linear motion of a flat or bull-nose cutter tested against the
#: part (mm: half the verifier's gouge spacing, whose probes fall anywhere along a move; at
#: 0.5 mm nefertiti's face with a bullnose:5:1 kept dips of 0.010 mm between probes), and the
#: depth from which one becomes a program point.
MOTION_PROBE_MM = 0.25
MOTION_LIFT_MM = 0.003


def clear_motion(tool, mesh, machine, ref: Refined, link: np.ndarray, *, reach_mm: float,
                  rounds: int = 4) -> Refined:
    """The controller moves every joint linearly between two program points; the corner of a
    flat or bull-nose cutter, off the axis, then swings on curves of its own where the axis
    turns (the kinematic refinement keeps only the core's centre on the chord). The motion is
    probed every :data:`MOTION_PROBE_MM` as the verifier probes it; where a probe cuts into
    the part by more than :data:`MOTION_LIFT_MM` the deepest probe of the move becomes a
    program point, lifted clear along its axis (and points the refinement inserted are
    lifted the same way)."""
    J, index, frac = ref.joints.copy(), ref.index.copy(), ref.frac.copy()
    R = tool.radius_mm
    # The refinement's own points first.
    idx = np.flatnonzero(frac < 1.0)
    if len(idx):
        tip, ax = fk(machine, J[idx])
        lift = axial_lift(tool, mesh.V, mesh.F, tip, ax, reach_mm=reach_mm, least_mm=0.001)
        up = np.isfinite(lift) & (lift > 0.001)
        J[idx[up], :3] = machine_coords(machine, tip[up] + lift[up, None] * ax[up], J[idx[up]])
    # Only the moves a round made are probed in the next (the others have the same ends).
    fresh = np.ones(len(J), bool)
    for _ in range(rounds):
        lk = np.asarray(link)[index].copy()
        lk[frac < 1.0] = 0
        seg = np.flatnonzero((lk[1:] != 2) & fresh[1:])   # move seg -> seg + 1 is fed
        if not len(seg):
            break
        # Every move probed at least at its middle: a move shorter than MOTION_PROBE_MM
        # has no other inner point, and the verifier's probes fall anywhere along it (on
        # nefertiti's face a 0.49 mm move of a bullnose:5:1 dipped 0.010 mm unprobed).
        move, Js = subdivide_moves(machine, J[seg], J[seg + 1], radius_mm=R, tol_mm=0.002,
                                   max_piece_mm=MOTION_PROBE_MM, min_steps=2)
        inner = np.concatenate([[False], move[1:] == move[:-1]]) & \
            np.concatenate([move[1:] == move[:-1], [False]])
        if not inner.any():
            break
        tip, ax = fk(machine, Js[inner])
        # Only probes deeper than MOTION_LIFT_MM are acted on (the deepest of each move).
        lift = axial_lift(tool, mesh.V, mesh.F, tip, ax, reach_mm=reach_mm,
                          least_mm=MOTION_LIFT_MM)
        lift = np.where(np.isfinite(lift), lift, -np.inf)
        mv = move[inner]
        worst = np.full(len(seg), -np.inf)
        np.maximum.at(worst, mv, lift)
        bad = np.flatnonzero(worst > MOTION_LIFT_MM)
        if not len(bad):
            break
        # The deepest probe of each bad move, lifted.
        pick = np.flatnonzero((lift == worst[mv]) & (worst[mv] > MOTION_LIFT_MM))
        _, first = np.unique(mv[pick], return_index=True)
        pick = pick[first]
        k = seg[mv[pick]]
        inner_idx = np.flatnonzero(inner)[pick]
        # Fraction of the sub-point along its move.
        start = np.searchsorted(move, mv[pick], side="left")
        end = np.searchsorted(move, mv[pick], side="right") - 1
        s = (inner_idx - start) / np.maximum(end - start, 1)
        newJ = Js[inner_idx].copy()
        newJ[:, :3] = machine_coords(machine, tip[pick] + lift[pick, None] * ax[pick], newJ)
        f0 = np.where(index[k] == index[k + 1], frac[k], 0.0)
        new_frac = f0 + s * (frac[k + 1] - f0)
        new_index = index[k + 1]
        key = np.concatenate([np.arange(len(J), dtype=float), k + s])
        order = np.argsort(key, kind="stable")
        J = np.concatenate([J, newJ])[order]
        index = np.concatenate([index, new_index])[order]
        frac = np.concatenate([frac, new_frac])[order]
        new = np.flatnonzero(order >= len(key) - len(k))
        fresh = np.zeros(len(J), bool)
        fresh[new] = True
        fresh[np.minimum(new + 1, len(J) - 1)] = True
    return Refined(joints=J, index=index, frac=frac, max_dev_mm=ref.max_dev_mm, rounds=ref.rounds)


def _hold(analysis: Analysis, joints: np.ndarray, link: np.ndarray, centre: np.ndarray,
          normal: np.ndarray, exact: np.ndarray, axis_cfg: AxisConfig, *, clear_check: bool,
          ends: np.ndarray | None) -> np.ndarray:
    """The ball program's rotary joints held in steps (:func:`hold_rotaries`), each held axis
    admissible where it is used: inside the axis mode's cone about the normal, the machine's
    tilt range and, unless ranking only, with shank and holder clear of the part."""
    config, machine = analysis.config, analysis.machine
    tool = config.tool
    if axis_cfg.mode == "min-rotation":
        lo, hi = math.radians(axis_cfg.min_lead_deg), math.radians(axis_cfg.max_tilt_deg)
    else:
        lo, hi = 0.0, math.radians(axis_cfg.max_contact_deg)
    zmax = math.radians(max(abs(float(a)) for a in machine.tilt_limits_deg))
    r = tool.corner_radius_mm
    collides = Clearance(analysis.obstacle.V, analysis.obstacle.F, tool).collides \
        if clear_check and config.collision_check else None

    def admissible(rows: np.ndarray, ax: np.ndarray) -> np.ndarray:
        ang = np.arccos(np.clip(np.sum(ax * normal[rows], axis=1), -1.0, 1.0))
        ok = (ang <= hi + 1e-9) & (ang >= lo - 1e-9) & (np.arccos(np.clip(ax[:, 2], -1, 1)) <= zmax)
        if collides is not None and ok.any():
            k = np.flatnonzero(ok)
            ok[k] = ~collides(centre[rows[k]], ax[k])
        return ok

    keep = exact.copy()
    if ends is not None:
        keep[ends] = True
    held, _ = hold_rotaries(machine, joints, link, centre, tool_radius_mm=r,
                            tol_deg=config.hold_tol_deg, exact=keep, admissible=admissible)
    return held


#: A flat or bull-nose cutter's ways to turn its held axis (in place, along the move) whose
#: programs without the motion probes take at most this share longer than the fastest are
#: probed (:func:`clear_motion`) and compared again; the others are not. The probes added
#: 0.0-2.4 % to a program's time on the shared meshes (the most to turns along the move, on
#: nefertiti, where the two ways came within 0.9 %), so a way left out that much slower
#: could not have won.
TURNS_CLOSE = 0.04

#: Least lift (mm) of a flat or bull-nose cutter turned in place between held axes.
TURN_LIFT_MM = 0.02
#: Most lift (mm) of a turn in place; a turn that would need more (the table swinging far
#: with the part far from its axis) is made through a retract instead.
TURN_LIFT_MAX_MM = 5.0


def _turns_in_place(tool, solid, cc, normal, axis, centre, lift_mm, track, link, *, drop: bool):
    """Where a fed move changes a flat or bull-nose cutter's axis (its axis is held over
    stretches, tracks or the whole path, and turns between them), the move is cut with the
    old axis to the next contact, the cutter lifts along that axis, turns, and comes down on
    the same contact with the new one (:func:`_lift_turns` sizes the lift): LinuxCNC 2.9 plans
    a block that turns a rotary axis to stop at its end, and a turn the kinematic tolerance
    would split into several such blocks (its path off the chord is ~ρΔθ²/8) is then one
    block, clear of the part. Returns the arrays with three points before each turned one
    (the contact on the old axis, it lifted, the new axis lifted) and those points' indices
    ``(k, 3)``."""
    n = len(cc)
    if n < 2:
        return cc, normal, axis, centre, lift_mm, track, link, np.zeros((0, 3), np.int64)
    cosang = np.sum(axis[1:] * axis[:-1], axis=1)
    # Fed moves only: landing after a retract on the old axis and turning there was tried
    # (3.1 s less on the demo) but cut 0.1 mm into the crown 19.stl with a bullnose:1:0.5.
    k = 1 + np.flatnonzero((link[1:] != 2) & (cosang < math.cos(math.radians(1e-4))))
    if not len(k):
        return cc, normal, axis, centre, lift_mm, track, link, np.zeros((0, 3), np.int64)
    rc = tool.corner_radius_mm
    u_old = axis[k - 1]
    tip0 = tip_from_contact(tool, cc[k], normal[k], u_old)
    lift_old = np.zeros(len(k))
    if drop:
        tip0, lift_old, ok = drop_clear(tool, solid.V, solid.F, tip0, u_old,
                                        reach_mm=tool.shank_length_mm + tool.radius_mm)
        lift_old = np.where(ok, lift_old, 0.0)
    c_old = tip0 + rc * u_old
    # Rows: for every turned point k, [k on the old axis, it lifted, k lifted, k].
    rep = np.ones(n, np.int64)
    rep[k] = 4
    src = np.repeat(np.arange(n), rep)
    start = np.cumsum(rep) - rep
    out_axis, out_centre = axis[src].copy(), centre[src].copy()
    out_lift, out_link = lift_mm[src].astype(float).copy(), link[src].copy()
    base = start[k]
    out_axis[base] = u_old
    out_axis[base + 1] = u_old
    out_centre[base] = c_old
    out_centre[base + 1] = c_old
    out_lift[base] = lift_old
    out_link[base] = link[k]
    out_link[base + 1] = out_link[base + 2] = out_link[base + 3] = 1
    turns = np.stack([base, base + 1, base + 2], axis=1)
    return (cc[src], normal[src], out_axis, out_centre, out_lift, track[src], out_link, turns)


def _lift_turns(machine, joints, centre, axis, lift_mm, turns, r):
    """Lift the cutter of each turn in place (rows ``turns[:, 1:]``, see
    :func:`_turns_in_place`) along its axis by twice the most its core's centre can stray
    during the turn, ``ρ (1 - cos(Δθ/2))`` for a rotary joint turning ``Δθ`` at ``ρ`` from the
    pivot, plus :data:`TURN_LIFT_MM`; the turning move (to ``turns[:, 2]``) is marked to be
    left unsplit by the kinematic refinement. A turn that would need more than
    :data:`TURN_LIFT_MAX_MM` drops its two lifted rows (``keep`` False; the caller makes the
    move a retract, whose height lets the table turn). Returns ``joints, centre, lift_mm,
    unsplit, keep``."""
    J = joints.copy()
    C = centre.copy()
    lift = lift_mm.copy()
    pivot = np.asarray(machine.pivot_offset_mm, float)
    a, b = turns[:, 1], turns[:, 2]
    rho = np.maximum(np.linalg.norm(C[a] - pivot, axis=1), np.linalg.norm(C[b] - pivot, axis=1))
    dth = np.radians(np.abs(J[b, 3:5] - J[a, 3:5]).max(axis=1))
    L = 2.0 * rho * (1.0 - np.cos(0.5 * dth)) + TURN_LIFT_MM
    keep = np.ones(len(J), bool)
    far = L > TURN_LIFT_MAX_MM
    keep[a[far]] = keep[b[far]] = False
    a, b, L = a[~far], b[~far], L[~far]
    for rows in (a, b):
        C[rows] = C[rows] + L[:, None] * axis[rows]
        J[rows, :3] = machine_coords(machine, C[rows] - r * axis[rows], J[rows])
        lift[rows] = lift[rows] + L
    unsplit = np.zeros(len(J), bool)
    unsplit[b] = True
    return J, C, lift, unsplit, keep


def cc_leads(analysis: Analysis, tp: Toolpath, piece: np.ndarray) -> np.ndarray:
    """The lead (rad) a flat or bull-nose cutter needs at every CC point of ``tp``: the
    smallest that avoids a local gouge for the surface's curvatures across and along the
    track there (:func:`ofdpath.machine.shape.lead_for`); NaN where none does."""
    mesh, tool = analysis.mesh, analysis.config.tool
    n = len(tp.cc)
    lam = np.full(n, np.nan)
    face = np.asarray(tp.face, np.int64)
    ok = face >= 0
    if not ok.any():
        return lam
    bary = barycentric(tp.cc[ok], mesh.V[mesh.F[face[ok]]])
    t = lean_directions(tp.cc, tp.normal, piece)[ok]
    nrm = tp.normal[ok]
    across = interpolate(analysis.curvature, mesh.F, face[ok], bary, np.cross(nrm, t))
    along = interpolate(analysis.curvature, mesh.F, face[ok], bary, t)
    lam[ok] = lead_for(tool, across, along)
    return lam


def realise(analysis: Analysis, toolpath: Toolpath, strategy: str, alpha_deg: float | None,
            stage: StageTimer, *, verify: bool, quick: bool = False,
            axis_mode: str | None = None, turn_in_place: bool | None = None) -> Program:
    """Tool axes -> cutter location -> kinematics -> time -> G-code (-> verification).

    ``quick=True`` ranks a candidate only: no collision check and no refinement of centre
    segments, and the G-code is not kept; its time (the controller model's on the quick
    program) is then an estimate of the full program's.
    Should the min-rotation axes spread for an even table turn (``AxisConfig.spread_c``) leave
    the machine's range where the plain ones stay inside it, the plain ones are used.
    ``turn_in_place``: how a flat or bull-nose cutter's held axis turns between stretches, in
    place (True) or along the move (False); None (the default) plans both up to the
    controller's time and keeps the faster.
    """
    kw = dict(verify=verify, quick=quick, axis_mode=axis_mode, turn_in_place=turn_in_place)
    try:
        return _realise(analysis, toolpath, strategy, alpha_deg, stage, spread_c=True, **kw)
    except MachineError:
        if (axis_mode or analysis.config.axis) != "min-rotation":
            raise
    return _realise(analysis, toolpath, strategy, alpha_deg, stage, spread_c=False, **kw)


def _realise(analysis: Analysis, toolpath: Toolpath, strategy: str, alpha_deg: float | None,
             stage: StageTimer, *, verify: bool, quick: bool, axis_mode: str | None,
             turn_in_place: bool | None, spread_c: bool) -> Program:
    config, machine, mesh = analysis.config, analysis.machine, analysis.mesh
    # The collision and gouge checks see the whole part (a selection's other faces too).
    solid, clear = analysis.obstacle, analysis.clear_distance
    tool = config.tool
    ball = tool.is_ball
    # The centre the later stages keep on the path is the ball's centre, or for a flat or
    # bull-nose cutter the centre of its core's bottom (rc above the tip): tip = centre - r u.
    r = tool.corner_radius_mm
    R = tool.radius_mm
    if axis_mode == "inclined" or not ball:
        axis_mode = None        # a flat or bull-nose cutter's axis follows its lead
    tp = toolpath
    with stage("tool_axis"):
        axis_cfg = AxisConfig(mode=axis_mode or config.axis, lead_deg=config.lead_deg,
                              tilt_deg=config.tilt_deg,
                              collision_check=config.collision_check and not quick,
                              max_tilt_deg=config.max_tilt_deg, min_lead_deg=config.min_lead_deg,
                              axis_tol_deg=config.axis_tol_deg if ball else 0.0,
                              spread_c=spread_c)
        piece = np.cumsum(tp.link != 0)
        if not ball and analysis.tool_axis is not None:
            axes = fixed_cutter_axes(tp.cc, tp.normal, np.asarray(analysis.tool_axis, float),
                                     V=solid.V, F=solid.F, tool=tool, config=axis_cfg,
                                     tilt_limits_deg=tuple(machine.tilt_limits_deg))
        elif ball:
            axes = tool_axes(tp.cc, tp.normal, piece, V=solid.V, F=solid.F, tool=tool,
                             config=axis_cfg, tilt_limits_deg=tuple(machine.tilt_limits_deg),
                             run=np.cumsum(tp.link == 2))
        else:
            hold = held_lead_margin()
            axes = inclined_axes(tp.cc, tp.normal, piece, cc_leads(analysis, tp, piece) + hold,
                                 V=solid.V, F=solid.F, tool=tool, config=axis_cfg,
                                 tilt_limits_deg=tuple(machine.tilt_limits_deg),
                                 run=np.cumsum(tp.link == 2), hold_deg=AXIS_HOLD_DEG)
    with stage("cutter_location"):
        if ball:
            lifted = lift_clear(tp.cc + r * tp.normal, axes.axis, clear, r)
            lift_ok, lift_centre, lift_all = lifted.ok, lifted.centre, lifted.lift_mm
        else:
            # Drop-cutter along the axis over the footprint and the shank's height: the
            # cutter clears the part there, so its retracts and plunges along the axis do.
            tip0 = tip_from_contact(tool, tp.cc, tp.normal, axes.axis)
            tip1, lift_all, lift_ok = drop_clear(tool, solid.V, solid.F, tip0, axes.axis,
                                                 reach_mm=tool.shank_length_mm + R)
            lift_centre = tip1 + r * axes.axis
        # Points in cut order; a point left out (unreachable, or no clear lift) forces a
        # retract before the next one kept, as does every patch change of an indexed program.
        sel, link = dataclasses.replace(axes, reachable=axes.reachable & lift_ok).select(tp.link)
        if not len(sel):
            raise ConfigError("no CC point can be reached by the tool without collision "
                              "(check --tool-radius and the tool sizes)")
        cc, normal, axis = tp.cc[sel], tp.normal[sel], axes.axis[sel]
        centre, lift_mm = lift_centre[sel], lift_all[sel]
        track = tp.track[sel]
        if quick:
            pos = np.arange(len(centre), dtype=float)
            contact, cnormal = cc, normal
            broken = np.zeros(len(centre), bool)
        elif not ball:
            # Chords of concave stretches: the cutter moving straight between two positions
            # may cut in; insert lifted midpoints there (contact and normal interpolated).
            pos, tip_r, axis, lift_ins = refine_drop(tool, solid.V, solid.F, centre - r * axis,
                                                     axis, link,
                                                     reach_mm=tool.shank_length_mm + R)
            centre = tip_r + r * axis
            lo_i = np.floor(pos).astype(np.int64)
            hi_i = np.minimum(lo_i + 1, len(cc) - 1)
            fr = (pos - lo_i)[:, None]
            contact = (1 - fr) * cc[lo_i] + fr * cc[hi_i]
            cnormal = unit((1 - fr) * normal[lo_i] + fr * normal[hi_i])
            broken = np.zeros(len(centre), bool)
        else:
            zmax = max(abs(float(a)) for a in machine.tilt_limits_deg)
            pos, centre, axis, contact, cnormal, broken = refine_segments(
                centre, axis, link, clear, r, max_tilt_from_z_deg=zmax)
        inserted = pos != np.floor(pos)
        prev_i, next_i = np.floor(pos).astype(np.int64), np.ceil(pos).astype(np.int64)
        if ball:
            lift_mm = np.where(inserted, np.linalg.norm(centre - (contact + r * cnormal), axis=1),
                               lift_mm[prev_i])
        elif not quick:
            lift_mm = np.where(inserted, lift_ins, lift_mm[prev_i])
        # Where the ball was lifted (or a point inserted) the contact is no longer the planned
        # CC point but the closest point of the surface to the ball centre.
        moved = inserted | (lift_mm > 0)
        cc = np.where(moved[:, None], contact, cc[prev_i])
        normal = np.where(moved[:, None], cnormal, normal[prev_i])
        track = track[prev_i]
        link = np.where(inserted, link[next_i], link[prev_i]).astype(np.int8)
        link[broken] = 2      # a fed move nothing clears: retract over it instead
        # Consecutive coincident centres (a lift that met the previous one) are one point.
        step = np.linalg.norm(np.diff(centre, axis=0), axis=1)
        keep = np.concatenate([[True], (step > 1e-6) | (link[1:] == 2)])
        cc, normal, axis, centre = cc[keep], normal[keep], axis[keep], centre[keep]
        lift_mm, track, link = lift_mm[keep], track[keep], link[keep]
        turned = np.zeros(len(centre), bool)
        n_blocked = 0
        box = (solid.V.min(axis=0), solid.V.max(axis=0))
        rs = 0.5 * config.tool.shank_diameter_mm
        if not quick and ball:
            # Retracts, approaches and plunges run straight along the tool axis: turn the
            # tool in place where that line would meet the part.
            collides = Clearance(solid.V, solid.F, config.tool).collides \
                if config.collision_check else None
            # The shank goes up the line behind the ball; where it is wider than the ball it
            # is swept too (the verifier's rapid check sees it).
            for attempt in range(4):
                src, axis2, link2, turned, left = clear_retracts(
                    centre, axis, normal, link, clear, r, box=box,
                    max_tilt_from_z_deg=zmax, collides=collides, shank_radius_mm=rs)
                if not len(left) or attempt == 3 or len(left) >= len(centre):
                    break
                # An end no axis clears is left out: the tool retracts from (or plunges to)
                # its neighbour instead, whose line is checked in the next round.
                n_blocked += len(left)
                keep = np.ones(len(centre), bool)
                keep[left] = False
                after_gap = np.concatenate([[True], ~keep[:-1]])[keep]
                cc, normal, axis, centre = cc[keep], normal[keep], axis[keep], centre[keep]
                lift_mm, track, link = lift_mm[keep], track[keep], link[keep]
                link[after_gap] = 2
            axis, link = axis2, link2
            cc, normal, centre = cc[src], normal[src], centre[src]
            lift_mm, track = lift_mm[src], track[src]

    def kinematics(in_place, cc, normal, axis, centre, lift_mm, track, link, turned):
        """The joints and their kinematic refinement, with the turns of a held axis made in
        place (:func:`_turns_in_place`) or not: the arrays :func:`machine_stages` reads."""
        unsplit = None
        turns = np.zeros((0, 3), np.int64)
        if in_place:
            with stage("kinematics"):
                cc, normal, axis, centre, lift_mm, track, link, turns = _turns_in_place(
                    tool, solid, cc, normal, axis, centre, lift_mm, track, link, drop=not quick)
                turned = np.zeros(len(cc), bool)      # retracts are turned for a ball only
        with stage("kinematics"):
            tip = centre - r * axis
            # The axis tolerance of the IK bends axes by up to axis_tol_deg; where the tool leaves
            # or reaches the part along its axis, a bent line may meet the part although the
            # planned one is clear. Such ends (and the turned ones) keep their exact axis.
            exact = np.zeros(len(link), bool) if quick else turned.copy()
            if not ball:
                exact[:] = True     # the axis decides the cut: never bent
            if not quick:
                ends = np.unique(np.concatenate(retract_ends(link)))
            for _ in range(3):
                try:
                    joints = ik(machine, tip, axis, tool_radius_mm=r,
                                axis_tol_deg=axis_cfg.axis_tol_deg, link=link, exact=exact)
                except MachineError as exc:
                    # A surface that wraps past the table's tilt range: say which part and what
                    # to try.
                    raise MachineError(f"{mesh.name}: {strategy} toolpath: {exc} (the surface wraps "
                                       "past the tilt range; try another --tool-side)") from None
                if quick or not ball:
                    break
                a_end = tool_axis(machine, joints[ends])
                bent = ends[~exact[ends] & ~ray_clear(centre[ends], a_end, clear, r,
                                                      box=box, shank_radius_mm=rs,
                                                      clearance_mm=RAPID_CLEARANCE_MM)]
                if not len(bent):
                    break
                exact[bent] = True
            if ball and config.hold_tol_deg > 0 and axis_cfg.mode in ("min-rotation", "normal"):
                # LinuxCNC 2.9 blends every block that turns a rotary axis as if to stop at its
                # end: hold the rotaries over stretches and turn them in few, larger steps.
                joints = _hold(analysis, joints, link, centre, normal, exact, axis_cfg,
                               clear_check=not quick,
                               ends=None if quick else ends)
            # The lift and the turn of every turn in place are planned to stop exactly (at
            # the axes' full acceleration: write_program's exact_stop).
            stop = np.zeros(len(joints), bool)
            if len(turns):
                joints, centre, lift_mm, unsplit, keep = _lift_turns(machine, joints, centre, axis,
                                                                     lift_mm, turns, r)
                link = link.copy()
                link[turns[~keep[turns[:, 1]], 2] + 1] = 2
                stop[turns[:, 1]] = stop[turns[:, 2]] = True
                joints, centre, lift_mm, unsplit = joints[keep], centre[keep], lift_mm[keep], unsplit[keep]
                cc, normal, axis, track, link = cc[keep], normal[keep], axis[keep], track[keep], link[keep]
                tip, stop = tip[keep], stop[keep]
            # Kinematic error: insert points where the joint-linear motion leaves the path.
            ref = refine_path(machine, joints, link, tool_radius_mm=r, centres=centre,
                              tol_mm=config.kin_tol_mm, unsplit=unsplit)
        return dict(cc=cc, normal=normal, centre=centre, lift_mm=lift_mm, track=track,
                    link=link, turned=turned, stop=stop, ref=ref)

    def machine_stages(kin, ref):
        """The refined path ``ref`` of the :func:`kinematics` ``kin`` -> time -> G-code -> the
        controller's time."""
        cc, normal, centre, lift_mm = kin["cc"], kin["normal"], kin["centre"], kin["lift_mm"]
        track, link, turned, stop = kin["track"], kin["link"], kin["turned"], kin["stop"]
        with stage("kinematics"):
            joints = ref.joints
            cc, normal, centre = ref.take(cc), ref.take(normal, unit=True), ref.take(centre)
            lift_mm, track, link = ref.take(lift_mm), ref.take_int(track), ref.take_link(link)
            stop = ref.take_int(stop)       # a move split keeps its stop on each piece
            axis = tool_axis(machine, joints)
            # Above this machine Z any table rotation is clear: the part's radius about the pivot,
            # the ball, the approach distance and a clearance.
            # (The farthest point from the pivot is a hull vertex too.)
            hull = support_points(solid.V, solid.F)
            pivot = np.asarray(machine.pivot_offset_mm, float)
            safe_z = float(np.linalg.norm(hull - pivot, axis=1).max() + pivot[2]) + 2 * R + 2.0 + 10.0
            # A retract need only lift the tool tip above the part's top in every pose the
            # table passes through while it turns (in that pose where it does not turn), and
            # the ball's height above the point it leaves: the tool stands vertical above
            # its tip, so nothing of it can meet the part.
            clear_z = np.full(len(joints), safe_z)
            rets = np.flatnonzero(link == 2)
            rets = rets[rets > 0]
            if len(rets):
                clear_z[rets] = top_z_over_turns(machine, hull, joints[rets - 1], joints[rets]) \
                    + R + RETRACT_CLEARANCE_MM
            retract_z = retract_heights(joints, link, safe_z, clear_z, clear_over_turns=True)
        with stage("time"):
            # l_k between CC points (eq 2.8); where the ball is lifted out of a groove its contact
            # jumps between the rims or stands still, and the ball-centre step is the path length.
            l_cc = np.linalg.norm(np.diff(cc, axis=0), axis=1)
            l_c = np.linalg.norm(np.diff(centre, axis=0), axis=1)
            big = lift_mm > 0.05 * R
            lifted_seg = big[1:] | big[:-1]
            length = np.where(lifted_seg | (l_cc <= 0.05 * l_c), l_c, l_cc)
            timing = machining_time(machine, cc, joints, config.tool.feed_mm_s, link, safe_z_mm=safe_z,
                                    length_mm=length, retract_z_mm=retract_z)
        with stage("gcode"):
            comments = [f"ofdpath plan: {mesh.path}",
                        f"strategy {strategy}" + (f" at {alpha_deg:.2f} deg" if alpha_deg is not None else ""),
                        (f"ball r {r:g} mm" if ball else f"tool {tool.label()}")
                        + f", scallop {config.tool.scallop_mm:g} mm, "
                        f"F0 {config.tool.feed_mm_s:g} mm/s, machine {machine.name}"]
            feed_in, duration = program_feeds(timing, config.tool.feed_mm_s)
            text = write_program(joints, feed_in, link, machine=machine, safe_z_mm=safe_z,
                                 feed_mode=config.feed_mode, duration_s=duration,
                                 blend_tol_mm=config.kin_tol_mm, clear_z_mm=clear_z,
                                 clear_over_turns=True, exact_stop=stop,
                                 comments=comments)
        with stage("controller"):
            # The time the user reads and the planner minimises: LinuxCNC's planner on the text.
            controller = predict_time(text, machine)
        return dict(cc=cc, normal=normal, axis=axis, centre=centre, lift_mm=lift_mm, track=track,
                    link=link, turned=turned, joints=joints, timing=timing, text=text,
                    controller=controller, safe_z=safe_z)

    # A flat or bull-nose cutter's held axis turns between stretches: in place, lifted (one
    # block each), or along the move (split by the kinematic refinement); the program keeps
    # whichever LinuxCNC's planner runs faster (in place on the demo surface, inspired_mesh
    # and nefertiti, along the move on the crown 19.stl; the two 0.9-32 % apart on the
    # shared meshes).
    ways = (False,) if ball else (False, True) if turn_in_place is None else (turn_in_place,)
    kins = [kinematics(in_place, cc, normal, axis, centre, lift_mm, track, link, turned)
            for in_place in ways]
    probe = not ball and not quick
    rough = [machine_stages(kin, kin["ref"]) for kin in kins] \
        if len(kins) > 1 or not probe else [None]
    t = [0.0 if g is None else g["controller"].time_s for g in rough]
    first = min(range(len(kins)), key=lambda k: t[k])
    best = rough[first]
    if probe:
        # The motion probes (clear_motion) add the few points where the swinging corner
        # would dip into the part, and cost as much as the rest of these stages: only the
        # ways whose time without them is within TURNS_CLOSE of the fastest are probed, and
        # the faster probed program kept (at 7636eeb both were probed: the same choice on
        # the demo surface, the 200k bench mesh, 19.stl, inspired_mesh and nefertiti).
        best = None
        for k, kin in enumerate(kins):
            if t[k] > (1.0 + TURNS_CLOSE) * t[first]:
                continue
            with stage("kinematics"):
                ref = clear_motion(tool, solid, machine, kin["ref"], kin["link"],
                                   reach_mm=tool.shank_length_mm + R)
            got = rough[k]
            if got is None or not (ref.joints.shape == kin["ref"].joints.shape
                                   and np.array_equal(ref.joints, kin["ref"].joints)):
                got = machine_stages(kin, ref)      # (else no point moved: the program is made)
            if best is None or got["controller"].time_s < best["controller"].time_s:
                best = got
    cc, normal, axis, centre = best["cc"], best["normal"], best["axis"], best["centre"]
    lift_mm, track, link, turned = best["lift_mm"], best["track"], best["link"], best["turned"]
    joints, timing, text = best["joints"], best["timing"], best["text"]
    controller, safe_z = best["controller"], best["safe_z"]
    if quick:
        return Program(strategy=strategy, alpha_deg=alpha_deg, toolpath=tp, axes=axes, cc=cc,
                       normal=normal, axis=axis, track=track, link=link, joints=joints,
                       timing=timing, controller=controller, gcode="", safe_z_mm=safe_z,
                       centre=centre, lift_mm=lift_mm, n_dropped=int(len(tp.cc) - len(sel)))
    prog = Program(strategy=strategy, alpha_deg=alpha_deg, toolpath=tp, axes=axes, cc=cc,
                   normal=normal, axis=axis, track=track, link=link, joints=joints, timing=timing,
                   controller=controller, gcode=text, safe_z_mm=safe_z, centre=centre, lift_mm=lift_mm,
                   n_dropped=int(len(tp.cc) - len(sel)), n_turned=int(turned.sum()),
                   n_blocked_ends=n_blocked)
    return verified(analysis, prog, stage) if verify else prog


def verified(analysis: Analysis, prog: Program, stage: StageTimer) -> Program:
    """``prog`` with the simulation's verdict on its G-code (:func:`verify_program`)."""
    config = analysis.config
    with stage("verify"):
        checked = verify_program(analysis.mesh, prog.gcode, tool=config.tool,
                                 machine=analysis.machine, samples=config.verify_samples,
                                 seed=config.seed, part=analysis.part)
    return dataclasses.replace(prog, verify=checked)
