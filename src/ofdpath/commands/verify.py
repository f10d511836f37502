"""`ofdpath verify MESH PROGRAM.nc`: simulate the ball cutter along a program (SPEC §5)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ofdpath.cli import (add_machine_options, add_mesh_options, add_tool_options,
                         load_mesh_from_args, tool_config)
from ofdpath.config import PlanConfig, check_samples, check_seed
from ofdpath.errors import ConfigError, ProgramError
from ofdpath.outputs import Outputs, check_out_dir


#: Exit code of a program that was read and simulated but fails the verdict (or has too
#: little evidence for one): a script must not take it for a pass (0), nor for bad input (2).
EXIT_FAIL = 3


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "verify", help="simulate the ball cutter along a program: scallop, gouges, reach",
        description="Move the ball cutter along PROGRAM.nc as the machine does (joints "
                    "interpolated linearly, no TCP) and check it against the design surface "
                    "MESH (e.g. surface.stl of a plan, in part coordinates): residual height "
                    "on dense surface samples, gouges, uncut and unreachable areas, rapids that "
                    "touch the part, tilt-limit violations. Exit code 0 PASS, 3 FAIL (or too "
                    "few samples judged for a verdict), 2 bad input, 1 internal error.")
    p.add_argument("mesh", metavar="MESH", help="design surface (STL, OBJ, PLY, OFF)")
    p.add_argument("program", metavar="PROGRAM.nc", help="G-code program")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write verify.json and scallop.png into DIR")
    p.add_argument("--json", action="store_true", help="print verify.json instead of a summary")
    p.add_argument("--samples", type=int, default=PlanConfig.verify_samples, metavar="N",
                   help=f"surface samples (default: {PlanConfig.verify_samples})")
    p.add_argument("--seed", type=int, default=PlanConfig.seed,
                   help=f"random seed of the samples (default: {PlanConfig.seed})")
    add_mesh_options(p)
    add_tool_options(p)
    add_machine_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # The stages are imported when the command runs, not with this module: cli imports every
    # command module to build its parser, and the stages are heavy to import
    # (ofdpath.check.verify with the machine 0.3 s, the mesh intake 0.2 s; python -X importtime
    # on this machine, after numpy).
    from ofdpath.check.verify import verify_program
    from ofdpath.machine.gcode import read_program
    from ofdpath.machine.machines import load_machine
    from ofdpath.report.plot_verify import plot_verify

    check_samples(args.samples, "--samples")
    if args.out is not None:
        check_out_dir(args.out)
    check_seed(args.seed)
    tool = tool_config(args)
    machine = load_machine(args.machine)
    prog = Path(args.program)
    # A named pipe or a device would block the read (or never end): regular files only.
    if prog.exists() and not prog.is_file():
        raise ProgramError(f"{args.program}: not a regular file")
    try:
        text = prog.read_text()
    except FileNotFoundError:
        raise ProgramError(f"{args.program}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProgramError(f"{args.program}: cannot read ({type(exc).__name__})") from None
    moves = read_program(text, machine, name=str(args.program))
    if len(moves) == 0:
        raise ProgramError(f"{args.program}: no motion lines")
    mesh = load_mesh_from_args(args, args.mesh)
    res = verify_program(mesh, moves, tool=tool, machine=machine, samples=args.samples,
                         seed=args.seed, name=str(args.program))
    js = res.to_json()
    if args.out is not None:
        with Outputs(args.out) as out:
            out.path("verify.json").write_text(json.dumps(js, indent=2) + "\n")
            plot_verify(res, out.path("scallop.png"),
                        title=f"{prog.name} on {Path(args.mesh).name}")
    if args.json:
        print(json.dumps(js))
        if res.evidence_problem is not None:
            print(f"{args.program}: no verdict: {res.evidence_problem}", file=sys.stderr)
    else:
        print(format_summary(res, args))
    return 0 if res.passed else EXIT_FAIL


def format_summary(res, args: argparse.Namespace) -> str:
    """Human-readable lines for :func:`run`."""
    h = res.scallop_mm
    lines = [
        f"{args.program} on {args.mesh}: {res.samples} samples, {res.time_s:.2f} s",
        f"  scallop: max {res.max_scallop_mm:.4f} mm, <= h = {h:g} mm on "
        f"{100 * res.scallop_ok_fraction:.2f} % of the reachable samples",
        f"  reachable: {100 * res.reachable_fraction:.2f} % of the samples farther than "
        f"r = {res.radius_mm:g} mm from the boundary; uncut {100 * res.uncut_fraction:.2f} %",
        f"  gouge: max {res.max_gouge_mm:.4f} mm, {100 * res.gouge_fraction:.3f} % of the samples "
        "deeper than 0.01 mm",
        f"  rapid contacts: {res.rapid_contacts}; tilt-limit violations: {res.a_limit_violations}",
        f"  verdict: {'PASS' if res.passed else 'FAIL'} (scallop <= h on >= 99.5 % of the reachable "
        f"samples, no gouge deeper than 0.01 mm)",
    ]
    if res.evidence_problem is not None:
        lines.append(f"  no verdict: {res.evidence_problem}")
    if res.reachable_fraction < 0.995:
        lines.append(f"  note: {100 * (1 - res.reachable_fraction):.1f} % of the surface cannot be "
                     f"reached by a {res.radius_mm:g} mm ball from any direction (grooves, tight "
                     "corners): left uncut, shown grey in scallop.png")
    if args.out is not None:
        lines.append(f"  wrote {Path(args.out) / 'verify.json'}, {Path(args.out) / 'scallop.png'}")
    return "\n".join(lines)
