"""`ofdpath field MESH -o FIELD.npz`: the orientation field of a mesh in the parameter plane."""

from __future__ import annotations

import argparse
import sys

from ofdpath.cli import (add_machine_options, add_mesh_options, add_tool_options,
                         load_mesh_from_args, tool_config)
from ofdpath.config import FLATTEN_METHODS, MAX_FIELD_SIZE, OFD_MODES, PlanConfig
from ofdpath.errors import ConfigError
from ofdpath.outputs import Outputs, check_out_dir, check_out_file


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "field", help="orientation field of a mesh in the parameter plane (.npz with arrays vx, vy, optional mask)",
        description="Optimal feed directions (paper eq 2.1-2.2) pushed into the harmonic "
                    "parameter plane and rasterised as an orientation field (.npz: vx, vy, "
                    "mask, weight, extent).",
    )
    p.add_argument("mesh", metavar="MESH", help="triangle mesh (STL, OBJ, PLY, OFF)")
    p.add_argument("-o", "--output", required=True, metavar="FIELD.npz",
                   help="field file to write")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="also write the plots (ofd_3d.png, field_uv.png, strip_width.png) here")
    c = PlanConfig()
    p.add_argument("--size", type=int, default=c.field_size, metavar="N",
                   help=f"cells on the long side of the parameter domain (default: {c.field_size})")
    p.add_argument("--ofd", choices=OFD_MODES, default=c.ofd,
                   help="feed-direction model: strip = F0*w (paper), kinematic = F(f)*w "
                        f"(default: {c.ofd})")
    p.add_argument("--flatten", choices=FLATTEN_METHODS, default=c.flatten,
                   help="flattening of the surface; auto = square for a four-cornered outline, "
                        f"else circle, as plan does (default: {c.flatten})")
    p.add_argument("--quiet", action="store_true", help="no summary on stdout")
    add_mesh_options(p)
    add_tool_options(p)
    add_machine_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # The stages are imported when the command runs, not with this module: cli imports every
    # command module to build its parser, and the planner's analysis is heavy to import (the
    # surface stages 2.1 s, the field 0.1-0.3 s; python -X importtime on this machine).
    from ofdpath.field.raster import save
    from ofdpath.plan import prepare
    from ofdpath.report.plot_field import plot_all

    if not (16 <= args.size <= MAX_FIELD_SIZE):
        raise ConfigError(f"--size: {args.size!r} must be between 16 and {MAX_FIELD_SIZE}")
    if not str(args.output).endswith(".npz"):
        raise ConfigError(f"-o: {args.output!r} must end in .npz")
    check_out_file(args.output, "-o")
    if args.out:
        check_out_dir(args.out)
    config = PlanConfig(tool=tool_config(args), machine=args.machine, flatten=args.flatten,
                        ofd=args.ofd, field_size=args.size, verify=False)
    # The same analysis as plan's: curvature, flattening, feed directions, field.
    analysis = prepare(load_mesh_from_args(args, args.mesh), config)
    V, F = analysis.mesh.V, analysis.mesh.F
    feed, of, tool = analysis.feed, analysis.field, config.tool
    # Plots first: the field file appears only when everything succeeded.
    if args.out:
        with Outputs(args.out) as out:
            plot_all(V, F, feed, of, out, loops=list(analysis.mesh.boundary_loops))
    save(of, args.output)
    if not args.quiet:
        H, W = of.vx.shape
        print(f"{args.output}: {W}x{H} cells, {int(of.mask.sum())} inside; "
              f"{len(V)} vertices, mode {feed.mode}, {feed.n_isotropic} isotropic, "
              f"{feed.n_no_fit} where the tool does not fit")
    if feed.n_no_fit:
        print(f"ofdpath: warning: {args.mesh}: the tool radius {tool.radius_mm:g} mm exceeds "
              f"the concave radius at {feed.n_no_fit} vertices (they carry no weight)",
              file=sys.stderr)
    return 0
