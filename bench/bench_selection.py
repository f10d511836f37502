"""A face selected on a part, planned with the rest of the part as an obstacle: prints the
selected patch's verification and how deep the program cuts into the faces it leaves.

Runs ``ofdpath plan ../shared/data/nefertiti.off --fit 80 --boundary POLY.json`` with an
ellipse (22 x 30 mm half-axes about the part's centre) around the face, then simulates the
program against samples of the unselected faces only: ``min residual`` below -0.01 mm would
be a cut into a face the program does not finish.

Run: ``.venv/bin/python bench/bench_selection.py [--out DIR]``
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def untouched(part_path: Path, plan_dir: Path, *, fit: float, samples: int = 200000) -> dict:
    """The program of ``plan_dir`` against samples of the part's faces it does not finish."""
    from ofdpath.check.verify import verify_moves
    from ofdpath.config import ToolConfig
    from ofdpath.machine.gcode import read_program
    from ofdpath.machine.machines import load_machine
    from ofdpath.surface.intake import Mesh, load_mesh, place_on_table
    from ofdpath.surface.read import read_file

    summary = json.loads((plan_dir / "plan.json").read_text())
    part = place_on_table(load_mesh(part_path, fit_mm=fit, closed=True))
    Vs, Fs, _ = read_file(plan_dir / "surface.stl", "surface.stl")
    done = Vs[Fs].mean(axis=1)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(done).query(part.V[part.F].mean(axis=1))
    rest = np.flatnonzero(d > 1e-3)   # surface.stl holds float32 coordinates
    other = Mesh(part.V, part.F[rest], part.path, {})
    machine = load_machine(summary["params"]["machine"])
    t = summary["params"]["tool"]
    tool = ToolConfig(radius_mm=t["radius_mm"], scallop_mm=t["scallop_mm"], feed_mm_s=t["feed_mm_s"])
    moves = read_program((plan_dir / "toolpath.nc").read_text(), machine)
    v = verify_moves(other.V, other.F, other.vertex_normals, moves.joints, moves.rapid, tool=tool,
                     machine=machine, samples=samples, obstacle=(part.V, part.F))
    res = v.residual[np.isfinite(v.residual)]
    return {"unselected_faces": int(len(rest)), "samples": int(len(v.residual)),
            "min_residual_mm": round(float(res.min()), 5) if len(res) else None,
            "below_0.01_mm": int(np.count_nonzero(v.residual < -0.01)),
            "max_gouge_mm": round(v.max_gouge_mm, 5), "rapid_contacts": v.rapid_contacts}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=None, help="keep the plan in DIR")
    args = ap.parse_args()
    mesh = DATA / "nefertiti.off"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "plan"
        poly = Path(tmp) / "face.json"
        poly.write_text(json.dumps([[22 * math.cos(2 * math.pi * k / 24),
                                     30 * math.sin(2 * math.pi * k / 24)] for k in range(24)]))
        cmd = [sys.executable, "-m", "ofdpath", "plan", str(mesh), "--fit", "80", "--boundary",
               str(poly), "--out", str(out), "--quiet"]
        subprocess.run(cmd, check=True)
        s = json.loads((out / "plan.json").read_text())
        print("selection", json.dumps(s["part"]["selection"]))
        print("verify   ", json.dumps(s["verify"]))
        print("time_s   ", s["toolpath"]["time_s"])
        print("untouched", json.dumps(untouched(mesh, out, fit=80.0)))


if __name__ == "__main__":
    main()
