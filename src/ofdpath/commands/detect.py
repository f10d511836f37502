"""``ofdpath detect FIELD.npz``: classify one orientation field (curl/star/spiral/shear/none)."""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from pathlib import Path

from ofdpath.config import WINDOW_FRAC, ZETA
from ofdpath.errors import ConfigError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "detect", help="classify an orientation field (.npz) by moment invariants",
        description="Classify an orientation field (.npz with arrays vx, vy, optional mask) as curl, star, spiral, shear "
                    "or none, with the shear angle alpha (degrees).")
    p.add_argument("field", metavar="FIELD.npz", help="orientation field file")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--map", metavar="OUT.png", default=None,
                   help="also write the per-window detection map as a PNG")
    p.add_argument("--window-frac", type=float, default=WINDOW_FRAC, metavar="F",
                   help="sliding-window side as a fraction of the field (default: 2/3)")
    p.add_argument("--zeta", type=float, default=ZETA, metavar="Z",
                   help=f"classification threshold on the normalised distance (default: {ZETA:g})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # The stages are imported when the command runs, not with this module: cli imports every
    # command module to build its parser, and the stages are heavy to import
    # (ofdpath.field.moments 1.7 s with scipy.fft; python -X importtime on this machine, after
    # numpy).
    from ofdpath.field.fieldfile import load_field
    from ofdpath.field.moments import (MIN_EXPLAINED, PATTERNS, detect, point_distances,
                                       sample_points)
    from ofdpath.report.plot_detect import plot_detection

    if not (math.isfinite(args.window_frac) and 0.0 < args.window_frac <= 1.0):
        raise ConfigError(f"--window-frac must be in (0, 1], got {args.window_frac}")
    if not (math.isfinite(args.zeta) and args.zeta > 0):
        raise ConfigError(f"--zeta must be a positive number, got {args.zeta}")
    if args.map is not None and Path(args.map).suffix.lower() != ".png":
        raise ConfigError(f"--map {args.map}: the map is written as PNG (use a .png name)")
    vx, vy, mask = load_field(args.field)
    det = detect(vx, vy, mask, window_frac=args.window_frac, zeta=args.zeta,
                 with_map=args.map is not None)
    if args.map is not None:
        target = Path(args.map)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".png", dir=target.parent)
        os.close(fd)
        try:
            plot_detection(vx, vy, mask, det, tmp, title=None)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    pts = point_distances(vx, vy, mask, sample_points(det, vx.shape),
                          window_frac=args.window_frac)
    if args.json:
        out = det.to_json()
        out["sample_points"] = pts
        print(json.dumps(out))
        return 0
    h, w = vx.shape
    lines = [f"{args.field}: {w}x{h} cells, {int(mask.sum())} inside the mask, "
             f"window {det.window} cells"]
    head = f"pattern: {det.pattern}"
    if det.alpha_deg is not None:
        head += f"  (alpha = {det.alpha_deg:.2f} deg)"
    if det.beta_deg is not None:
        head += f"  (beta = {det.beta_deg:.2f} deg)"
    if det.centre_xy is not None:
        head += f"  centre x = {det.centre_xy[0]:.2f}, y = {det.centre_xy[1]:.2f}"
    lines.append(head)
    if det.confidence is not None:
        lines.append(f"confidence {det.confidence:.3f} (runner-up {det.runner_up} "
                     f"{det.probabilities[det.runner_up]:.3f}); significance Z2 {det.score:.1f} "
                     f">= {det.threshold:g}, explains {det.explained:.2f} of the coherence")
    else:
        lines.append(f"nearest template {max(det.probabilities, key=det.probabilities.get)}: "
                     f"significance Z2 {det.score:.1f} (needs {det.threshold:g}), explains "
                     f"{det.explained:.2f} of the coherence (needs {MIN_EXPLAINED:g})")
    lines.append("distances ||M - M0|| (paper's invariants; map threshold {:g}): ".format(args.zeta)
                 + "  ".join(f"{k} {v:.4f}" for k, v in det.distances.items()))
    lines.append(f"at sample points (Table 2/4 style, window {det.window} cells):")
    lines.append(f"  {'(row, col)':<14}" + "".join(f"{p:>9}" for p in PATTERNS))
    for r in pts:
        lines.append(f"  {'(%d, %d)' % (r['row'], r['col']):<14}"
                     + "".join(f"{r[p]:>9.4f}" for p in PATTERNS))
    if args.map is not None:
        lines.append(f"map: {args.map}")
    print("\n".join(lines))
    return 0
