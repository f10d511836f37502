"""`ofdpath demo`: the whole pipeline on the built-in freeform surface (no file needed)."""

from __future__ import annotations

import argparse

from ofdpath.commands.plan import add_plan_options, execute
from ofdpath.config import ToolConfig
from ofdpath.surface.builtin import demo_surface
from ofdpath.surface.intake import from_arrays


def run(args: argparse.Namespace) -> int:
    V, F = demo_surface()
    return execute(args, from_arrays(V, F, name="<built-in demo surface>"))


def register(sub) -> None:
    t = ToolConfig
    p = sub.add_parser("demo", help="the whole pipeline on the built-in surface",
                       description="Plan, verify and report the built-in 100 x 100 mm freeform "
                                   f"surface (ball r {t.radius_mm:g} mm, scallop {t.scallop_mm:g} mm, "
                                   f"F0 {t.feed_mm_s:g} mm/s).")
    add_plan_options(p)
    p.set_defaults(func=run, out="out/demo")
