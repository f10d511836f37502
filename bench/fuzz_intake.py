"""Fuzz campaign: hostile inputs through the command line for a given time, and the counts.

Each case runs ``ofdpath.cli.main`` in this process (stdout and stderr captured, every
warning turned into an error so that a leaked RuntimeWarning counts) on one generated input:

- mesh     byte-level mutations (overwrite, delete, insert, truncate) of a valid STL
           (binary and ASCII), OBJ, OFF or PLY (ASCII and binary) file, at coordinate scales
           from 1e-300 to 1e300, through ``inspect`` (with ``--fit`` or not)
- option   ``plan``'s numeric and choice options at 0, negative, NaN, inf, huge, tiny or text,
           up to the planner's up-front checks (``check_fits``; nothing is planned)
- machine  machine TOML files with keys of every type, through ``plan``'s checks
- gcode    random G-code lines through ``verify`` (1000 samples)

Each case is one of:

- correct  exit 0 (or ``verify``'s 3, a FAIL verdict), nothing on stderr
- clean    exit 2 and exactly one ``ofdpath: error:`` line on stderr (or argparse's
           ``ofdpath plan: error: argument ...``; for meshes, machine files and programs:
           naming the file)
- internal anything else: exit 1, a traceback, a warning, several lines, a message that does
           not name the file

Usage::

    .venv/bin/python bench/fuzz_intake.py [--seconds 60] [--seed 0] [--show 5]

Prints the counts per kind and in all, and the first internal errors (their inputs are kept
in the temporary directory printed with them).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import random
import tempfile
import time
import warnings
from collections import Counter
from pathlib import Path

import numpy as np

from ofdpath import cli
from ofdpath.surface.builtin import plane

MACHINE_KEYS = ["name", "kind", "description", "velocity_max", "acceleration_max",
                "rapid_velocity", "tilt_limits_deg", "pivot_offset_mm", "singular_cone_deg",
                "travel_mm"]
NUMERIC_OPTIONS = ["--tool-radius", "--scallop", "--feed", "--field-size", "--verify-samples",
                   "--seed", "--scale", "--fit", "--chord-tol", "--max-step", "--kin-tol",
                   "--shank-length", "--holder-diameter", "--angle", "--max-tilt"]
CHOICE_OPTIONS = ["--units", "--tool-side", "--machine", "--strategy", "--axis", "--flatten"]


def hostile_number(rng: random.Random) -> str:
    return rng.choice(["0", "-1", "nan", "inf", "-inf", "1e300", "1e-300", "1e9", "1e-9",
                       "2000000000", "4096", "abc", "", "1e", "0x10", "1_0", "9" * 400,
                       repr(rng.uniform(-100, 100)), str(rng.randint(-10, 5000))])


def mesh_bytes(rng: random.Random, fmt: str) -> bytes:
    import trimesh

    V, F = plane(30.0, rng.randint(2, 12))
    V = V.copy()
    V[:, 2] = rng.uniform(0, 8) * np.sin(V[:, 0] / 5) * np.cos(V[:, 1] / 7)
    V *= rng.choice([1e-300, 1e-9, 1e-3, 1.0, 25.4, 1e4, 1e100, 1e160, 1e300])
    m = trimesh.Trimesh(V, F, process=False)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        kind = {"stl": rng.choice(["stl", "stl_ascii"]), "obj": "obj", "off": "off",
                "ply": "ply"}[fmt]
        data = m.export(file_type=kind, **({"encoding": rng.choice(["ascii", "binary"])}
                                           if fmt == "ply" else {}))
    data = data if isinstance(data, bytes) else data.encode()
    b = bytearray(data)
    for _ in range(rng.choice([0, 0, 1, 2, 5, 20])):
        if not b:
            break
        i = rng.randrange(len(b))
        op = rng.randrange(5)
        if op == 0:
            b[i] = rng.randrange(256)
        elif op == 1:
            del b[i:i + rng.randint(1, 64)]
        elif op == 2:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 3:
            del b[i:]
        else:
            b[i:i] = rng.choice([b"nan", b"inf", b"1e999", b"-", b"\n", b"\x00", b"\xe9"])
    return bytes(b)


def machine_text(rng: random.Random) -> str:
    values = ['"xyzac-trt"', '"xyzbc-trt"', '["xyzac-trt"]', "1", "-1", "true", '"x"', "nan",
              "1e9", "[275, 275, 275, 100, 150]", "[5000, 5000, 5000, 1000, 1000]",
              "[1e9, 0, 0]", "[-120, 120]", "[0, 0]", "[]", "{x = [0, 1]}",
              "{x = [-380, 380], y = [-200, 200], z = [-250, 250]}"]
    lines = ['kind = "xyzac-trt"', "velocity_max = [275, 275, 275, 100, 150]",
             "acceleration_max = [5000, 5000, 5000, 1000, 1000]"]
    for key in rng.sample(MACHINE_KEYS, rng.randint(0, 4)):
        lines = [ln for ln in lines if not ln.startswith(key + " ")]
        lines.append(f"{key} = {rng.choice(values)}")
    if rng.random() < 0.1:
        lines.append("= broken")
    return "\n".join(lines) + "\n"


def gcode_text(rng: random.Random) -> str:
    words = ["G0", "G1", "G93", "G94", "G20", "G21", "M30", "F0", "F-5", "F600", "S100",
             "(c)", "G5", "Xnan", "X" + "9" * 400, "Q1"]
    lines = ["G21 G90", "G0 X0 Y0 Z10 A0 C0"]
    for _ in range(rng.randint(0, 20)):
        parts = []
        for _ in range(rng.randint(1, 5)):
            if rng.random() < 0.6:
                parts.append(f"{rng.choice('XYZACBF')}{rng.uniform(-20, 20):.4f}")
            else:
                parts.append(rng.choice(words))
        lines.append(" ".join(parts))
    return "\n".join(lines + ["M30"]) + "\n"


def run(argv: list[str]) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = cli.main(argv)
            except SystemExit as stop:
                rc = stop.code if isinstance(stop.code, int) else 1
            except BaseException as exc:   # noqa: BLE001 - a crash is what is counted
                rc = -1
                err.write(f"{type(exc).__name__}: {exc}\n")
    return rc, err.getvalue()


def judge(rc: int, err: str, name: str | None) -> str:
    lines = err.strip().splitlines()
    if rc in (0, 3) and not lines:      # 3: verify's FAIL verdict, a result too
        return "correct"
    # "ofdpath: error: ..." or argparse's "ofdpath plan: error: argument ...".
    if rc == 2 and len(lines) == 1 and lines[0].startswith("ofdpath") \
            and ": error: " in lines[0] and (name is None or name in lines[0]):
        return "clean"
    return "internal"


def one_case(rng: random.Random, d: Path, k: int) -> tuple[str, str, list[str], str | None]:
    kind = rng.choice(["mesh", "mesh", "option", "machine", "gcode"])
    base = d / "base.stl"
    if kind == "mesh":
        fmt = rng.choice(["stl", "obj", "off", "ply"])
        p = d / f"case{k}.{fmt}"
        p.write_bytes(mesh_bytes(rng, fmt))
        argv = ["inspect", str(p)] + (["--fit", "30"] if rng.random() < 0.4 else [])
        return kind, str(p), argv, p.name
    if kind == "option":
        opt = rng.choice(NUMERIC_OPTIONS + CHOICE_OPTIONS)
        argv = ["plan", str(base), f"{opt}={hostile_number(rng)}", "--out", str(d / "o")]
        return kind, " ".join(argv[2:3]), argv, None
    if kind == "machine":
        p = d / f"case{k}.toml"
        p.write_text(machine_text(rng))
        argv = ["plan", str(base), "--machine", str(p), "--out", str(d / "o")]
        return kind, str(p), argv, p.name
    p = d / f"case{k}.nc"
    p.write_text(gcode_text(rng))
    argv = ["verify", str(base), str(p), "--samples", "1000"]
    return kind, str(p), argv, p.name


def dry_plan(args) -> int:
    """`plan` up to the planner's up-front checks: the options, the mesh, the machine and
    the sizes, and nothing planned (a fuzz case must not run for a minute)."""
    from ofdpath.commands.plan import config_from_args
    from ofdpath.machine.machines import load_machine
    from ofdpath.plan.planner import check_fits

    config = config_from_args(args)
    check_fits(cli.load_mesh_from_args(args, args.mesh), config, load_machine(config.machine))
    return 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--show", type=int, default=3, help="internal errors to print per kind")
    a = ap.parse_args()
    rng = random.Random(a.seed)
    d = Path(tempfile.mkdtemp(prefix="ofdpath-fuzz-"))
    V, F = plane(30.0, 12)
    V = V.copy()
    V[:, 2] = 2 * np.sin(V[:, 0] / 5)
    rec = np.zeros(len(F), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = V[F]
    (d / "base.stl").write_bytes(b" " * 80 + np.uint32(len(F)).tobytes() + rec.tobytes())
    # `plan` cases stop after the up-front checks.
    import ofdpath.commands.plan as plan_cmd

    plan_cmd.run = lambda args: dry_plan(args)
    counts: Counter = Counter()
    bad: list[str] = []
    t0 = time.perf_counter()
    k = 0
    while time.perf_counter() - t0 < a.seconds:
        kind, what, argv, name = one_case(rng, d, k)
        rc, err = run(argv)
        verdict = judge(rc, err, name)
        counts[(kind, verdict)] += 1
        if verdict == "internal" and sum(b[0] == kind for b in bad) < a.show:
            bad.append((kind, f"  {kind} {what}: rc {rc}: {err.strip()[:300]}"))
        k += 1
    wall = time.perf_counter() - t0
    kinds = sorted({kd for kd, _ in counts})
    print(f"fuzz campaign: {k} cases in {wall:.1f} s (seed {a.seed}), inputs in {d}")
    print(f"{'kind':<8} {'cases':>6} {'clean':>6} {'correct':>8} {'internal':>9}")
    for kd in kinds + ["all"]:
        pick = [kd] if kd != "all" else kinds
        c = {v: sum(counts[(x, v)] for x in pick) for v in ("clean", "correct", "internal")}
        print(f"{kd:<8} {sum(c.values()):>6} {c['clean']:>6} {c['correct']:>8} "
              f"{c['internal']:>9}")
    if bad:
        print("first internal errors:")
        print("\n".join(b[1] for b in bad))


if __name__ == "__main__":
    main()
