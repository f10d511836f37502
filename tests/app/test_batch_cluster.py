"""`ofdpath batch --scheduler`: the parts planned on a Dask cluster, written by the client."""

from __future__ import annotations

import json
import os
import socket
import sys
from pathlib import Path

import numpy as np
import pytest

import ofdpath.batch as batch
from ofdpath.batch import STATUS_OK, WORKER_THREAD_ENV, run_batch
from ofdpath.config import PlanConfig
from ofdpath.surface import builtin as surfaces

from helpers import run_cli, write_mesh

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def parts(tmp_path_factory) -> list[Path]:
    d = tmp_path_factory.mktemp("parts")
    V, F = surfaces.sphere_cap(30.0, 35.0, 8)
    cap = write_mesh(d / "cap.stl", V, F)
    V, F = surfaces.height_field(lambda x, y: 2 * np.sin(x / 8) * np.cos(y / 10),
                                 (-12, 12), (-10, 10), 11, 9)
    wave = write_mesh(d / "wave.stl", V, F)
    return [cap, wave]


@pytest.fixture(scope="module")
def cluster():
    """A client of a running cluster of two single-threaded worker processes, started as
    `--scheduler local:2` starts its own; the tests reach it by its scheduler's address, as
    `dask scheduler` + `dask worker` would be reached (one cluster start for the module)."""
    with batch.cluster_client("local:2") as client:
        yield client


def _toolpath_write(result, out_dir):
    """A light writer (the G-code and plan.json only) for the fault test."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "toolpath.nc").write_text(result.program.gcode)
    (out_dir / "plan.json").write_text(json.dumps(result.summary(), indent=2) + "\n")


def _rows(out: Path) -> list[dict]:
    doc = json.loads((out / "batch.json").read_text())
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in doc["parts"]]


@pytest.mark.slow
def test_cluster_batch_equals_local_pool(parts, cluster, tmp_path, monkeypatch):
    monkeypatch.chdir(parts[0].parent)            # relative mesh paths, as typed by hand
    names = [p.name for p in parts]
    # One strategy, no simulation: what is compared is the transport (pool or cluster), the
    # parts are only something to plan.
    common = ["batch", *names, "--no-verify", "--strategy", "zigzag", "--quiet"]
    rc, _, err = run_cli([*common, "--out", str(tmp_path / "pool"), "--jobs", "2"])
    assert rc == 0, err
    # local:2 gave two single-threaded workers, and the batch says it used both.
    assert sorted(cluster.nthreads().values()) == [1, 1]
    assert cluster.run(lambda: [os.getenv(k) for k in WORKER_THREAD_ENV]) == \
        dict.fromkeys(cluster.nthreads(), ["1"] * len(WORKER_THREAD_ENV))
    rc, stdout, err = run_cli([*common, "--out", str(tmp_path / "dask"),
                               "--scheduler", cluster.scheduler.address])
    assert rc == 0, err
    assert "with 2 jobs" in stdout
    pool, dask_rows = _rows(tmp_path / "pool"), _rows(tmp_path / "dask")
    assert dask_rows == pool
    assert [r["status"] for r in dask_rows] == [STATUS_OK] * len(parts)
    assert [r["mesh"] for r in dask_rows] == names             # the paths as given
    for p in parts:
        a = (tmp_path / "pool" / p.stem / "toolpath.nc").read_bytes()
        b = (tmp_path / "dask" / p.stem / "toolpath.nc").read_bytes()
        assert a == b and a.rstrip().endswith(b"M30")
        sa = json.loads((tmp_path / "pool" / p.stem / "plan.json").read_text())
        sb = json.loads((tmp_path / "dask" / p.stem / "plan.json").read_text())
        sa.pop("timings_s", None), sb.pop("timings_s", None)
        assert sa["mesh"] == sb["mesh"] and sa["toolpath"] == sb["toolpath"]
        assert sorted(os.listdir(tmp_path / "pool" / p.stem)) == \
            sorted(os.listdir(tmp_path / "dask" / p.stem))
    assert not [q for q in (tmp_path / "dask").iterdir() if q.name.startswith(".")]


class _KillOnce(distributed.WorkerPlugin):
    """Worker plugin: the first part a worker starts kills that worker's process 0.5 s in."""

    name = "ofdpath-kill-once"

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def setup(self, worker) -> None:
        pass

    def teardown(self, worker) -> None:
        pass

    def transition(self, key, start, finish, **kwargs) -> None:
        if finish != "executing" or "ofdpath-part" not in str(key):
            return
        try:
            fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.write(fd, f"{key} {os.getpid()}\n".encode())
        os.close(fd)
        import threading

        threading.Timer(0.5, os._exit, (1,)).start()


@pytest.mark.slow
def test_worker_killed_mid_part_is_retried(parts, cluster, tmp_path):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])   # the plugin runs remotely
    marker = tmp_path / "killed"
    cluster.register_plugin(_KillOnce(str(marker)))
    try:
        res = run_batch(parts, tmp_path / "out", PlanConfig(verify=False),
                        write=_toolpath_write, scheduler=cluster.scheduler.address)
    finally:
        cluster.unregister_worker_plugin(_KillOnce.name)
    assert marker.exists()                                   # a worker did die mid-part
    assert [r["status"] for r in res.rows] == [STATUS_OK] * len(parts), res.rows
    for p in parts:
        assert (tmp_path / "out" / p.stem / "toolpath.nc").read_text().rstrip().endswith("M30")


@pytest.mark.slow
def test_local_cluster_workers_are_single_threaded():
    with batch.cluster_client("local:1") as client:
        got = list(client.run(lambda: [os.getenv(k) for k in WORKER_THREAD_ENV]).values())
        assert list(client.nthreads().values()) == [1]
    assert got == [["1"] * len(WORKER_THREAD_ENV)]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("value", ["local:0", "local:x", "localhost:8786", "tcp://:8786",
                                   "tcp://host", "tcp://host:99999", "8786"])
def test_bad_scheduler_is_a_usage_error(parts, tmp_path, value):
    rc, out, err = run_cli(["batch", str(parts[0]), "--out", str(tmp_path / "o"), "--scheduler", value])
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and "--scheduler" in err, err
    assert not (tmp_path / "o").exists()


def test_scheduler_with_jobs_is_a_usage_error(parts, tmp_path):
    rc, _, err = run_cli(["batch", str(parts[0]), "--out", str(tmp_path / "o"),
                        "--scheduler", "local:2", "--jobs", "2"])
    assert rc == 2 and err.count("\n") == 1 and "--scheduler" in err


def test_unreachable_scheduler_is_one_line(parts, tmp_path, monkeypatch):
    monkeypatch.setattr(batch, "CONNECT_TIMEOUT_S", 1.0)
    addr = f"tcp://127.0.0.1:{_free_port()}"
    rc, _, err = run_cli(["batch", str(parts[0]), "--out", str(tmp_path / "o"), "--scheduler", addr])
    assert rc == 2, err
    assert err.count("\n") == 1 and f"--scheduler {addr}: cannot reach" in err, err
    assert not (tmp_path / "o").exists()


def test_missing_dask_is_one_line(parts, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)     # import fails
    rc, _, err = run_cli(["batch", str(parts[0]), "--out", str(tmp_path / "o"),
                        "--scheduler", "local:1"])
    assert rc == 2 and err.count("\n") == 1
    assert "--scheduler local:1: needs dask.distributed" in err, err


def test_help_does_not_import_dask():
    import subprocess

    code = ("import sys, ofdpath.cli as c\n"
            "try:\n    c.main(['batch', '--help'])\nexcept SystemExit:\n    pass\n"
            "print('dask' in sys.modules or 'distributed' in sys.modules, file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stderr.strip().splitlines()[-1] == "False"


def test_mesh_distance_pickles():
    # A plan result travels back from a worker: its closest-point structure must pickle.
    import pickle

    from ofdpath.surface.proximity import MeshDistance

    V, F = surfaces.plane(10.0, 5)
    d = pickle.loads(pickle.dumps(MeshDistance(V, F)))
    assert float(d.distance(np.array([[0.0, 0.0, 2.0]]))[0]) == 2.0
