"""Outputs appear whole or not at all: the output directory holds the old complete set of
files or the new complete set, under SIGKILL at any moment, SIGTERM and reruns."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ofdpath.outputs import MANIFEST, Outputs, remove_stale_staging

SRC = Path(__file__).resolve().parents[2] / "src"


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_rerun_drops_what_it_no_longer_writes_and_keeps_the_users_files(tmp_path):
    d = tmp_path / "run"
    with Outputs(d) as out:
        for name in ("toolpath.nc", "plan.json", "scallop.png", "sub/a.txt"):
            out.path(name).write_text("old " + name)
    (d / "notes.txt").write_text("mine")            # the user's own file
    mode = d.stat().st_mode & 0o777
    with Outputs(d) as out:                          # a rerun with --no-verify: no scallop.png
        for name in ("toolpath.nc", "plan.json"):
            out.path(name).write_text("new " + name)
    files = sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file())
    assert files == sorted([MANIFEST, "notes.txt", "plan.json", "toolpath.nc"])
    assert (d / "toolpath.nc").read_text() == "new toolpath.nc"
    assert (d / "notes.txt").read_text() == "mine"
    assert json.loads((d / MANIFEST).read_text())["files"] == ["plan.json", "toolpath.nc"]
    assert d.stat().st_mode & 0o777 == mode
    assert [p.name for p in tmp_path.iterdir()] == ["run"]      # no staging left


def test_a_failed_run_leaves_the_old_set(tmp_path):
    d = tmp_path / "run"
    with Outputs(d) as out:
        out.path("a.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with Outputs(d) as out:
            out.path("a.txt").write_text("new")
            raise RuntimeError("planning failed")
    assert (d / "a.txt").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_a_new_directory_has_the_mode_mkdir_gives(tmp_path):
    mask = os.umask(0o022)
    os.umask(mask)
    with Outputs(tmp_path / "run") as out:
        out.path("a.txt").write_text("x")
    assert (tmp_path / "run").stat().st_mode & 0o777 == 0o777 & ~mask


# A writer that publishes generation after generation of a complete set: every file carries
# the generation number and ends with a marker, so a mixed or half-written set shows.
WRITER = textwrap.dedent("""
    import sys
    from ofdpath.outputs import Outputs
    out_dir, start = sys.argv[1], int(sys.argv[2])
    names = ["toolpath.nc", "plan.json", "cc.csv", "surface.stl", "report.html",
             "a.png", "b.png", "c.png"]
    print("ready", flush=True)
    g = start
    while True:
        with Outputs(out_dir) as out:
            for k, name in enumerate(names):
                body = (f"generation {g} {name}\\n" * (2000 * (k + 1)))
                out.path(name).write_text(body + f"end {g}\\n")
        g += 1
""")
NAMES = ["toolpath.nc", "plan.json", "cc.csv", "surface.stl", "report.html", "a.png", "b.png",
         "c.png"]


def _generation(d: Path) -> int:
    """The one generation every file of ``d`` holds, complete; fails on a mixed set."""
    assert sorted(p.name for p in d.iterdir()) == sorted(NAMES + [MANIFEST])
    gens = set()
    for name in NAMES:
        text = (d / name).read_text()
        first, last = text.split("\n", 1)[0], text.rstrip("\n").rsplit("\n", 1)[-1]
        g = int(first.split()[1])
        assert last == f"end {g}", (name, last)
        assert first == f"generation {g} {name}"
        gens.add(g)
    assert len(gens) == 1, gens
    return gens.pop()


def test_sigkill_at_any_moment_leaves_a_complete_set(tmp_path):
    d = tmp_path / "run"
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    rng = random.Random(7)
    seen = set()
    start = 0
    for trial in range(12):
        p = subprocess.Popen([sys.executable, str(script), str(d), str(start)], env=_env(),
                             stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.05, 0.6))
        p.send_signal(signal.SIGKILL)
        p.wait()
        p.stdout.close()
        if d.exists():
            g = _generation(d)
            seen.add(g)
            start = g + 1000          # the next writer's sets are told apart from this one's
    assert len(seen) >= 4             # the kills came between many different publishes
    # The staging directories the killed writers left are removed by the next run.
    with Outputs(d) as out:
        out.path("x.txt").write_text("x")
    assert [q.name for q in tmp_path.iterdir() if q.name.startswith(".")] == []
    assert remove_stale_staging(d) == []


SLOW_INSPECT = textwrap.dedent("""
    import sys, time
    import ofdpath.report.plot_mesh as pm
    from ofdpath import cli

    def slow(V, F, path, **kw):
        open(path, "w").write("staged")
        print("staged", flush=True)
        time.sleep(60)

    pm.plot_mesh = slow
    sys.exit(cli.main(["inspect", sys.argv[1], "--out", sys.argv[2]]))
""")


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_sigterm_and_sigint_leave_nothing(tmp_path, sig, code):
    from ofdpath.surface.builtin import plane

    from helpers import write_mesh

    stl = write_mesh(tmp_path / "p.stl", *plane(20.0, 11))
    script = tmp_path / "slow.py"
    script.write_text(SLOW_INSPECT)
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, str(script), str(stl), str(out)], env=_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "staged"
        assert [q for q in tmp_path.iterdir() if q.name.startswith(".run.")]   # staging exists
        p.send_signal(sig)
        rc = p.wait(timeout=30)
    finally:
        p.kill()
    err = p.stderr.read().strip().splitlines()
    p.stdout.close()
    p.stderr.close()
    assert rc == code
    assert len(err) == 1 and ("terminated" in err[0] or "interrupted" in err[0]), err
    assert not out.exists()
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")]


def test_probes_of_killed_runs_are_removed_by_the_next_check(tmp_path):
    from ofdpath.outputs import PROBE_PREFIX, check_out_dir
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    dead = tmp_path / f"{PROBE_PREFIX}{p.pid}-abc"
    dead.mkdir()
    live = tmp_path / f"{PROBE_PREFIX}{os.getpid()}-xyz"
    live.mkdir()
    check_out_dir(tmp_path / "out")
    assert not dead.exists() and live.exists()
    assert sorted(q.name for q in tmp_path.iterdir()) == [live.name]
