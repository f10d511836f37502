"""`ofdpath plan MESH`: one verified toolpath and its program."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ofdpath.cli import (add_machine_options, add_mesh_options, add_tool_options,
                         load_mesh_from_args, tool_config)
from ofdpath.config import (AXIS_MODES, FEED_MODES, FLATTEN_METHODS, OFD_MODES, ORIGINS, STRATEGIES,
                            PlanConfig)
from ofdpath.field.raster import save as save_field
from ofdpath.errors import ConfigError
from ofdpath.outputs import Outputs, check_out_dir, check_out_file
from ofdpath.progress import progress_from_args
from ofdpath.surface.intake import INTAKE_OPTIONS
from ofdpath.surface.read import write_stl


def add_plan_options(p: argparse.ArgumentParser, *, several_tools: bool = False) -> None:
    """The options of `plan` (and `demo`, `batch`, `compare`); every default is
    :class:`PlanConfig`'s. ``several_tools``: ``--tool`` may be repeated (`compare`)."""
    c = PlanConfig
    add_mesh_options(p)
    add_tool_options(p, several=several_tools)
    add_machine_options(p)
    g = p.add_argument_group("strategy")
    g.add_argument("--strategy", choices=STRATEGIES, default=c.strategy,
                   help=f"track strategy; auto follows the detected pattern (default: {c.strategy})")
    g.add_argument("--angle", type=float, default=c.angle_deg, metavar="DEG",
                   help="zigzag direction in the parameter plane, degrees (default: detected)")
    g.add_argument("--flatten", choices=FLATTEN_METHODS, default=c.flatten,
                   help="flattening of the surface; auto = harmonic-square when the outline has "
                        f"four corners, else harmonic-circle (default: {c.flatten})")
    g.add_argument("--ofd", choices=OFD_MODES, default=c.ofd,
                   help="feed-direction model: strip = paper's MRR = F0*w, kinematic = F(f)*w "
                        f"(default: {c.ofd})")
    g.add_argument("--field-size", type=int, default=c.field_size, metavar="N",
                   help=f"orientation-field cells on the long side (default: {c.field_size})")
    g.add_argument("--chord-tol", type=float, default=c.chord_tol_mm, metavar="MM",
                   help=f"chordal tolerance between CC points in mm (default: {c.chord_tol_mm:g})")
    g.add_argument("--max-step", type=float, default=c.max_step_mm, metavar="MM",
                   help="longest step between CC points in mm (default: min(2, 2 sqrt(8 h r)))")
    a = p.add_argument_group("tool axis")
    a.add_argument("--axis", choices=AXIS_MODES, default=c.axis,
                   help="tool-axis mode: normal (the paper), min-rotation (least machine time "
                        f"inside the tilt cone), fixed (3-axis), indexed (3+2) (default: {c.axis})")
    a.add_argument("--max-tilt", type=float, default=c.max_tilt_deg, metavar="DEG",
                   help="largest angle between tool axis and normal for min-rotation "
                        f"(default: {c.max_tilt_deg:g})")
    a.add_argument("--min-lead", type=float, default=c.min_lead_deg, metavar="DEG",
                   help=f"smallest lead so the ball does not cut with its tip (default: {c.min_lead_deg:g})")
    a.add_argument("--axis-tol", type=float, default=c.axis_tol_deg, metavar="DEG",
                   help=f"axis deviation allowed to keep C steady near A = 0 (default: {c.axis_tol_deg:g})")
    a.add_argument("--hold-tol", type=float, default=c.hold_tol_deg, metavar="DEG",
                   help="hold the rotary axes over stretches within DEG of each point's axis, "
                        "turning them in few larger steps (LinuxCNC blends every rotary "
                        f"block as if to stop); 0 turns them at every point (default: {c.hold_tol_deg:g})")
    a.add_argument("--kin-tol", type=float, default=c.kin_tol_mm, metavar="MM",
                   help="largest ball-centre deviation of the joint-linear motion "
                        f"(default: {c.kin_tol_mm:g})")
    a.add_argument("--lead", type=float, default=c.lead_deg, metavar="DEG",
                   help=f"lead angle (default: {c.lead_deg:g})")
    a.add_argument("--tilt", type=float, default=c.tilt_deg, metavar="DEG",
                   help=f"side tilt angle (default: {c.tilt_deg:g})")
    a.add_argument("--no-collision-check", action="store_true", default=not c.collision_check,
                   help="skip the shank/holder collision check")
    origins = {"table": "bounding-box bottom centre at the pivot", "as-is": "file origin"}
    a.add_argument("--origin", choices=ORIGINS, default=c.origin,
                   help="; ".join(f"{k}: {origins[k]}" + (" (default)" if k == c.origin else "")
                                  for k in ORIGINS))
    o = p.add_argument_group("program and checks")
    modes = {"mixed": "G93 inverse time for the moves that turn the rotaries, G94 mm/min "
                      "elsewhere", "inverse-time": "G93 throughout",
             "units-per-minute": "G94 throughout"}
    o.add_argument("--feed-mode", choices=FEED_MODES, default=c.feed_mode,
                   help="; ".join(f"{k}: {modes[k]}" + (" (default)" if k == c.feed_mode else "")
                                  for k in FEED_MODES))
    o.add_argument("--no-verify", action="store_true", default=not c.verify,
                   help="skip the cut simulation")
    o.add_argument("--verify-samples", type=int, default=c.verify_samples, metavar="N",
                   help=f"surface samples of the cut simulation (default: {c.verify_samples})")
    o.add_argument("--seed", type=int, default=c.seed,
                   help=f"random seed of the simulation samples (default: {c.seed})")
    o.add_argument("--out", default="out/plan", metavar="DIR", help="output directory (default: out/plan)")
    o.add_argument("--json", action="store_true", help="print plan.json instead of a summary")
    o.add_argument("--save-field", metavar="FIELD.npz", default=None,
                   help="also write the orientation field (arrays vx, vy, mask) to FIELD.npz")
    o.add_argument("--quiet", action="store_true", help="no progress output")
    o.add_argument("--config", metavar="FILE.toml", default=None,
                   help="TOML file with any of these options (keys as option names, values typed: "
                        "true/false for flags, numbers, strings, lists); the command line "
                        "overrides it; one file only")


def config_from_args(args: argparse.Namespace) -> PlanConfig:
    """The checked :class:`PlanConfig` of the parsed `plan` options (and ``OFDPATH_JOBS``,
    checked here so that a bad value is refused before any work)."""
    from ofdpath.plan.workers import jobs

    jobs()
    return PlanConfig(
        tool=tool_config(args), machine=args.machine, strategy=args.strategy,
        angle_deg=args.angle, flatten=args.flatten, ofd=args.ofd, field_size=args.field_size,
        chord_tol_mm=args.chord_tol, max_step_mm=args.max_step, axis=args.axis,
        lead_deg=args.lead, tilt_deg=args.tilt, collision_check=not args.no_collision_check,
        max_tilt_deg=args.max_tilt, min_lead_deg=args.min_lead, axis_tol_deg=args.axis_tol,
        hold_tol_deg=args.hold_tol, kin_tol_mm=args.kin_tol,
        origin=args.origin, feed_mode=args.feed_mode, verify=not args.no_verify,
        verify_samples=args.verify_samples, seed=args.seed,
    )


class _Under:
    """``out.path`` of a staging area, inside a sub-directory ``prefix``."""

    def __init__(self, out, prefix: str) -> None:
        self.out, self.prefix = out, prefix

    def path(self, name: str) -> Path:
        return self.out.path(self.prefix + name)


def write_plan_files(result, out, *, summary: dict | None = None, progress=None) -> None:
    """toolpath.nc, plan.json (``summary``, default the plan's), cc.csv, surface.stl and the
    report of one plan into the staging area ``out``."""
    # The report and its plots import matplotlib: ~700 ms (python -X importtime) that every
    # command, `--help` included, would pay at the top, against a start-up of ~270 ms.
    from ofdpath.report.outputs import write_report_files

    prog = result.program
    out.path("toolpath.nc").write_text(prog.gcode)
    write_stl(result.analysis.mesh, out.path("surface.stl"))
    cc = np.column_stack([prog.track, prog.cc, prog.normal, prog.axis])
    header = "track,x,y,z,nx,ny,nz,tx,ty,tz"
    np.savetxt(out.path("cc.csv"), cc, delimiter=",", header=header, comments="",
               fmt=["%d"] + ["%.6f"] * 3 + ["%.8f"] * 6)
    summary = result.summary() if summary is None else summary
    out.path("plan.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_report_files(result, out, progress=progress)


def write_plan_outputs(result, out_dir: str | Path, *, progress=None,
                       field_path: str | Path | None = None) -> Path:
    """toolpath.nc, plan.json, cc.csv, surface.stl and plots, staged and published in one
    step (:class:`~ofdpath.outputs.Outputs`); with ``field_path`` the orientation field too,
    written first beside its target and moved into place after the directory."""
    out_dir = Path(out_dir)
    staged_field = None
    with Outputs(out_dir) as out:
        write_plan_files(result, out, progress=progress)
        if field_path is not None:
            field_path = Path(field_path)
            field_path.parent.mkdir(parents=True, exist_ok=True)
            fd, staged_field = tempfile.mkstemp(prefix=f".{field_path.name}.",
                                                suffix=".npz", dir=field_path.parent)
            os.close(fd)
            try:
                save_field(result.analysis.field, staged_field)
            except BaseException:
                Path(staged_field).unlink(missing_ok=True)
                raise
    try:
        if staged_field is not None:
            os.replace(staged_field, field_path)
    finally:
        if staged_field is not None:
            Path(staged_field).unlink(missing_ok=True)
    return out_dir


def write_part_outputs(result, out_dir: str | Path, *, progress=None) -> Path:
    """A whole part's files. One setup with one patch: today's files (plan.json with a
    ``part`` object). Otherwise plan.json and report.html (the patches in colour, each
    setup's program) at the top, and per setup ``setupK/toolpath.nc`` (its one program),
    ``setupK/surface.stl`` (the faces it finishes, in its placement), ``setupK/placement.txt``
    and each patch's own plan files and report in ``setupK/patchJ/``."""
    from ofdpath.report.part import write_part_report
    from ofdpath.surface.intake import Mesh

    out_dir = Path(out_dir)
    with Outputs(out_dir) as out:
        one = result.single
        if one is not None:
            write_plan_files(one, out, summary=result.summary(), progress=progress)
            return out_dir
        out.path("plan.json").write_text(json.dumps(result.summary(), indent=2) + "\n")
        for s in result.setups:
            d = f"setup{s.index}/"
            out.path(d + "toolpath.nc").write_text(s.gcode)
            write_stl(Mesh(s.part.V, s.part.F[s.faces], s.part.path, {}), out.path(d + "surface.stl"))
            out.path(d + "placement.txt").write_text(
                f"setup {s.index}: the part {s.placement.statement}; bounding-box bottom centre "
                f"at the table's pivot (translation {np.round(s.part.intake.get('translation_mm', [0, 0, 0]), 4).tolist()} mm "
                "after the turn); program toolpath.nc\n")
            for k, p in enumerate(s.patches):
                write_plan_files(p.plan, _Under(out, f"{d}patch{k + 1}/"), progress=progress)
        write_part_report(result, out)
    return out_dir


def print_part_summary(result, out_dir: Path) -> None:
    """The setups, their patches and the whole part's figures, a few lines."""
    s = result.part_summary()
    one = result.single
    if one is not None:
        print_summary(one, out_dir)
    sel = s["selection"]
    print(f"part      {sel['faces']} of {sel['of']} faces to finish ({sel['how']}), "
          f"{len(s['setups'])} setup(s)")
    for st in s["setups"]:
        pats = ", ".join(f"{p['strategy']} {p['area_mm2']:.0f} mm2" for p in st["patches"])
        print(f"setup {st['id']}   {st['placement']}: {st['time_s']:.1f} s, patches: {pats}")
    un = s["unreached"]
    print(f"unreached {un['faces']} faces, {100 * un['share']:.2f} % of the area to finish")
    v = s["verify"]
    if v and one is None:
        print(f"verify    whole part: ok {100 * v['scallop_ok_fraction']:.2f} %, max gouge "
              f"{v['max_gouge_mm']:.4f} mm, rapid contacts {v['rapid_contacts']}, "
              f"{'passed' if v['passed'] else 'MISSES A BAR'}")
    if one is None:
        print(f"written   {out_dir}/: plan.json, report.html, patches.png, "
              + ", ".join(f"setup{st['id']}/" for st in s["setups"]))


def print_summary(result, out_dir: Path) -> None:
    s = result.summary()
    tp = s["toolpath"]
    pat = s["pattern"]
    extra = ""
    if pat["alpha_deg"] is not None:
        extra = f" at alpha {pat['alpha_deg']:.1f} deg"
    elif pat["name"] == "none":
        near = min(pat["distances"], key=pat["distances"].get)
        extra = f" (nearest template {near} at distance {pat['distances'][near]:.3f} > threshold)"
    print(f"pattern   {pat['name']}{extra}")
    ang = s["strategy_angle_deg"]
    print(f"strategy  {s['strategy']}" + (f" at {ang:.1f} deg" if ang is not None else "")
          + (f" (fastest of {len(s['candidates'])} candidates)" if s["candidates"] else ""))
    print(f"toolpath  {tp['n_cc']} CC points, {tp['n_tracks']} tracks, {tp['length_mm']:.1f} mm")
    print(f"time      {tp['time_s']:.1f} s on LinuxCNC 2.9's planner (model), "
          f"{tp['time_eq29_s']:.1f} s by eq 2.9")
    v = s.get("verify")
    if v:
        print(f"verify    max scallop {v['max_scallop_mm']:.4f} mm, ok {100 * v['scallop_ok_fraction']:.2f} %, "
              f"max gouge {v['max_gouge_mm']:.4f} mm, reachable {100 * v['reachable_fraction']:.1f} %")
    print(f"written   {out_dir}/: toolpath.nc, plan.json, cc.csv, surface.stl, report.html and PNG plots")


def execute(args: argparse.Namespace, mesh) -> int:
    """Plan ``mesh`` with the options of ``args``, write the outputs and print the summary."""
    # The planner and the stage modules it imports take ~400 ms (python -X importtime),
    # more than the whole ~270 ms start-up; only plan, demo and batch need them.
    from ofdpath.plan.planner import plan

    config = config_from_args(args)
    check_out_dir(args.out)
    if args.save_field:
        if not str(args.save_field).endswith(".npz"):
            raise ConfigError(f"--save-field {args.save_field}: must end in .npz")
        check_out_file(args.save_field, "--save-field")
    with progress_from_args(args) as progress:
        result = plan(mesh, config, progress=progress)
        result = dataclasses.replace(
            result, intake_options={dest: getattr(args, dest) for dest in INTAKE_OPTIONS.values()})
        out_dir = write_plan_outputs(result, args.out, progress=progress,
                                     field_path=args.save_field or None)
    if args.json:
        print(json.dumps(result.summary(), indent=2))
    else:
        print_summary(result, out_dir)
    return 0


def add_selection_options(p: argparse.ArgumentParser) -> None:
    """The faces to finish (the rest of the part stays in every collision and gouge check)
    and the faces the fixture holds."""
    g = p.add_argument_group("faces to finish (the other faces are never cut into)")
    g.add_argument("--faces", metavar="FILE", default=None,
                   help="face indices of the file to finish, one per line or a JSON list")
    g.add_argument("--group", metavar="NAME", default=None,
                   help="finish the faces of the OBJ group or object NAME")
    g.add_argument("--face-property", metavar="NAME=VALUE", default=None,
                   help="finish the faces of a PLY whose face property NAME equals VALUE")
    g.add_argument("--boundary", metavar="FILE.json", default=None,
                   help="finish the faces whose centroid lies inside this polygon of the part's "
                        "XY ([[x, y], ...] in mm, after placement on the table)")
    g.add_argument("--exclude-faces", metavar="FILE", default=None,
                   help="face indices of the file held by the fixture: never finished, not "
                        "counted as unreachable")
    g.add_argument("--fixture-z", type=float, metavar="MM", default=None,
                   help="faces lying wholly below MM above the part's bottom are held by the "
                        "fixture (as --exclude-faces)")


SELECTION_OPTIONS = ("faces", "group", "face_property", "boundary", "exclude_faces", "fixture_z")


def selection_given(args: argparse.Namespace) -> bool:
    return any(getattr(args, k, None) is not None for k in SELECTION_OPTIONS)


def load_part(args: argparse.Namespace):
    """The whole part (closed accepted), placed on the table, and the selection of its faces
    to finish; ``(part, None)`` when neither a selection is given nor the part is closed."""
    from ofdpath.cli import intake_kwargs
    from ofdpath.surface.intake import load_mesh, place_on_table
    from ofdpath.surface.select import select_faces

    part = load_mesh(args.mesh, closed=True, **intake_kwargs(args))
    if not selection_given(args) and part.boundary_loops:
        return part, None
    part = place_on_table(part, origin=args.origin)
    sel = select_faces(part, faces=args.faces, group=args.group,
                       face_property=args.face_property, boundary=args.boundary,
                       exclude_faces=args.exclude_faces, fixture_z_mm=args.fixture_z)
    return part, sel


def run(args: argparse.Namespace) -> int:
    part, sel = load_part(args)
    if sel is None:
        return execute(args, part)
    from ofdpath.plan.setups import plan_part

    config = config_from_args(args)
    check_out_dir(args.out)
    with progress_from_args(args) as progress:
        result = plan_part(part, sel, config, progress=progress,
                           largest_component=args.largest_component)
        result = result.with_intake_options(
            {dest: getattr(args, dest) for dest in INTAKE_OPTIONS.values()})
        out_dir = write_part_outputs(result, args.out, progress=progress)
    if args.json:
        print(json.dumps(result.summary(), indent=2))
    else:
        print_part_summary(result, out_dir)
    return 0


def register(sub) -> None:
    p = sub.add_parser("plan", help="one verified toolpath and program for a mesh",
                       description="Plan a 5-axis finishing toolpath for MESH (units: mm, s, deg).")
    p.add_argument("mesh", metavar="MESH", help="STL, OBJ, PLY or OFF file: an open surface, or a "
                   "closed part (planned in the setups that reach it)")
    add_plan_options(p)
    add_selection_options(p)
    p.set_defaults(func=run)


def progress_printer(args: argparse.Namespace):
    """Stage progress for ``args`` (silent off a terminal, with --quiet or --json)."""
    return progress_from_args(args)
