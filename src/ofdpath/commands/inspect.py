"""`ofdpath inspect MESH`: what intake found (size, loops, components, defects, curvature,
flattening quality), as text or as the JSON of SPEC §3."""

from __future__ import annotations

import argparse
import json

from ofdpath.cli import add_mesh_options, load_mesh_from_args
from ofdpath.outputs import Outputs


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "inspect", help="what intake found: size, boundary loops, defects, curvature, flattening",
        description="Load and validate a mesh as every command does, then report its size, "
                    "boundary loops, what intake repaired, the curvature range and the quality "
                    "of the harmonic flattening.")
    p.add_argument("mesh", metavar="MESH", help="triangle mesh (STL, OBJ, PLY, OFF)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of text")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="also write inspect.png (the surface and its UV layout) into DIR")
    add_mesh_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # The stages are imported when the command runs, not with this module: cli imports every
    # command module to build its parser, and the stages are heavy to import
    # (ofdpath.surface.inspect 2.1 s, the plots 0.06 s before matplotlib; python -X importtime
    # on this machine, after numpy).
    from ofdpath.report.plot_mesh import plot_mesh
    from ofdpath.surface.inspect import inspect_mesh

    mesh = load_mesh_from_args(args, args.mesh)
    rep, curv, flat = inspect_mesh(mesh)
    if args.out is not None:
        with Outputs(args.out) as out:
            plot_mesh(mesh.V, mesh.F, out.path("inspect.png"), uv=flat.uv,
                      loops=mesh.boundary_loops, color=0.5 * (curv.k1 + curv.k2),
                      color_label="mean curvature (1/mm)", title=mesh.name)
    if args.json:
        print(json.dumps(rep))
    else:
        print(format_summary(mesh, rep))
    return 0


def format_summary(mesh, rep: dict) -> str:
    """Human-readable lines for :func:`run` (one fact per line)."""
    it = mesh.intake
    loops = mesh.boundary_loops
    bb = rep["bbox_mm"]
    lines = [
        f"{mesh.name}: {rep['vertices']} vertices, {rep['faces']} faces, "
        f"bbox {bb[0]:.3f} x {bb[1]:.3f} x {bb[2]:.3f} mm, area {rep['area_mm2']:.4g} mm²",
        f"  boundary loops: {len(loops)} (outer {len(loops[0])} vertices"
        + (f", {len(loops) - 1} holes)" if len(loops) > 1 else ")"),
        f"  components: {rep['components']}"
        + (f" ({it.get('components_dropped', 0)} dropped)" if it.get("components_dropped") else ""),
        f"  intake: format {it.get('format')}, welded {it.get('welded', 0)} vertices, dropped "
        f"{it.get('dropped_degenerate', 0)} degenerate and {it.get('dropped_duplicate', 0)} "
        f"duplicate faces, split {it.get('pinch_vertices_split', 0)} weld-made pinch vertices",
        f"  orientation: tool side {it.get('tool_side')} -> +Z, {it.get('orientation')}, "
        f"{it.get('winding_flipped_faces', 0)} faces rewound, all flipped: "
        f"{'yes' if it.get('flipped_to_tool') else 'no'}; scale x{it.get('scale', 1.0):g} "
        f"({it.get('units')})",
    ]
    if it.get("holes_filled"):
        lines.append(f"  holes filled: {it['holes_filled']}")
    c = rep["curvature"]
    if c["k1_p50"] is not None:
        lines.append(f"  curvature (interior, 1/mm): k1 median {c['k1_p50']:.4g}, "
                     f"k2 median {c['k2_p50']:.4g}, |k| max {c['abs_max']:.4g}")
    else:
        lines.append("  curvature: not available")
    f = rep["flatten"]
    if f["method"] is not None:
        lines.append(f"  flattening: {f['method']}, {f['flipped']} flipped triangles, angle "
                     f"distortion p95 {f['angle_distortion_p95']:.3g} deg")
    else:
        lines.append("  flattening: not available")
    return "\n".join(lines)
