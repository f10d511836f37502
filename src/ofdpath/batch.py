"""Plan many parts with identical settings in worker processes (``ofdpath batch``).

Every part goes through the same intake and :func:`ofdpath.plan.plan` as ``ofdpath plan``
and is written by the same writer into ``DIR/<part>/``. Parts run in a pool of ``spawn``
worker processes, each limited to one BLAS / OpenMP / numba thread so that ``jobs`` workers
do not oversubscribe the cores. A part that fails is one row of the result (status
``bad-input`` or ``internal-error`` with a one-line message); it never stops the others and
leaves no output directory of its own.

With ``scheduler=`` (``ofdpath batch --scheduler``) the parts are planned on a Dask
distributed cluster instead (``tcp://HOST:PORT``, or ``local:N`` for a ``LocalCluster`` of N
single-threaded worker processes): the workers load and plan, the results come back and
this process writes each part with the same ``write`` as it finishes. dask is an optional
dependency (the ``cluster`` extra), imported only on that path.

>>> names = part_names([Path("a/crown.stl"), Path("b/crown.stl"), Path("b/molar.off")])
>>> names
['crown', 'crown-2', 'molar']
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import io
import json
import multiprocessing as mp
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from ofdpath.config import PlanConfig
from ofdpath.errors import ConfigError, OfdpathError
from ofdpath.machine.machines import load_machine
from ofdpath.outputs import atomic_write_text
from ofdpath.plan.planner import plan
from ofdpath.plan.workers import JOBS_ENV
from ofdpath.surface.intake import INTAKE_OPTIONS, load_mesh

#: File suffixes taken from a directory or a glob (case-insensitive).
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off")

STATUS_OK = "ok"
STATUS_BAD_INPUT = "bad-input"
STATUS_INTERNAL = "internal-error"
STATUSES = (STATUS_OK, STATUS_BAD_INPUT, STATUS_INTERNAL)

#: Columns of batch.csv and keys of every row of batch.json (in this order).
ROW_KEYS = ("part", "mesh", "status", "message", "pattern", "strategy", "n_cc", "length_mm",
            "time_s", "max_scallop_mm", "scallop_ok_fraction", "max_gouge_mm",
            "reachable_fraction", "wall_s")

#: Thread-pool sizes pinned to 1 in every worker (read by the libraries at import time), and
#: the planner's own worker processes (:data:`ofdpath.plan.workers.JOBS_ENV`): a batch uses
#: the cores by planning several parts at once, each in one process.
WORKER_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                     "NUMBA_NUM_THREADS", JOBS_ENV)

WriteFn = Callable[[Any, Path], Any]
DoneFn = Callable[[dict, int, int], None]


def default_jobs() -> int:
    """Number of cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _has_glob(s: str) -> bool:
    return any(c in s for c in "*?[")


def _is_mesh_file(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in MESH_SUFFIXES


def expand_inputs(items: Sequence[str | os.PathLike]) -> list[Path]:
    """Mesh files named by files, directories and glob patterns, in the order given.

    Parameters
    ----------
    items : sequence of str or PathLike
        A file is taken as is (a missing or unreadable one becomes a ``bad-input`` row later);
        a directory gives every ``.stl/.obj/.ply/.off`` directly inside it (not recursive, so
        an output directory inside it is never picked up); a pattern with ``* ? [`` gives the
        mesh files it matches (``**`` recurses). Each group is sorted by name; a file named
        twice is kept once.

    Returns
    -------
    list of Path

    Raises
    ------
    ConfigError
        No item given, or a directory or pattern that holds no mesh file.
    """
    if not items:
        raise ConfigError("MESH: give at least one mesh file, directory or glob pattern")
    found: list[Path] = []
    for item in items:
        s = os.fspath(item)
        p = Path(s)
        if p.is_dir():
            group = sorted(q for q in p.iterdir() if _is_mesh_file(q))
            if not group:
                raise ConfigError(f"{s}: no {'/'.join(MESH_SUFFIXES)} file in this directory")
        elif not p.exists() and _has_glob(s):
            group = sorted(q for q in map(Path, glob.glob(s, recursive=True)) if _is_mesh_file(q))
            if not group:
                raise ConfigError(f"{s}: no {'/'.join(MESH_SUFFIXES)} file matches this pattern")
        else:
            group = [p]
        found.extend(group)
    seen: set[Path] = set()
    out = []
    for p in found:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


#: Names a part directory may not take: the batch's own files (a part ``batch.json.stl``
#: would otherwise become the directory ``batch.json``).
RESERVED_NAMES = ("batch.json", "batch.csv")


def part_names(paths: Sequence[Path]) -> list[str]:
    """Output directory name of each part: the file stem, ``stem-2``, ``stem-3`` ... on clashes
    (with each other and with :data:`RESERVED_NAMES`); a stem that starts with a dot (a hidden
    name, as the staging directories are) loses the dot.

    >>> part_names([Path("batch.json.stl"), Path(".hidden.stl")])
    ['batch.json-2', 'hidden']
    """
    taken: set[str] = {n.lower() for n in RESERVED_NAMES}
    names = []
    for p in paths:
        stem = Path(p).stem.lstrip(".") or "part"
        name, k = stem, 1
        while name.lower() in taken:
            k += 1
            name = f"{stem}-{k}"
        taken.add(name.lower())
        names.append(name)
    return names


@dataclass(frozen=True)
class PartTask:
    """One part of a batch, sent to a worker (everything in it pickles)."""

    path: str
    name: str
    out_dir: str
    config: PlanConfig
    load_options: dict
    write: WriteFn | None
    #: Where a cluster worker reads the mesh (absolute), when not ``path`` itself.
    load_path: str | None = None


@dataclass
class BatchResult:
    """Rows of a finished batch (input order) and its wall time.

    Attributes
    ----------
    rows : list of dict, keys :data:`ROW_KEYS`; figures are None for a failed part
    wall_s : float, wall time of the whole batch in s
    jobs : int, worker processes used
    params : dict, the settings every part was planned with
    """

    rows: list[dict]
    wall_s: float
    jobs: int
    params: dict = field(default_factory=dict)

    @property
    def counts(self) -> dict[str, int]:
        return {s: sum(r["status"] == s for r in self.rows) for s in STATUSES}

    @property
    def parts_per_hour(self) -> float:
        """Parts planned successfully per hour of wall time."""
        n = self.counts[STATUS_OK]
        return 3600.0 * n / self.wall_s if self.wall_s > 0 else 0.0

    #: True when the batch was stopped (SIGINT, SIGTERM) before every part finished: ``rows``
    #: holds the parts that finished.
    interrupted: bool = False

    @property
    def exit_code(self) -> int:
        """0 all parts planned, 1 any internal error, else 2 if any part had bad input;
        130 when interrupted."""
        if self.interrupted:
            return 130
        c = self.counts
        if c[STATUS_INTERNAL]:
            return 1
        return 2 if c[STATUS_BAD_INPUT] else 0

    def to_json(self) -> dict:
        return {"version": 1, "jobs": self.jobs, "wall_s": round(self.wall_s, 3),
                "parts_per_hour": round(self.parts_per_hour, 2), "counts": self.counts,
                "interrupted": self.interrupted, "params": self.params, "parts": self.rows}


class BatchInterrupted(KeyboardInterrupt):
    """The batch was stopped; ``result`` holds the rows of the parts that finished."""

    def __init__(self, result: BatchResult) -> None:
        super().__init__("interrupted")
        self.result = result


def summary_row(summary: Mapping) -> dict:
    """The figures of one part's ``plan.json`` that go into its batch row."""
    tp = summary["toolpath"]
    v = summary.get("verify") or {}
    return {"pattern": summary["pattern"]["name"], "strategy": summary["strategy"],
            "n_cc": tp["n_cc"], "length_mm": tp["length_mm"], "time_s": tp["time_s"],
            "max_scallop_mm": v.get("max_scallop_mm"),
            "scallop_ok_fraction": v.get("scallop_ok_fraction"),
            "max_gouge_mm": v.get("max_gouge_mm"),
            "reachable_fraction": v.get("reachable_fraction")}


def _intake_record(load_options: Mapping[str, Any]) -> dict:
    """The intake options as plan.json records them (by command-line option name)."""
    return {INTAKE_OPTIONS.get(k, k): v for k, v in load_options.items()}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _remove_leftovers(out_dir: Path, existed: bool) -> None:
    """Remove what a failed part left: its new directory and any staging directory."""
    if not existed:
        shutil.rmtree(out_dir, ignore_errors=True)
    prefix = f".{out_dir.name}."
    for tmp in out_dir.parent.glob(prefix + "*"):
        # Outputs stages in mkdtemp(prefix=".<name>."): a random tail without dots, so a
        # part named "<name>.v2" never loses its staging directory to this one.
        if tmp.is_dir() and "." not in tmp.name[len(prefix):]:
            shutil.rmtree(tmp, ignore_errors=True)


def resumed_row(task: PartTask, expected_hash: str) -> dict | None:
    """The row of a part whose outputs already exist for the same settings (``plan.json``'s
    ``settings_sha256`` equals ``expected_hash`` and its ``toolpath.nc`` is there), else None."""
    d = Path(task.out_dir)
    try:
        summary = json.loads((d / "plan.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("settings_sha256") != expected_hash \
            or not (d / "toolpath.nc").is_file():
        return None
    row = _new_row(task)
    try:
        row.update(summary_row(summary), status=STATUS_OK,
                   message="resumed: outputs of the same settings exist", wall_s=0.0)
    except (KeyError, TypeError):
        return None
    return row


def _plan_one(task: PartTask):
    """Load and plan one part (raises for a bad part)."""
    src = task.load_path or task.path
    mesh = load_mesh(src, **task.load_options)
    if src != task.path:  # loaded through an absolute path: record the path as given
        mesh = dataclasses.replace(mesh, path=task.path)
    result = plan(mesh, task.config)
    return dataclasses.replace(result, intake_options=_intake_record(task.load_options))


def _new_row(task: PartTask) -> dict:
    row: dict = dict.fromkeys(ROW_KEYS)
    row.update(part=task.name, mesh=task.path, message="")
    return row


def _record_failure(row: dict, task: PartTask, exc: Exception) -> None:
    """Put the one-line message of ``exc`` into ``row`` (bad input or internal error)."""
    src = task.load_path or task.path
    if isinstance(exc, OfdpathError):
        msg = _one_line(exc).replace(src, task.path)
        if Path(task.path).name not in msg:
            msg = f"{task.path}: {msg}"
        row.update(status=STATUS_BAD_INPUT, message=msg)
    else:  # a bug: reported in the row, the batch goes on
        msg = _one_line(exc).replace(src, task.path)
        row.update(status=STATUS_INTERNAL, message=f"{task.path}: {type(exc).__name__}: {msg}")


def plan_part(task: PartTask) -> dict:
    """Load, plan and write one part; never raises for a bad part (runs in a worker).

    Returns
    -------
    dict
        The batch row (keys :data:`ROW_KEYS`).
    """
    row, result = compute_part(task)
    return write_part(task, row, result)


def compute_part(task: PartTask) -> tuple[dict, Any]:
    """Load and plan one part without writing it (runs on a cluster worker).

    Returns
    -------
    (row, result)
        The row so far (status None, or the failure) and the plan result (None on failure);
        :func:`write_part` finishes the row where the outputs are written.
    """
    t0 = time.perf_counter()
    # On a cluster worker that did not start with WORKER_THREAD_ENV: the part is planned in
    # this process (and a multi-threaded worker keeps numba's thread-safe threading layer).
    os.environ[JOBS_ENV] = "1"
    row = _new_row(task)
    result = None
    try:
        result = _plan_one(task)
    except Exception as exc:
        _record_failure(row, task, exc)
    row["wall_s"] = time.perf_counter() - t0
    return row, result


def write_part(task: PartTask, row: dict, result: Any) -> dict:
    """Write a part planned by :func:`compute_part` (in this process) and finish its row."""
    t0 = time.perf_counter()
    out_dir = Path(task.out_dir)
    existed = out_dir.exists()
    if result is not None:
        try:
            task.write(result, out_dir)
            row.update(summary_row(result.summary()), status=STATUS_OK)
        except Exception as exc:
            _record_failure(row, task, exc)
    if row["status"] != STATUS_OK:
        _remove_leftovers(out_dir, existed)
    row["wall_s"] = round((row["wall_s"] or 0.0) + time.perf_counter() - t0, 3)
    return row


def _init_worker() -> None:
    # The environment was set before the worker started (spawn copies it); set it again for
    # anything the worker itself starts.
    for k in WORKER_THREAD_ENV:
        os.environ[k] = "1"


@contextmanager
def worker_pool(jobs: int) -> Iterator[ProcessPoolExecutor]:
    """A ``spawn`` process pool whose workers each use one BLAS / OpenMP / numba thread.

    The thread limits must be in the environment before a worker imports numpy, so they are
    set in this process's environment for the life of the pool (``spawn`` starts every worker
    as a fresh interpreter with a copy of it) and restored afterwards.
    """
    saved = {k: os.environ.get(k) for k in WORKER_THREAD_ENV}
    os.environ.update({k: "1" for k in WORKER_THREAD_ENV})
    try:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                 initializer=_init_worker) as pool:
            yield pool
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


#: Seconds to reach a ``--scheduler`` and for its first worker to join.
CONNECT_TIMEOUT_S = 10.0

#: Times the cluster runs a part again after an error that escapes it (a part's own failure
#: is its row and is never retried; a worker that dies mid-part is rescheduled by the
#: scheduler, up to ``distributed.scheduler.allowed-failures`` deaths, default 3).
CLUSTER_RETRIES = 2

_SCHEDULER_HELP = "give tcp://HOST:PORT (a running Dask scheduler) or local:N (N worker processes)"


def parse_scheduler(scheduler: str) -> tuple[str, str | int]:
    """``("tcp", "tcp://HOST:PORT")`` or ``("local", N)``; ConfigError for anything else."""
    s = scheduler.strip()
    if s.startswith("local:"):
        n = s[len("local:"):]
        if not n.isdigit() or int(n) < 1:
            raise ConfigError(f"--scheduler {scheduler}: local:N needs a worker count N of at least 1")
        return "local", int(n)
    if s.startswith("tcp://"):
        host, sep, port = s[len("tcp://"):].rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"--scheduler {scheduler}: {_SCHEDULER_HELP}")
        return "tcp", s
    raise ConfigError(f"--scheduler {scheduler}: {_SCHEDULER_HELP}")


@contextmanager
def cluster_client(scheduler: str, timeout: float | None = None) -> Iterator[Any]:
    """A ``dask.distributed.Client`` on ``scheduler`` (see :func:`parse_scheduler`).

    ``local:N`` starts a ``LocalCluster`` of N single-threaded worker processes, each with
    :data:`WORKER_THREAD_ENV` set to 1 before it starts (a restarted worker too) and closes it
    at the end; ``tcp://`` connects to a running scheduler and waits for one worker.
    dask is imported here only: ``ofdpath --help`` and the local pool never load it.

    Raises
    ------
    ConfigError
        A bad address, dask not installed, the scheduler not reached or no worker joining
        within ``timeout`` s (default :data:`CONNECT_TIMEOUT_S`).
    """
    kind, target = parse_scheduler(scheduler)
    timeout = CONNECT_TIMEOUT_S if timeout is None else timeout
    try:
        import logging

        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError(f"--scheduler {scheduler}: needs dask.distributed, not installed "
                          "(pip install 'ofdpath[cluster]')") from None
    cluster = None
    try:
        if kind == "local":
            env = {k: "1" for k in WORKER_THREAD_ENV}
            try:
                cluster = LocalCluster(n_workers=int(target), threads_per_worker=1, processes=True,
                                       dashboard_address=":0", env=env,
                                       silence_logs=logging.ERROR)
                client = Client(cluster, timeout=timeout)
            except Exception as exc:
                raise ConfigError(f"--scheduler {scheduler}: cannot start the local cluster "
                                  f"({_one_line(exc)})") from None
        else:
            try:
                client = Client(str(target), timeout=timeout)
            except (OSError, TimeoutError) as exc:
                raise ConfigError(f"--scheduler {scheduler}: cannot reach the scheduler "
                                  f"within {timeout:g} s ({_one_line(exc)})") from None
            try:
                client.wait_for_workers(1, timeout=timeout)
            except (OSError, TimeoutError):
                client.close()
                raise ConfigError(f"--scheduler {scheduler}: no worker joined within "
                                  f"{timeout:g} s") from None
            # Workers started by hand: pin what can still be pinned (``dask worker`` already
            # sets the OpenMP / BLAS limits before it starts a worker process).
            client.run(_init_worker)
        try:
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _run_on_cluster(client: Any, tasks: list[PartTask], order: list[int], rows: list,
                    on_done: DoneFn | None, skipped: int = 0) -> None:
    """Plan ``tasks`` on the cluster; write each part here as it comes back."""
    import uuid

    from dask.distributed import as_completed as dask_as_completed

    tag = uuid.uuid4().hex[:8]
    futures = {}
    for rank, i in enumerate(order):
        # The worker plans, this process writes (``write`` stays here): no shared out dir.
        remote = dataclasses.replace(tasks[i], write=None,
                                     load_path=os.path.abspath(tasks[i].path))
        fut = client.submit(compute_part, remote, key=f"ofdpath-part-{i}-{tag}", pure=False,
                            retries=CLUSTER_RETRIES, priority=len(order) - rank)
        futures[fut] = i
    for done, fut in enumerate(dask_as_completed(futures), start=skipped + 1):
        i = futures.pop(fut)
        try:
            row, result = fut.result()
        except Exception as exc:  # KilledWorker (it died too often), a result that does not unpickle
            rows[i] = _failed_row(tasks[i], f"{type(exc).__name__}: {_one_line(exc)}")
        else:
            rows[i] = write_part(tasks[i], row, result)
        fut.release()
        if on_done is not None:
            on_done(rows[i], done, len(tasks))


def run_batch(paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike,
              config: PlanConfig = PlanConfig(), *, write: WriteFn,
              load_options: Mapping[str, Any] | None = None, jobs: int | None = None,
              on_done: DoneFn | None = None, scheduler: str | None = None,
              resume: bool = False) -> BatchResult:
    """Plan every mesh of ``paths`` with ``config`` in ``jobs`` worker processes or on a cluster.

    Parameters
    ----------
    paths : sequence of mesh files (see :func:`expand_inputs` for directories and globs)
    out_dir : the batch directory; part ``k`` is written to ``out_dir / part_names(paths)[k]``
    config : the settings of every part
    write : ``write(result, part_dir)``, a module-level function (it is pickled to the
        workers); the CLI passes :func:`ofdpath.commands.plan.write_plan_outputs` so that
        every part directory is exactly what ``ofdpath plan`` writes
    load_options : keywords of :func:`ofdpath.surface.intake.load_mesh` (units, scale, fit_mm, ...)
    jobs : worker processes (default :func:`default_jobs`), never more than there are parts
    on_done : ``on_done(row, n_done, n_total)`` in this process as each part finishes
    scheduler : None (the local pool), ``tcp://HOST:PORT`` or ``local:N``: plan the parts on a
        Dask cluster (:func:`cluster_client`). The workers load and plan (they read the meshes
        by absolute path, so a remote worker needs the same file system); the results come
        back here and this process writes each part with ``write`` as it finishes, so the
        part directories are the local pool's, byte for byte. ``jobs`` must then be None
    resume : skip a part whose directory already holds the outputs of the same settings and
        the same mesh bytes (:func:`resumed_row`, the ``settings_sha256`` of its plan.json)

    Returns
    -------
    BatchResult
        Rows in the order of ``paths``.

    Raises
    ------
    BatchInterrupted
        SIGINT (or SIGTERM) during the batch: the workers are stopped at once, the parts in
        progress leave nothing, and the exception's ``result`` holds the finished rows.
    ConfigError
        ``jobs`` < 1, or ``out_dir`` is a file, or ``jobs`` with ``scheduler``, or a scheduler
        that cannot be used (see :func:`cluster_client`).
    MachineError
        ``config.machine`` cannot be loaded (checked once, before any part starts).
    """
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs {jobs}: must be at least 1")
    if scheduler is not None and jobs is not None:
        raise ConfigError(f"--jobs {jobs}: not with --scheduler (the cluster's workers do the work)")
    if scheduler is not None:
        parse_scheduler(scheduler)  # a bad address fails before anything is written
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    for own in RESERVED_NAMES:
        if (out / own).exists() and not (out / own).is_file():
            raise ConfigError(f"--out {out}: {own} exists and is not a file; "
                              "the batch writes it")
    load_machine(config.machine)
    paths = [Path(p) for p in paths]
    names = part_names(paths)
    opts = dict(load_options or {})
    tasks = [PartTask(path=str(p), name=n, out_dir=str(out / n), config=config,
                      load_options=opts, write=write) for p, n in zip(paths, names)]
    params = {**config.to_dict(), "intake": _intake_record(opts)}
    rows: list[dict | None] = [None] * len(tasks)
    t0 = time.perf_counter()
    if resume:
        from ofdpath.plan.products import settings_hash
        from ofdpath.surface.read import file_sha256

        for i, task in enumerate(tasks):
            rows[i] = resumed_row(task, settings_hash(params, file_sha256(task.path)))
            if rows[i] is not None and on_done is not None:
                on_done(rows[i], sum(r is not None for r in rows), len(tasks))
    todo = [i for i in range(len(tasks)) if rows[i] is None]
    n_jobs = max(1, min(jobs or default_jobs(), max(len(todo), 1)))

    def finished(interrupted: bool = False) -> BatchResult:
        return BatchResult(rows=[r for r in rows if r is not None],
                           wall_s=time.perf_counter() - t0, jobs=n_jobs, params=params,
                           interrupted=interrupted)

    if todo:
        def size(i: int) -> int:
            try:
                return paths[i].stat().st_size
            except OSError:
                return 0

        # Largest files first: the long parts start early and the pool drains evenly.
        order = sorted(todo, key=lambda i: -size(i))
        skipped = len(tasks) - len(todo)
        if scheduler is not None:
            try:
                with cluster_client(scheduler) as client:   # unreachable: nothing written yet
                    out.mkdir(parents=True, exist_ok=True)
                    n_jobs = sum(client.nthreads().values())
                    _run_on_cluster(client, tasks, order, rows, on_done, skipped)
            except KeyboardInterrupt:
                _clean_unfinished(tasks, rows)
                raise BatchInterrupted(finished(True)) from None
            return finished()
        out.mkdir(parents=True, exist_ok=True)
        pool_cm = worker_pool(n_jobs)
        pool = pool_cm.__enter__()
        try:
            futures = {pool.submit(plan_part, tasks[i]): i for i in order}
            for done, fut in enumerate(as_completed(futures), start=skipped + 1):
                i = futures[fut]
                try:
                    rows[i] = fut.result()
                except BrokenProcessPool as exc:
                    rows[i] = _failed_row(tasks[i], f"worker process died ({_one_line(exc)})")
                    _remove_leftovers(Path(tasks[i].out_dir), existed=False)
                except Exception as exc:  # e.g. a result that does not pickle
                    rows[i] = _failed_row(tasks[i], f"{type(exc).__name__}: {_one_line(exc)}")
                if on_done is not None:
                    on_done(rows[i], done, len(tasks))
        except BaseException as exc:
            # Stop now: no new part starts, the running ones are killed (waiting for them
            # took as long as the longest part), and what they staged is removed.
            procs = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            _stop_workers(procs)
            pool_cm.__exit__(None, None, None)
            _clean_unfinished(tasks, rows)
            if isinstance(exc, (KeyboardInterrupt,)) or type(exc).__name__ == "Terminated":
                raise BatchInterrupted(finished(True)) from None
            raise
        pool_cm.__exit__(None, None, None)
    return finished()


def _stop_workers(procs: list) -> None:
    """Kill the worker processes ``procs`` of a pool and wait for them (a few ms each)."""
    for p in procs:
        try:
            p.kill()
        except (OSError, AttributeError):
            pass
    for p in procs:
        try:
            p.join(5.0)
        except (OSError, AssertionError, AttributeError):
            pass


def _clean_unfinished(tasks: Sequence[PartTask], rows: Sequence[dict | None]) -> None:
    """Remove what the parts that did not finish staged (their own old outputs stay)."""
    for task, row in zip(tasks, rows):
        if row is None:
            _remove_leftovers(Path(task.out_dir), existed=True)


def _failed_row(task: PartTask, message: str) -> dict:
    row: dict = dict.fromkeys(ROW_KEYS)
    row.update(part=task.name, mesh=task.path, status=STATUS_INTERNAL,
               message=f"{task.path}: {message}")
    return row


def batch_csv(rows: Sequence[Mapping]) -> str:
    """batch.csv text: header :data:`ROW_KEYS`, one line per part, empty cells for None."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=ROW_KEYS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in ROW_KEYS})
    return buf.getvalue()


def write_batch_files(result: BatchResult, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``batch.json`` and ``batch.csv`` into ``out_dir`` (each through a temporary name)."""
    out = Path(out_dir)
    j, c = out / "batch.json", out / "batch.csv"
    atomic_write_text(j, json.dumps(result.to_json(), indent=2, default=str) + "\n")
    atomic_write_text(c, batch_csv(result.rows))
    return j, c
