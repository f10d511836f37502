"""Settling: a verified program's spacing brought to what the simulation says it may be.

Where the scallop bar is missed the tracks are planned again tighter, or rest passes visit the
spots still above h; where the simulation shows clear slack the spacing is widened; iso-scallop
rings are first re-planned with the strip width scaled face by face by the residual heights.
Every trial goes through :func:`ofdpath.plan.realise.realise` and is verified.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ofdpath.check.verify import GOUGE_BAR_MM, SCALLOP_OK_BAR
from ofdpath.paths.isoscallop import local_factors
from ofdpath.paths.rest import with_rest_pass
from ofdpath.plan.candidates import make_tracks
from ofdpath.plan.products import Analysis, Program
from ofdpath.plan.realise import realise, verified
from ofdpath.plan.stages import StageTimer

__all__ = ["settle_spacing", "adapt_locally", "REPAIR_FACTORS", "WIDEN_FACTORS"]

# Repairs when the simulation finds the scallop bar missed: tighten the spacing by these
# factors of the strip width, in turn.
REPAIR_FACTORS = (0.9, 0.8, 0.7)
# A tightening step that closes less than this share of the gap to the bar is not kept: the
# misses are local (a stretched flattening, points no axis reaches) and rest passes follow.
TIGHTEN_MIN_GAIN = 0.1
# Rest passes (ofdpath.paths.rest) through the samples still above h, at most this many.
REST_ROUNDS = 2
# Within this share of samples of the bar, rest passes are tried before any tightening.
REST_FIRST_GAP = 0.01
#: A rest pass visits the failing spots that lift the program this far past the scallop bar
#: (the densest spots first); a second round adds more if the simulation falls short.
REST_MARGIN = 0.002
# Where the simulation finds clear slack (nearly every sample within h) the spacing is widened
# by these factors in turn while the simulated program still meets both bars: eq 2.1 and the
# strategies' safety margins are conservative on some surfaces, and the bar is the simulation.
# The steps stop at the first that misses a bar or is no faster (on the crown 19.stl the SFC
# still meets the bar at 1.3 x and not at 1.35 x).
WIDEN_FACTORS = (1.05, 1.1, 1.2, 1.3, 1.4, 1.5)
WIDEN_FROM_OK = 0.999
# Re-plans of iso-scallop rings with the spacing the simulation allows face by face.
ADAPT_ROUNDS = 3


def settle_spacing(analysis: Analysis, prog: Program, stage: StageTimer, *,
                   label: str = "") -> tuple[Program, list[str]]:
    """Bring a verified program's spacing to what the simulation says it may be.

    Where the scallop bar is missed the tracks are planned again tightened by
    :data:`REPAIR_FACTORS` in turn until it is met, or until a step gains too little
    (:data:`TIGHTEN_MIN_GAIN`); rest passes (:func:`ofdpath.paths.rest.with_rest_pass`, up to
    :data:`REST_ROUNDS`, each kept only if it helps without gouging) visit the samples still
    above h, first of all when the bar is missed by at most :data:`REST_FIRST_GAP`. Where the
    program has clear slack
    (:data:`WIDEN_FROM_OK` of the samples within h) the spacing is widened by
    :data:`WIDEN_FACTORS` in turn while both bars still hold and the program gets faster.
    Returns the program to keep and the notes that say what was done (each prefixed by
    ``label``).
    """
    notes: list[str] = []

    def again(factor: float, local=None, *, verify: bool = True) -> Program:
        local = prog.toolpath.meta.get("local_factor") if local is None else local
        with stage("tracks"):
            tp = make_tracks(analysis, prog.strategy, prog.alpha_deg, width_factor=factor,
                             local_factor=local)
        angle = prog.alpha_deg if prog.alpha_deg is not None else tp.meta.get("angle_deg")
        out = realise(analysis, tp, prog.strategy, angle, stage, verify=verify,
                      axis_mode=prog.axes.mode)
        return dataclasses.replace(out, width_factor=factor)

    def again_if_faster(factor: float, than_s: float) -> Program | None:
        """The trial at ``factor``, verified, or None where it is no faster than ``than_s``
        (such a trial is never kept: its verification would be wasted)."""
        trial = again(factor, verify=False)
        if trial.time_s >= than_s:
            return None
        return verified(analysis, trial, stage)

    def rest_passes(prog: Program) -> tuple[Program, list[str]]:
        """Up to REST_ROUNDS rest passes on ``prog``, each kept only if it helps."""
        out: list[str] = []
        for _ in range(REST_ROUNDS):
            v = prog.verify
            if v.scallop_ok_fraction >= SCALLOP_OK_BAR:
                break
            # As many spots as lift the program REST_MARGIN past the bar, linked by fed moves
            # only where one takes less time than a retract of this program does.
            retract_s = prog.timing.rapid_time_s / max(int(np.sum(prog.link == 2)), 1)
            with stage("tracks"):
                tp = with_rest_pass(analysis, prog.toolpath, v,
                                    target_ok=min(SCALLOP_OK_BAR + REST_MARGIN, 1.0),
                                    retract_s=retract_s)
            if tp is None:
                break
            trial = realise(analysis, tp, prog.strategy, prog.alpha_deg, stage, verify=True,
                            axis_mode=prog.axes.mode)
            trial = dataclasses.replace(trial, width_factor=prog.width_factor)
            tv = trial.verify
            n_rest = tp.meta["rest_points"] - prog.toolpath.meta.get("rest_points", 0)
            if (tv.scallop_ok_fraction <= v.scallop_ok_fraction
                    or tv.max_gouge_mm > max(GOUGE_BAR_MM, v.max_gouge_mm)
                    or tv.rapid_contacts > v.rapid_contacts):
                out.append(f"{label}repair: a rest pass through {n_rest} points gave "
                           f"{100 * tv.scallop_ok_fraction:.2f} % within h (was "
                           f"{100 * v.scallop_ok_fraction:.2f} %), gouge {tv.max_gouge_mm:.3f} "
                           f"mm, {tv.rapid_contacts} rapid contacts: not kept")
                break
            out.append(
                f"{label}repair: rest pass through {n_rest} points where samples were above h "
                f"(spacing {prog.width_factor:g} x): {100 * v.scallop_ok_fraction:.2f} % -> "
                f"{100 * tv.scallop_ok_fraction:.2f} % of reachable samples within h, "
                f"{prog.time_s:.1f} s -> {trial.time_s:.1f} s")
            prog = trial
        return prog, out

    tried: list[tuple[Program, tuple[Program, list[str]]]] = []

    def rest_once(p: Program) -> tuple[Program, list[str]]:
        # Rest passes depend on the program only: never run them twice on the same one.
        for q, out in tried:
            if q is p:
                return out
        tried.append((p, rest_passes(p)))
        return tried[-1][1]

    if prog.strategy == "iso-scallop":
        prog, anotes = adapt_locally(analysis, prog, again, label)
        notes.extend(anotes)
    rested = False
    factors = list(REPAIR_FACTORS)
    while prog.verify.scallop_ok_fraction < SCALLOP_OK_BAR:
        v = prog.verify
        if SCALLOP_OK_BAR - v.scallop_ok_fraction <= REST_FIRST_GAP:
            # A few spots miss: rest passes there, if they meet the bar, cost less than
            # tightening the whole program.
            fixed, rnotes = rest_once(prog)
            if fixed.verify.scallop_ok_fraction >= SCALLOP_OK_BAR:
                # Unless one tightening step that meets the bar costs less (a rest pass
                # retracts between distant spots).
                if factors and fixed is not prog:
                    trial = again_if_faster(factors[0], fixed.time_s)
                    if trial is not None and trial.verify.passed:
                        notes.append(
                            f"{label}repair: {100 * v.scallop_ok_fraction:.2f} % of reachable "
                            f"samples within the scallop height: spacing {factors[0]:g} x the "
                            f"strip width ({100 * trial.verify.scallop_ok_fraction:.2f} %, "
                            f"{trial.time_s:.1f} s) costs less than a rest pass "
                            f"({fixed.time_s:.1f} s)")
                        prog = trial
                        break
                notes.extend(rnotes)
                prog, rested = fixed, True
                break
        if not factors:
            break
        factor = factors.pop(0)
        trial = again(factor)
        gain = trial.verify.scallop_ok_fraction - v.scallop_ok_fraction
        if gain < TIGHTEN_MIN_GAIN * (SCALLOP_OK_BAR - v.scallop_ok_fraction):
            notes.append(
                f"{label}repair: {100 * v.scallop_ok_fraction:.2f} % of reachable samples within "
                f"the scallop height; spacing {factor:g} x the strip width gave "
                f"{100 * trial.verify.scallop_ok_fraction:.2f} %: the misses are local, spacing "
                f"kept at {prog.width_factor:g} x")
            break
        notes.append(
            f"{label}repair: {100 * v.scallop_ok_fraction:.2f} % of reachable samples within the "
            f"scallop height (bar {100 * SCALLOP_OK_BAR:.1f} %): spacing tightened to "
            f"{factor:g} x the strip width")
        prog = trial
    if not rested and prog.verify.scallop_ok_fraction < SCALLOP_OK_BAR:
        fixed, rnotes = rest_once(prog)
        notes.extend(rnotes)
        rested = fixed is not prog
        prog = fixed
    v = prog.verify
    if (rested or prog.width_factor != 1.0 or v.scallop_ok_fraction < WIDEN_FROM_OK
            or not v.passed):
        return prog, notes
    for factor in WIDEN_FACTORS:
        trial = again_if_faster(factor, prog.time_s)
        if trial is None or not trial.verify.passed:
            break
        tv = trial.verify
        notes.append(
            f"{label}slack: {100 * v.scallop_ok_fraction:.2f} % of reachable samples within the "
            f"scallop height; spacing widened to {factor:g} x the strip width: "
            f"{100 * tv.scallop_ok_fraction:.2f} % within h, {prog.time_s:.1f} s -> "
            f"{trial.time_s:.1f} s")
        prog, v = trial, tv
    return prog, notes


def adapt_locally(analysis: Analysis, prog: Program, again, label: str) -> tuple[Program, list[str]]:
    """Iso-scallop rings spaced by the simulation: up to :data:`ADAPT_ROUNDS` re-plans with the
    strip width scaled face by face by what the residual heights allow
    (:func:`ofdpath.paths.isoscallop.local_factors`), each kept if it meets both bars and is faster
    (or meets them where the program did not). When none meets the bar, the round nearest to
    it is returned for the repairs to go on from."""
    notes: list[str] = []
    tool = analysis.config.tool
    best = cur = closest = prog
    for _ in range(ADAPT_ROUNDS):
        lf = local_factors(analysis.mesh.V, analysis.mesh.F, cur.verify, scallop_mm=tool.scallop_mm,
                           radius_mm=tool.radius_mm,
                           previous=cur.toolpath.meta.get("local_factor"))
        trial = again(prog.width_factor, lf)
        tv = trial.verify
        better = tv.passed and (not best.verify.passed or trial.time_s < best.time_s)
        notes.append(
            f"{label}spacing from the simulation: strip width scaled face by face "
            f"({float(np.percentile(lf, 5)):.2f}-{float(np.percentile(lf, 95)):.2f} x, 5-95 %): "
            f"{100 * tv.scallop_ok_fraction:.2f} % within h, {cur.time_s:.1f} s -> "
            f"{trial.time_s:.1f} s" + (": kept" if better else ""))
        if better:
            best = trial
        elif not best.verify.passed and tv.scallop_ok_fraction > closest.verify.scallop_ok_fraction:
            closest = trial
        # The next round starts from this one either way: where it widened too far, its own
        # residual narrows it again.
        cur = trial
    if not best.verify.passed and closest is not prog:
        # No round met the bar: the repairs go on from the round nearest to it, whose local
        # spacing has already closed most of the gap.
        notes.append(f"{label}spacing from the simulation: no round met the bar; the repairs "
                     f"start from the one at {100 * closest.verify.scallop_ok_fraction:.2f} % "
                     f"({closest.time_s:.1f} s)")
        return closest, notes
    return best, notes
