"""Fingerprints of the reference programs, to show that a change moved nothing it should not.

Runs ``ofdpath demo``, ``ofdpath plan ../shared/data/19.stl --feed 10`` and ``ofdpath plan
../shared/data/nefertiti.off --fit 80`` (in parallel, one per core) and prints the SHA-256 of
each ``toolpath.nc`` and of its ``plan.json`` without the wall times (``timings_s`` and
``verify.time_s``), which vary from run to run; everything else in them is deterministic.
Run it before and after a change and compare the lines; ``--keep DIR`` keeps the outputs for a
``diff`` of the plan.json files.

Run: ``.venv/bin/python bench/reference_outputs.py [--keep DIR]``
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

DATA = Path(os.environ.get("OFDPATH_DATA")
            or Path(__file__).resolve().parents[2] / "shared" / "data")   # beside the repository
RUNS = {
    "demo": ["demo"],
    "crown": ["plan", str(DATA / "19.stl"), "--feed", "10"],
    "nefertiti": ["plan", str(DATA / "nefertiti.off"), "--fit", "80"],
}


def plan_json_without_times(path: Path) -> bytes:
    """plan.json with its wall times removed, keys sorted, as bytes."""
    summary = json.loads(path.read_text())
    summary.pop("timings_s", None)
    if summary.get("verify"):
        summary["verify"].pop("time_s", None)
    return json.dumps(summary, indent=1, sort_keys=True).encode()


def run(name: str, args: list[str], out: Path) -> tuple[str, str, str]:
    dest = out / name
    proc = subprocess.run([sys.executable, "-m", "ofdpath", *args, "--out", str(dest)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{name}: ofdpath {' '.join(args)} failed: {proc.stderr.strip()}")
    nc = hashlib.sha256((dest / "toolpath.nc").read_bytes()).hexdigest()
    pj = hashlib.sha256(plan_json_without_times(dest / "plan.json")).hexdigest()
    return name, nc, pj


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--keep", metavar="DIR", help="keep the outputs in DIR")
    args = ap.parse_args()
    missing = [p for a in RUNS.values() for p in a if p.startswith(str(DATA)) and not Path(p).exists()]
    if missing:
        raise SystemExit(f"shared meshes not found: {', '.join(missing)}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep) if args.keep else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        with ThreadPoolExecutor(max_workers=2) as pool:
            rows = list(pool.map(lambda kv: run(kv[0], kv[1], out), RUNS.items()))
    for name, nc, pj in rows:
        print(f"{name:10s} toolpath.nc {nc[:16]}  plan.json (no wall times) {pj[:16]}")


if __name__ == "__main__":
    main()
