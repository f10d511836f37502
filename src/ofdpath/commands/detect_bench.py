"""``ofdpath detect-bench``: the paper's Table 1 (detection rates under noise), reproduced.

Every sample is a synthetic template field (star, curl, spiral, shear) with a random rotation,
a random offset of the singularity inside the central window (up to a quarter of the window
side along each axis), a random spiral angle (|β| in 20°–70°, either sign) and shear angle,
random per-cell sign flips and vector lengths, on a square, disk, ellipse or notched mask in
turn, degraded by zero-mean Gaussian noise of standard deviation σ added to the vector
components before renormalising; the grid side is drawn in the size range. Pure-noise fields
on the same masks give the false-positive rate of the ``none`` threshold.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from ofdpath.config import MAX_FIELD_SIZE, WINDOW_FRAC, ZETA, check_seed
from ofdpath.errors import ConfigError

# ofdpath.field.moments is imported in the functions that use it, not with this module: cli
# imports every command module to build its parser, and moments costs 1.7 s of import with
# scipy.fft (python -X importtime on this machine, after numpy).

#: Table 1 of the paper: detection rate (%) at σ = 0.2, 0.3, 0.4.
PAPER_TABLE1 = {
    "star": {0.2: 100, 0.3: 98, 0.4: 86},
    "curl": {0.2: 100, 0.3: 94, 0.4: 88},
    "spiral": {0.2: 98, 0.3: 96, 0.4: 84},
    "shear": {0.2: 98, 0.3: 92, 0.4: 90},
}
KINDS = ("star", "curl", "spiral", "shear")
SPIRAL_BETA_BENCH_DEG = (20.0, 70.0)


def _angle_err_deg(a: float, b: float, period: float = 180.0) -> float:
    d = (a - b) % period
    return min(d, period - d)


def _sizes(size) -> tuple[int, int]:
    if isinstance(size, (tuple, list)):
        lo, hi = (int(size[0]), int(size[-1]))
    else:
        lo = hi = int(size)
    return lo, hi


def sample_params(kind: str, size: int, rng: np.random.Generator, index: int,
                  window_frac: float = WINDOW_FRAC) -> dict:
    """Random parameters of one bench sample (the keyword arguments of ``synthetic_field``):
    the singularity up to a quarter window off the grid centre along each axis, a random
    rotation, spiral angle (|β| 20°–70°, either sign) and shear angle, a random mask shape
    (``SYNTHETIC_MASKS``), random vector lengths and sign flips."""
    from ofdpath.field.moments import SYNTHETIC_MASKS, window_side

    side = window_side((size, size), window_frac)
    c0 = (size - 1) / 2.0
    off = rng.uniform(-side / 4.0, side / 4.0, 2)
    lo, hi = SPIRAL_BETA_BENCH_DEG
    beta = float(rng.uniform(lo, hi) * rng.choice([-1.0, 1.0]))
    return {
        "kind": kind,
        "size": size,
        "centre": (float(c0 + off[0]), float(c0 + off[1])),
        "rotation_deg": float(rng.uniform(0.0, 360.0)),
        "beta_deg": beta,
        "alpha_deg": float(rng.uniform(-90.0, 90.0)),
        "mask": SYNTHETIC_MASKS[index % len(SYNTHETIC_MASKS)],
        "flip": True,
        "magnitude": "random",
    }


def run_bench(*, samples: int = 50, sigmas=(0.2, 0.3, 0.4), size=128, seed: int = 0,
              window_frac: float = WINDOW_FRAC, zeta: float = ZETA) -> dict:
    """Detection rates per template and σ, and the false-positive rate on pure noise.

    ``size`` is a grid side or a ``(lo, hi)`` range: each sample draws its side in it.

    Returns
    -------
    dict
        ``{"size": [lo, hi], "samples", "seed", "rows": [{"pattern", "sigma", "rate_pct",
        "paper_pct", "confusions": {pattern: count}, "alpha_err_deg_max" |
        "beta_err_deg_max" | "centre_err_cells_max", "confidence_mean",
        "confidence_wrong_max", "time_ms_per_field"}], "noise": {"samples", "false_pos_pct",
        "z2_centred_q99", "z2_shear_q99", "thresholds"}}``. Noise fields have no σ: one
        row per table.
    """
    from ofdpath.field.moments import NONE_Z2, detect, synthetic_field

    lo_s, hi_s = _sizes(size)
    rows = []
    for sigma in sigmas:
        for ki, kind in enumerate(KINDS):
            rng = np.random.default_rng([seed, ki, int(round(sigma * 1000)), lo_s, hi_s])
            conf: dict[str, int] = {}
            errs, c_ok, c_bad = [], [], []
            t_total = 0.0
            hits = 0
            for s in range(samples):
                n = int(rng.integers(lo_s, hi_s + 1))
                prm = sample_params(kind, n, rng, s, window_frac)
                rot = prm["rotation_deg"]
                vx, vy, m = synthetic_field(sigma=sigma, rng=rng, **prm)
                t0 = time.perf_counter()
                det = detect(vx, vy, m, window_frac=window_frac, zeta=zeta)
                t_total += time.perf_counter() - t0
                conf[det.pattern] = conf.get(det.pattern, 0) + 1
                if det.pattern != kind:
                    if det.confidence is not None:
                        c_bad.append(det.confidence)
                    continue
                hits += 1
                c_ok.append(det.confidence)
                if kind == "shear":
                    errs.append(_angle_err_deg(det.alpha_deg, prm["alpha_deg"] + rot))
                elif kind == "spiral":
                    errs.append(_angle_err_deg(det.beta_deg, prm["beta_deg"]))
                else:
                    cx, cy = prm["centre"]
                    errs.append(math.hypot(det.centre_xy[0] - cx, det.centre_xy[1] - cy))
            row = {
                "pattern": kind,
                "sigma": float(sigma),
                "rate_pct": 100.0 * hits / samples,
                "paper_pct": PAPER_TABLE1[kind].get(round(float(sigma), 1)),
                "confusions": conf,
                "confidence_mean": float(np.mean(c_ok)) if c_ok else None,
                "confidence_wrong_max": float(max(c_bad)) if c_bad else None,
                "time_ms_per_field": 1e3 * t_total / samples,
            }
            key = {"shear": "alpha_err_deg_max", "spiral": "beta_err_deg_max"}.get(
                kind, "centre_err_cells_max")
            row[key] = float(max(errs)) if errs else None
            rows.append(row)
    # Pure noise: how often a template is named (the threshold's false-positive rate).
    rng = np.random.default_rng([seed, 7, lo_s, hi_s])
    named, zc, zs = 0, [], []
    n_noise = samples * len(KINDS)
    for s in range(n_noise):
        n = int(rng.integers(lo_s, hi_s + 1))
        prm = sample_params("noise", n, rng, s, window_frac)
        vx, vy, m = synthetic_field(rng=rng, **prm)
        det = detect(vx, vy, m, window_frac=window_frac, zeta=zeta)
        named += det.pattern != "none"
        (zs if det.probabilities["shear"] > 0.5 else zc).append(det.score)
    noise = {"samples": n_noise, "false_pos_pct": 100.0 * named / n_noise,
             "z2_centred_q99": float(np.quantile(zc, 0.99)) if zc else None,
             "z2_shear_q99": float(np.quantile(zs, 0.99)) if zs else None,
             "thresholds": dict(NONE_Z2)}
    return {"size": [lo_s, hi_s], "samples": samples, "seed": seed, "rows": rows,
            "noise": noise}


def sample_point_distances(*, size: int = 128, sigma: float = 0.2, seed: int = 0,
                           window_frac: float = WINDOW_FRAC) -> dict:
    """Table 2/4 style: the paper's template distances of the windows at the 4 sample points
    of :func:`ofdpath.field.moments.sample_points`, one centred field per kind."""
    from ofdpath.field.moments import detect, point_distances, sample_points, synthetic_field

    rng = np.random.default_rng([seed, 99])
    out = {}
    for kind in KINDS:
        prm = sample_params(kind, size, rng, 0, window_frac)
        prm["centre"] = ((size - 1) / 2.0, (size - 1) / 2.0)
        vx, vy, m = synthetic_field(sigma=sigma, rng=rng, **prm)
        det = detect(vx, vy, m, window_frac=window_frac)
        out[kind] = point_distances(vx, vy, m, sample_points(det, vx.shape),
                                    window_frac=window_frac)
    return out


def _size_text(res: dict) -> str:
    lo, hi = res["size"]
    return f"{lo}x{lo}" if lo == hi else f"{lo}-{hi} cells across"


def format_table(res: dict) -> str:
    sig = sorted({r["sigma"] for r in res["rows"]})
    lines = [f"Detection rate (%), {res['samples']} samples per cell, {_size_text(res)}, "
             f"random masks, lengths, flips, seed {res['seed']}  (ours / paper Table 1)"]
    lines.append("pattern  " + "".join(f"{'sigma=' + format(s, 'g'):>16}" for s in sig)
                 + f"{'confidence':>12}{'ms/field':>10}")
    by = {(r["pattern"], r["sigma"]): r for r in res["rows"]}
    for kind in KINDS:
        cells = []
        for s in sig:
            r = by[(kind, s)]
            p = "-" if r["paper_pct"] is None else f"{r['paper_pct']:g}"
            cells.append(f"{r['rate_pct']:>9.1f} / {p:>4}")
        ms = np.mean([by[(kind, s)]["time_ms_per_field"] for s in sig])
        cm = [by[(kind, s)]["confidence_mean"] for s in sig]
        cm = [c for c in cm if c is not None]
        ctxt = f"{np.mean(cm):.3f}" if cm else "-"
        lines.append(f"{kind:<9}" + "".join(f"{c:>16}" for c in cells) + f"{ctxt:>12}"
                     + f"{ms:>10.1f}")
    avg = []
    for s in sig:
        ours = np.mean([by[(k, s)]["rate_pct"] for k in KINDS])
        pap = [by[(k, s)]["paper_pct"] for k in KINDS]
        p = "-" if None in pap else f"{np.mean(pap):.0f}"
        avg.append(f"{ours:>9.1f} / {p:>4}")
    lines.append(f"{'average':<9}" + "".join(f"{c:>16}" for c in avg))
    nz = res["noise"]
    thr = nz["thresholds"]
    q = "  ".join(f"{k} {v:.1f}" for k, v in (("centred", nz["z2_centred_q99"]),
                                              ("shear", nz["z2_shear_q99"])) if v is not None)
    lines.append(f"pure noise: {nz['false_pos_pct']:.2f} % named a template "
                 f"({nz['samples']} fields; thresholds Z2 centred {thr['centred']:g}, shear "
                 f"{thr['shear']:g}; noise Z2 99th percentile {q})")
    miss = [f"{r['pattern']}@{r['sigma']:g}: {r['confusions']}" for r in res["rows"]
            if r["rate_pct"] < 100]
    if miss:
        lines.append("misclassified: " + "; ".join(miss))
    wrong = [r["confidence_wrong_max"] for r in res["rows"]
             if r["confidence_wrong_max"] is not None]
    if wrong:
        lines.append(f"highest confidence of a wrong answer: {max(wrong):.3f}")
    acc = []
    for kind, key, unit in (("shear", "alpha_err_deg_max", "deg"),
                            ("spiral", "beta_err_deg_max", "deg"),
                            ("curl", "centre_err_cells_max", "cells"),
                            ("star", "centre_err_cells_max", "cells")):
        vals = [by[(kind, s)][key] for s in sig if by[(kind, s)][key] is not None]
        if vals:
            acc.append(f"{kind} {key.split('_err')[0]} error max {max(vals):.2f} {unit}")
    lines.append("accuracy of detected fields: " + ", ".join(acc))
    return "\n".join(lines)


def format_points(pts: dict, sigma: float) -> str:
    from ofdpath.field.moments import PATTERNS

    lines = [f"Distances ||M - M0|| at 4 sample points (Table 2/4 style), sigma={sigma:g}"]
    for kind, rows in pts.items():
        lines.append(f"  {kind} field      " + "".join(f"{p:>9}" for p in PATTERNS))
        for r in rows:
            lines.append(f"    (row {r['row']:>3}, col {r['col']:>3})"
                         + "".join(f"{r[p]:>9.4f}" for p in PATTERNS))
    return "\n".join(lines)


#: The two tables ``detect-bench`` prints without ``--size``: large fields at the given σ
#: (Table 1's), and small windows (what the detection map sees on a real surface) at σ 0.8.
LARGE_SIZES = (96, 200)
SMALL_SIZES = (16, 24)
SMALL_SIGMA = 0.8


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "detect-bench", help="reproduce Table 1: detection rates of noisy synthetic patterns",
        description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=50, help="random samples per cell (default: 50)")
    p.add_argument("--sigma", type=float, nargs="+", default=[0.2, 0.3, 0.4],
                   help="noise standard deviations (default: 0.2 0.3 0.4)")
    p.add_argument("--size", type=int, nargs="+", default=None, metavar="N",
                   help="grid side in cells, or two numbers LO HI (each sample draws its side "
                        "in the range); default: two tables, 96-200 cells at --sigma and "
                        "16-24 cells at sigma 0.8")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--window-frac", type=float, default=WINDOW_FRAC, metavar="F",
                   help="window side as a fraction of the field (default: 2/3)")
    p.add_argument("--zeta", type=float, default=ZETA, metavar="Z",
                   help=f"per-window map threshold (default: {ZETA:g})")
    p.add_argument("--json", action="store_true", help="print JSON instead of the table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.samples < 1:
        raise ConfigError(f"--samples must be at least 1, got {args.samples}")
    if args.size is not None:
        if len(args.size) > 2:
            raise ConfigError(f"--size takes one or two numbers, got {len(args.size)}")
        if min(args.size) < 16:
            raise ConfigError(f"--size must be at least 16, got {min(args.size)}")
        if max(args.size) > MAX_FIELD_SIZE:
            raise ConfigError(f"--size must be at most {MAX_FIELD_SIZE} (the largest "
                              f"--field-size), got {max(args.size)}")
        if args.size[0] > args.size[-1]:
            raise ConfigError(f"--size LO HI needs LO <= HI, got {args.size[0]} {args.size[-1]}")
    check_seed(args.seed)
    for s in args.sigma:
        if not (math.isfinite(s) and s >= 0):
            raise ConfigError(f"--sigma must be non-negative, got {s}")
    if not (0.0 < args.window_frac <= 1.0):
        raise ConfigError(f"--window-frac must be in (0, 1], got {args.window_frac}")
    if not (math.isfinite(args.zeta) and args.zeta > 0):
        raise ConfigError(f"--zeta must be positive, got {args.zeta}")
    if args.size is None:
        runs = [(LARGE_SIZES, tuple(args.sigma)), (SMALL_SIZES, (SMALL_SIGMA,))]
    else:
        runs = [(tuple(args.size), tuple(args.sigma))]
    tables = [run_bench(samples=args.samples, sigmas=sig, size=size, seed=args.seed,
                        window_frac=args.window_frac, zeta=args.zeta) for size, sig in runs]
    pt_size = 128 if args.size is None else int(args.size[0])
    pts = sample_point_distances(size=pt_size, sigma=args.sigma[0], seed=args.seed,
                                 window_frac=args.window_frac)
    if args.json:
        res = dict(tables[0])
        res["tables"] = tables
        res["sample_points"] = {"sigma": args.sigma[0], "size": pt_size, "points": pts}
        print(json.dumps(res, indent=2))
    else:
        for t in tables:
            print(format_table(t))
            print()
        print(format_points(pts, args.sigma[0]))
    return 0
