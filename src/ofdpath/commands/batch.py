"""`ofdpath batch MESH...`: plan many parts with identical settings in parallel.

Each part is planned as ``ofdpath plan`` plans it and written into ``DIR/<mesh stem>/`` by
the same writer (:func:`ofdpath.commands.plan.write_plan_outputs`); ``DIR/batch.json`` and
``DIR/batch.csv`` hold one row per part. The work itself is :func:`ofdpath.batch.run_batch`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ofdpath.cli import intake_kwargs
from ofdpath.commands.plan import add_plan_options, config_from_args, write_plan_outputs
from ofdpath.errors import ConfigError
from ofdpath.outputs import check_out_dir

DEFAULT_OUT = "out/batch"


def _retarget_plan_options(p: argparse.ArgumentParser) -> None:
    """Adjust the options borrowed from `plan` to a batch (--out, --json, --save-field)."""
    for a in p._actions:
        if a.dest == "out":
            a.help = f"batch directory: one sub-directory per part, batch.json, batch.csv (default: {DEFAULT_OUT})"
        elif a.dest == "json":
            a.help = "print batch.json instead of the table"
        elif a.dest == "save_field":
            a.help = argparse.SUPPRESS
        elif a.dest == "quiet":
            a.help = "no progress lines"
    p.set_defaults(out=DEFAULT_OUT)


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def progress_line(row: dict, done: int, total: int) -> str:
    """One line for a finished part."""
    head = f"[{done:>{len(str(total))}}/{total}] {row['part']}"
    if row["status"] == "ok":
        return (f"{head}: ok, {row['strategy']}, {row['n_cc']} CC, machine {row['time_s']:.1f} s, "
                f"wall {row['wall_s']:.1f} s")
    return f"{head}: {row['status']}: {row['message']}"


def format_table(result) -> str:
    """The final table: one line per part, then the failures and the throughput."""
    cols = [("part", "<", lambda r: r["part"]), ("status", "<", lambda r: r["status"]),
            ("pattern", "<", lambda r: r["pattern"] or "-"),
            ("strategy", "<", lambda r: r["strategy"] or "-"),
            ("CC", ">", lambda r: _fmt(r["n_cc"], "d")),
            ("length mm", ">", lambda r: _fmt(r["length_mm"], ".1f")),
            ("time s", ">", lambda r: _fmt(r["time_s"], ".1f")),
            ("scallop mm", ">", lambda r: _fmt(r["max_scallop_mm"], ".4f")),
            ("ok %", ">", lambda r: _fmt(None if r["scallop_ok_fraction"] is None
                                         else 100 * r["scallop_ok_fraction"], ".2f")),
            ("gouge mm", ">", lambda r: _fmt(r["max_gouge_mm"], ".4f")),
            ("reach %", ">", lambda r: _fmt(None if r["reachable_fraction"] is None
                                            else 100 * r["reachable_fraction"], ".1f")),
            ("wall s", ">", lambda r: _fmt(r["wall_s"], ".1f"))]
    cells = [[f(r) for _, _, f in cols] for r in result.rows]
    widths = [max([len(h)] + [len(c[k]) for c in cells]) for k, (h, _, _) in enumerate(cols)]
    line = lambda vals: "  ".join(f"{v:{a}{w}}" for v, (_, a, _), w in zip(vals, cols, widths))
    out = [line([h for h, _, _ in cols]), "  ".join("-" * w for w in widths)]
    out += [line(c) for c in cells]
    bad = [r for r in result.rows if r["status"] != "ok"]
    if bad:
        out.append("")
        out += [f"{r['part']}: {r['status']}: {r['message']}" for r in bad]
    c = result.counts
    machine_s = sum(r["time_s"] for r in result.rows if r["time_s"] is not None)
    out.append("")
    out.append(f"{len(result.rows)} parts: {c['ok']} ok, {c['bad-input']} bad input, "
               f"{c['internal-error']} internal errors; machine time {machine_s:.1f} s")
    out.append(f"wall {result.wall_s:.1f} s with {result.jobs} jobs: "
               f"{result.parts_per_hour:.0f} parts per hour")
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    # ofdpath.batch imports the planner, the stage modules and a process pool: ~400 ms
    # (python -X importtime) against a ~270 ms start-up; only `batch` needs them.
    from ofdpath.batch import BatchInterrupted, expand_inputs, run_batch, write_batch_files

    if args.save_field:
        raise ConfigError("--save-field: one field file cannot hold a batch; "
                          "use `ofdpath plan --save-field` on the part")
    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs}: must be at least 1")
    if args.scheduler is not None:
        from ofdpath.batch import parse_scheduler

        parse_scheduler(args.scheduler)   # a bad address is a usage error before any work
        if args.jobs is not None:
            raise ConfigError(f"--jobs {args.jobs}: not with --scheduler "
                              "(the cluster's workers do the work)")
    config = config_from_args(args)
    check_out_dir(args.out)
    paths = expand_inputs(args.meshes)
    quiet = args.quiet or args.json

    def on_done(row: dict, done: int, total: int) -> None:
        print(progress_line(row, done, total), file=sys.stderr, flush=True)

    try:
        result = run_batch(paths, args.out, config, write=write_plan_outputs,
                           load_options=intake_kwargs(args), jobs=args.jobs,
                           on_done=None if quiet else on_done, scheduler=args.scheduler,
                           resume=args.resume)
    except BatchInterrupted as stop:
        # What finished is kept and listed; the parts in progress left nothing.
        result = stop.result
        if Path(args.out).is_dir():
            write_batch_files(result, args.out)
        print(f"ofdpath: interrupted: {len(result.rows)} of {len(paths)} parts finished, "
              f"listed in {Path(args.out) / 'batch.json'}", file=sys.stderr)
        return result.exit_code
    write_batch_files(result, args.out)
    if args.json:
        print(json.dumps(result.to_json(), indent=2, default=str))
    else:
        print(format_table(result))
        print(f"written   {Path(args.out)}/: one directory per part, batch.json, batch.csv")
    return result.exit_code


def register(sub) -> None:
    p = sub.add_parser("batch", help="plan many parts with identical settings in parallel",
                       description="Plan every MESH with the same settings in worker processes "
                                   "(units: mm, s, deg). Each part is written into DIR/<mesh stem>/ "
                                   "as `ofdpath plan` writes it; DIR/batch.json and DIR/batch.csv "
                                   "list every part. Exit code 0 all parts planned, 2 a part had "
                                   "bad input, 1 an internal error, 130 interrupted (batch.json "
                                   "lists the parts that finished).")
    p.add_argument("meshes", nargs="+", metavar="MESH",
                   help="STL, OBJ, PLY or OFF files, directories (every such file directly inside) "
                        "or quoted glob patterns")
    add_plan_options(p)
    _retarget_plan_options(p)
    g = p.add_argument_group("batch")
    g.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes, one BLAS/numba thread each (default: number of cores)")
    g.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="plan the parts on a Dask cluster instead: tcp://HOST:PORT of a running "
                        "scheduler (workers must see the mesh files), or local:N to start N "
                        "single-threaded worker processes here; this process writes every part "
                        "(needs the 'cluster' extra: pip install 'ofdpath[cluster]')")
    g.add_argument("--resume", action="store_true",
                   help="skip the parts whose directory already holds the outputs of the same "
                        "settings and mesh bytes (plan.json's settings_sha256); plan the rest")
    p.set_defaults(func=run)
