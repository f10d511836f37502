"""The planner's worker processes (ofdpath.plan.workers): the same results as planning in one
process, the order kept, errors raised in the planner, a bad OFDPATH_JOBS refused; and
planner._likely_settled guessing the settling loop's first programs without planning any.

The fork tests run in interpreters of their own: the test processes plan with one job (see
conftest.py), and numba's threading layer is fixed by the first kernel a process launches.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from helpers import run_cli, write_mesh
from ofdpath.errors import ConfigError
from ofdpath.plan import planner
from ofdpath.plan import workers
from ofdpath.surface.builtin import height_field

SRC = Path(__file__).resolve().parents[2] / "src"


def _python(code: str, jobs: str, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OFDPATH_JOBS=jobs, PYTHONPATH=str(SRC))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], env=env,
                          capture_output=True, text=True, timeout=900)


def test_fork_map_keeps_the_order_merges_timings_and_raises_a_workers_error():
    code = """
        import os, json
        import numpy as np
        from ofdpath.plan.stages import StageTimer
        from ofdpath.plan.workers import fork_map
        from ofdpath.surface.proximity import MeshDistance
        from ofdpath.surface.builtin import plane

        V, F = plane(50.0, 121)            # 28800 faces: the compiled tree, run before the fork
        md = MeshDistance(V, F)
        Q = np.random.default_rng(0).uniform(-30, 30, (5000, 3))
        ref = md.distance(Q)

        def work(k, st):
            with st("work"):
                return k, os.getpid(), float(np.abs(md.distance(Q + k) - (ref if k == 0 else
                                                                 md.distance(Q + k))).max())

        timer = StageTimer()
        got = fork_map(work, range(6), timer)
        assert [g[0] for g in got] == list(range(6)), got
        # The costliest first (here the last ones): the results still in the items' order.
        again = fork_map(work, range(6), StageTimer(), cost=lambda k: k)
        assert [g[0] for g in again] == list(range(6)), again
        assert all(g[2] == 0.0 for g in got), got
        assert "work" in timer.timings and timer.timings["work"] > 0.0
        print(json.dumps({"pids": sorted({g[1] for g in got}), "me": os.getpid()}))

        def bad(k, st):
            if k == 2:
                raise ValueError("item two")
            return k
        try:
            fork_map(bad, range(4), StageTimer())
        except ValueError as exc:
            assert "item two" in str(exc)
        else:
            raise AssertionError("no error")
    """
    two = _python(code, "2")
    assert two.returncode == 0, two.stderr[-3000:]
    pids = json.loads(two.stdout.strip().splitlines()[-1])
    assert pids["me"] not in pids["pids"] and len(pids["pids"]) == 2
    one = _python(code, "1")
    assert one.returncode == 0, one.stderr[-3000:]
    pids = json.loads(one.stdout.strip().splitlines()[-1])
    assert pids["pids"] == [pids["me"]]


@pytest.mark.parametrize("raw", ["0", "two", "-3", "1000"])
def test_a_bad_jobs_value_is_refused_naming_the_variable(raw, monkeypatch):
    monkeypatch.setenv(workers.JOBS_ENV, raw)
    with pytest.raises(ConfigError, match="OFDPATH_JOBS"):
        workers.jobs()


def test_jobs_default_is_the_cores(monkeypatch):
    monkeypatch.delenv(workers.JOBS_ENV, raising=False)
    assert workers.jobs() == len(os.sched_getaffinity(0))
    monkeypatch.setenv(workers.JOBS_ENV, "3")
    assert workers.jobs() == 3


def test_a_plan_on_two_workers_is_the_plan_on_one(tmp_path):
    """auto on a wavy part: the candidates weighed and the programs settled in two worker
    processes give the program and plan.json (all but the wall times) of one process."""
    V, F = height_field(lambda x, y: 3.0 * np.sin(x / 7.0) * np.cos(y / 9.0) + 0.01 * x * y,
                        (0.0, 40.0), (0.0, 30.0), 61, 46)
    mesh = write_mesh(tmp_path / "wave.stl", V, F)
    code = """
        import hashlib, json, sys
        from ofdpath.config import PlanConfig
        from ofdpath.plan.planner import plan
        from ofdpath.surface.intake import load_mesh
        p = plan(load_mesh(sys.argv[1]), PlanConfig(verify_samples=40000))
        s = p.summary()
        s.pop("timings_s")
        s["verify"].pop("time_s", None)
        print(json.dumps({"nc": hashlib.sha256(p.program.gcode.encode()).hexdigest(),
                          "summary": json.dumps(s, sort_keys=True, default=str)}))
    """
    got = []
    for jobs in ("1", "2"):
        run = _python(code, jobs, str(mesh))
        assert run.returncode == 0, run.stderr[-3000:]
        got.append(json.loads(run.stdout.strip().splitlines()[-1]))
    notes = json.loads(got[0]["summary"])["notes"]
    assert any(n.startswith("auto: settled") for n in notes), notes
    assert got[0] == got[1]


class _Entry(planner._Lazy):
    def __init__(self, time_s, joints, full=True, strategy="s"):
        prog = SimpleNamespace(time_s=time_s, joints=joints, strategy=strategy)
        super().__init__(None, None, SimpleNamespace(time_s=time_s,
                                                     axes=SimpleNamespace(mode="min-rotation")),
                         None, full=prog if full else None)

    def realise(self):  # pragma: no cover - must not be called
        raise AssertionError("_likely_settled planned a program")


def test_likely_settled_guesses_the_loops_order_once_each_within_the_margin():
    j = [np.full((3, 5), float(k)) for k in range(6)]
    floor = planner.QUICK_FLOOR["min-rotation"]
    pool = [_Entry(130.0, j[0]), _Entry(100.0, j[1]), _Entry(100.0, j[1].copy()),
            _Entry(104.0 / floor, j[2], full=False), _Entry(108.0, j[3]), _Entry(112.0, j[4])]
    got = planner._likely_settled(pool)
    # 100 s once (the copy has the same joints), the estimate by its bound (104 s), 108 s;
    # 112 s is past SETTLE_MARGIN x 100 s and 130 s too; nothing planned.
    assert got == [pool[1], pool[3], pool[4]]
    pool[1].taken = True
    assert planner._likely_settled(pool)[0] is pool[2]
    many = [_Entry(100.0 + k, j[k]) for k in range(5)]
    assert len(planner._likely_settled(many)) == planner.SETTLE_MAX
    one = _Entry(100.0, j[0])
    assert planner._likely_settled([one]) == [one]


def test_an_entry_planned_ahead_is_taken_as_its_full_program():
    e = _Entry(100.0, np.zeros((2, 5)), full=False)
    ahead = SimpleNamespace(time_s=101.0)
    e.ahead = ahead
    assert planner._Lazy.realise(e) is ahead and e.full is ahead and e.bound == 101.0


def test_plots_drawn_in_workers_write_their_files_and_report_a_failing_one(tmp_path):
    code = """
        import sys
        from pathlib import Path
        from ofdpath.report.outputs import run_plots
        out = Path(sys.argv[1])

        def good(k):
            return lambda: (out / f"p{k}.txt").write_text(str(k))

        def bad():
            raise RuntimeError("no such figure")

        jobs = [("p0.png", good(0)), ("bad.png", bad), ("p1.png", good(1)), ("p2.png", good(2))]
        warnings, times = run_plots(jobs, None)
        print(repr((warnings, sorted(times))))
    """
    run = _python(code, "2", str(tmp_path))
    assert run.returncode == 0, run.stderr[-3000:]
    warnings, names = eval(run.stdout.strip().splitlines()[-1])
    assert warnings == ["plot bad.png failed: RuntimeError: no such figure"]
    assert names == ["bad.png", "p0.png", "p1.png", "p2.png"]
    assert [(tmp_path / f"p{k}.txt").read_text() for k in range(3)] == ["0", "1", "2"]


def test_plan_refuses_a_bad_jobs_value_up_front(tmp_path, monkeypatch):
    V, F = height_field(lambda x, y: 0.0 * x, (0.0, 20.0), (0.0, 20.0), 11, 11)
    mesh = write_mesh(tmp_path / "flat.stl", V, F)
    monkeypatch.setenv(workers.JOBS_ENV, "lots")
    rc, out, err = run_cli(["plan", str(mesh), "--out", str(tmp_path / "out"), "--quiet"])
    assert rc == 2
    assert "OFDPATH_JOBS='lots'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
