"""`ofdpath demo`: the whole pipeline on the built-in freeform surface (no file needed)."""

from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    from ofdpath.commands.plan import execute
    from ofdpath.surface.intake import from_arrays
    from ofdpath.surface.builtin import demo_surface

    V, F = demo_surface()
    return execute(args, from_arrays(V, F, name="<built-in demo surface>"))


def register(sub) -> None:
    from ofdpath.commands.plan import add_plan_options

    p = sub.add_parser("demo", help="the whole pipeline on the built-in surface",
                       description="Plan, verify and report the built-in 100 x 100 mm freeform "
                                   "surface (ball r 2 mm, scallop 0.1 mm, F0 35 mm/s).")
    add_plan_options(p)
    p.set_defaults(func=run, out="out/demo")
