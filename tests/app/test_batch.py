"""`ofdpath batch`: many parts in worker processes, each exactly as `ofdpath plan` writes it."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ofdpath.surface import builtin as surfaces
from ofdpath.batch import (STATUS_BAD_INPUT, STATUS_INTERNAL, STATUS_OK, WORKER_THREAD_ENV,
                           expand_inputs, part_names, run_batch, worker_pool)
from ofdpath.commands.plan import write_plan_outputs
from ofdpath.config import PlanConfig
from ofdpath.errors import ConfigError

from helpers import run_cli, write_mesh

FAST = ["--verify-samples", "5000", "--quiet"]
#: For the tests where the good parts only have to be planned (a bad part beside them, an
#: interrupted batch): one strategy and no simulation.
PLAN_ONLY = ["--strategy", "zigzag", "--no-verify", "--quiet"]


@pytest.fixture(scope="module")
def parts(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("parts")
    V, F = surfaces.sphere_cap(30.0, 35.0, 10)
    cap = write_mesh(d / "cap.stl", V, F)
    V, F = surfaces.cylinder_patch(15.0, 30.0, 50.0, n_around=21, n_along=21)
    cyl = write_mesh(d / "cyl.stl", V, F)
    V, F = surfaces.height_field(lambda x, y: 3 * np.sin(x / 8) * np.cos(y / 10),
                                 (-20, 20), (-15, 15), 21, 17)
    wave = write_mesh(d / "wave.stl", V, F)
    return {"cap": cap, "cyl": cyl, "wave": wave}


@pytest.fixture(scope="module")
def batch3(parts, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "run"
    rc, stdout, stderr = run_cli(["batch", *map(str, parts.values()), "--out", str(out),
                                "--jobs", "2", "--verify-samples", "5000"])
    return rc, stdout, stderr, out


@pytest.mark.slow
def test_batch_writes_every_part_like_plan(batch3, parts):
    rc, stdout, stderr, out = batch3
    assert rc == 0, stderr
    for name in parts:
        for f in ("toolpath.nc", "plan.json", "cc.csv", "surface.stl", "report.html"):
            assert (out / name / f).is_file(), (name, f)
        assert (out / name / "toolpath.nc").read_text().rstrip().endswith("M30")
    doc = json.loads((out / "batch.json").read_text())
    rows = doc["parts"]
    assert [r["part"] for r in rows] == list(parts)          # input order, whatever finished first
    assert all(r["status"] == STATUS_OK and r["message"] == "" for r in rows)
    assert doc["counts"] == {"ok": 3, "bad-input": 0, "internal-error": 0}
    assert doc["jobs"] == 2
    for r in rows:
        s = json.loads((out / r["part"] / "plan.json").read_text())
        assert r["n_cc"] == s["toolpath"]["n_cc"] > 0
        assert r["time_s"] == s["toolpath"]["time_s"] > 0
        assert r["max_scallop_mm"] == s["verify"]["max_scallop_mm"]
        assert 0.0 <= r["scallop_ok_fraction"] <= 1.0 and r["wall_s"] > 0
    with open(out / "batch.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [t["part"] for t in table] == list(parts)
    assert [int(t["n_cc"]) for t in table] == [r["n_cc"] for r in rows]
    # A progress line per finished part, and the throughput in the final table.
    assert sum(line.startswith("[") for line in stderr.splitlines()) == 3
    assert "parts per hour" in stdout
    # No staging directory left behind.
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


#: The plan.json fields that differ between two runs of the same part and options: wall times.
WALL_TIMES = (("timings_s",), ("verify", "time_s"))


def _without_wall_times(path: Path) -> dict:
    doc = json.loads(path.read_text())
    for keys in WALL_TIMES:
        d = doc
        for k in keys[:-1]:
            d = d[k]
        assert keys[-1] in d, keys
        del d[keys[-1]]
    return doc


@pytest.mark.slow
def test_batch_part_equals_plan(batch3, parts, tmp_path):
    """The same part and options through `batch` (a spawned worker) and `plan` (this process):
    the same bytes of toolpath.nc, cc.csv and surface.stl, and the same plan.json but for the
    wall times (`timings_s`, `verify.time_s`; report.html shows them too). Both runs name the
    mesh by the same path, which plan.json records."""
    _, _, _, out = batch3
    rc, _, err = run_cli(["plan", str(parts["cyl"]), "--out", str(tmp_path / "plan"), *FAST])
    assert rc == 0, err
    for f in ("toolpath.nc", "cc.csv", "surface.stl"):
        assert (out / "cyl" / f).read_bytes() == (tmp_path / "plan" / f).read_bytes(), f
    single = _without_wall_times(tmp_path / "plan" / "plan.json")
    inbatch = _without_wall_times(out / "cyl" / "plan.json")
    assert inbatch == single
    row = next(r for r in json.loads((out / "batch.json").read_text())["parts"] if r["part"] == "cyl")
    assert row["n_cc"] == single["toolpath"]["n_cc"]
    assert row["time_s"] == single["toolpath"]["time_s"]


@pytest.mark.slow
def test_bad_part_does_not_stop_the_batch(parts, tmp_path):
    # A closed octahedron: intake refuses it (ofdpath machines open surfaces).
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float) * 10
    F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                  [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    closed = tmp_path / "closed.stl"
    facets = "".join("facet normal 0 0 0\nouter loop\n" + "".join(f"vertex {x} {y} {z}\n" for x, y, z in V[f])
                     + "endloop\nendfacet\n" for f in F)
    closed.write_text(f"solid closed\n{facets}endsolid closed\n")
    out = tmp_path / "run"
    rc, stdout, stderr = run_cli(["batch", str(closed), str(parts["cap"]), "--out", str(out),
                                "--jobs", "2", *PLAN_ONLY])
    assert rc == 2
    assert stderr == ""                                       # --quiet: no progress lines
    rows = {r["part"]: r for r in json.loads((out / "batch.json").read_text())["parts"]}
    assert rows["cap"]["status"] == STATUS_OK
    assert (out / "cap" / "toolpath.nc").is_file()
    bad = rows["closed"]
    assert bad["status"] == STATUS_BAD_INPUT
    assert "closed.stl" in bad["message"] and "\n" not in bad["message"]
    assert bad["n_cc"] is None and bad["time_s"] is None
    assert not (out / "closed").exists()
    assert "closed.stl" in stdout                             # the failure is in the final table


def _broken_write(result, out_dir):
    """A writer that leaves a half-written part directory and fails (an internal error)."""
    Path(out_dir).mkdir(parents=True)
    (Path(out_dir) / "toolpath.nc").write_text("G21\n")
    raise RuntimeError("disk on fire")


@pytest.mark.slow
def test_internal_error_leaves_no_directory(parts, tmp_path):
    out = tmp_path / "run"
    res = run_batch([parts["cap"]], out, PlanConfig(verify=False, strategy="zigzag"),
                    write=_broken_write, jobs=1)
    (row,) = res.rows
    assert row["status"] == STATUS_INTERNAL
    assert "RuntimeError" in row["message"] and "cap.stl" in row["message"]
    assert res.exit_code == 1
    assert not (out / "cap").exists()


def test_workers_run_single_threaded():
    before = {k: os.environ.get(k) for k in WORKER_THREAD_ENV}
    with worker_pool(1) as pool:
        got = [pool.submit(os.getenv, k).result() for k in WORKER_THREAD_ENV]
    assert got == ["1"] * len(WORKER_THREAD_ENV)
    assert {k: os.environ.get(k) for k in WORKER_THREAD_ENV} == before   # restored here


def test_expand_inputs(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    for p in (a / "crown.stl", a / "molar.OFF", a / "notes.txt", b / "crown.obj", b / "inlay.ply"):
        p.write_text("x")
    (a / "sub").mkdir()
    (a / "sub" / "deep.stl").write_text("x")
    got = expand_inputs([str(a), str(b / "*.obj"), str(a / "crown.stl"), str(tmp_path / "missing.stl")])
    assert got == [a / "crown.stl", a / "molar.OFF", b / "crown.obj", tmp_path / "missing.stl"]
    assert part_names(got) == ["crown", "molar", "crown-2", "missing"]
    with pytest.raises(ConfigError, match="nothing"):
        expand_inputs([str(tmp_path / "nothing*.stl")])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match="empty"):
        expand_inputs([str(empty)])


def test_bad_jobs_is_bad_input(parts, tmp_path):
    rc, _, err = run_cli(["batch", str(parts["cap"]), "--out", str(tmp_path / "o"), "--jobs", "0"])
    assert rc == 2 and "--jobs" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_resume_skips_the_parts_planned_with_the_same_settings(batch3, parts, tmp_path):
    from ofdpath.batch import PartTask, resumed_row
    from ofdpath.cli import INTAKE_DEFAULTS
    from ofdpath.surface.intake import INTAKE_OPTIONS
    from ofdpath.plan.products import settings_hash
    from ofdpath.surface.read import file_sha256

    _, _, _, done = batch3
    out = tmp_path / "run"
    shutil.copytree(done, out)
    stamps = {n: (out / n / "toolpath.nc").stat().st_mtime_ns for n in parts}
    before = {r["part"]: r for r in json.loads((done / "batch.json").read_text())["parts"]}
    # The writer fails: a part that were planned again would be an internal error.
    config = PlanConfig(verify_samples=5000)
    opts = {kw: INTAKE_DEFAULTS[dest] for kw, dest in INTAKE_OPTIONS.items()}   # as the CLI's
    res = run_batch(list(parts.values()), out, config, write=_broken_write, jobs=1, resume=True,
                    load_options=opts)
    assert res.exit_code == 0 and [r["part"] for r in res.rows] == list(parts)
    for r in res.rows:
        assert r["status"] == STATUS_OK and r["message"].startswith("resumed")
        for k in ("n_cc", "time_s", "max_scallop_mm", "strategy"):
            assert r[k] == before[r["part"]][k], k
    assert {n: (out / n / "toolpath.nc").stat().st_mtime_ns for n in parts} == stamps
    # Other settings, or other mesh bytes, are not the same outputs.
    summary = json.loads((out / "cap" / "plan.json").read_text())
    params = {**config.to_dict(), "intake": summary["params"]["intake"]}
    sha = file_sha256(parts["cap"])
    assert settings_hash(params, sha) == summary["settings_sha256"]
    task = PartTask(path=str(parts["cap"]), name="cap", out_dir=str(out / "cap"), config=config,
                    load_options=opts, write=None)
    assert resumed_row(task, settings_hash(params, sha)) is not None
    assert resumed_row(task, settings_hash({**params, "seed": 1}, sha)) is None
    assert resumed_row(task, settings_hash(params, "0" * 64)) is None
    (out / "cap" / "toolpath.nc").unlink()
    assert resumed_row(task, settings_hash(params, sha)) is None


@pytest.mark.slow
def test_sigint_stops_the_batch_at_once_and_lists_what_finished(parts, tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[2] / "src") + os.pathsep + \
        env.get("PYTHONPATH", "")
    p = subprocess.Popen([sys.executable, "-m", "ofdpath", "batch", *map(str, parts.values()),
                          "--out", str(out), "--jobs", "1", "--strategy", "zigzag", "--no-verify"],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stderr.readline()
        assert line.startswith("[1/3]"), line
        t0 = time.perf_counter()
        p.send_signal(signal.SIGINT)
        rc = p.wait(timeout=60)
        stop_s = time.perf_counter() - t0
    finally:
        p.kill()
    err = p.stderr.read()
    p.stdout.close()
    p.stderr.close()
    assert rc == 130, err
    print(f"batch stopped {stop_s:.2f} s after SIGINT")
    doc = json.loads((out / "batch.json").read_text())
    assert doc["interrupted"] is True and len(doc["parts"]) == 1
    (row,) = doc["parts"]
    assert row["status"] == STATUS_OK and (out / row["part"] / "toolpath.nc").is_file()
    assert "interrupted: 1 of 3 parts" in err
    left = sorted(q.name for q in out.iterdir())
    # No staging directory, and no directory of a part that did not finish: the batch did
    # not wait for the part in progress (it would have finished and been listed).
    assert left == sorted([row["part"], "batch.json", "batch.csv"])
