"""`ofdpath demo`: the whole pipeline on the built-in freeform surface (no file needed)."""

from __future__ import annotations

import argparse
import json


def run(args: argparse.Namespace) -> int:
    from ofdpath.commands.plan import config_from_args, print_summary, progress_printer, write_plan_outputs
    from ofdpath.mesh import from_arrays
    from ofdpath.pipeline import plan
    from ofdpath.surfaces import demo_surface

    config = config_from_args(args)
    V, F = demo_surface()
    mesh = from_arrays(V, F, name="<built-in demo surface>")
    result = plan(mesh, config, progress=progress_printer(args))
    out_dir = write_plan_outputs(result, args.out)
    if args.json:
        print(json.dumps(result.summary(), indent=2))
    else:
        print_summary(result, out_dir)
    return 0


def register(sub) -> None:
    from ofdpath.commands.plan import add_plan_options

    p = sub.add_parser("demo", help="the whole pipeline on the built-in surface",
                       description="Plan, verify and report the built-in 100 x 100 mm freeform "
                                   "surface (ball r 2 mm, scallop 0.1 mm, F0 35 mm/s).")
    add_plan_options(p)
    p.set_defaults(func=run, out="out/demo")
