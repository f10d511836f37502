"""Write a command's outputs so that the output directory holds either the old complete set
of files or the new complete set, never a mixture and never a half-written file.

Files are written into a hidden staging directory beside the target
(``.<name>.stage-<pid>-<random>``). When the whole command succeeded the staging directory
becomes the output directory in one atomic step: a ``rename`` when there is none yet, else an
exchange of the two directories (Linux ``renameat2(RENAME_EXCHANGE)``), after which the old
set, now in the staging directory, is removed. Where the exchange is not available (another
OS, a file system without it) the old directory is renamed aside first and the new one
renamed into place: two renames, with no directory in between for an instant.

The staging directory also holds ``.ofdpath-outputs.json``, the list of the files of the run
(:data:`MANIFEST`). Entries of an old output directory that the old manifest does not list and
the new run does not write (a user's own files) are carried into the new directory by hard
links before the exchange; files the old run wrote and this one does not (``scallop.png`` of
a run with verification, rerun with ``--no-verify``) go with the old set.

A staging directory whose process is gone (killed by SIGKILL) is removed by the next run
that writes beside it; SIGTERM and SIGINT end a run through the normal clean-up (the command
line turns SIGTERM into an exception, :func:`ofdpath.cli.main`).
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import shutil
import tempfile
from pathlib import Path

from ofdpath.errors import ConfigError

#: The list of the files of a run, written into its output directory.
MANIFEST = ".ofdpath-outputs.json"

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


class Outputs:
    """Staging area for the files of one run.

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp()) / "run"
    >>> with Outputs(d) as out:
    ...     _ = out.path("a.txt").write_text("x")
    >>> (d / "a.txt").read_text()
    'x'
    """

    def __init__(self, out_dir: str | os.PathLike) -> None:
        self.out_dir = Path(out_dir)
        self._tmp: Path | None = None

    def __enter__(self) -> "Outputs":
        check_out_dir(self.out_dir)
        parent = self.out_dir.absolute().parent
        parent.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(self.out_dir)
        self._tmp = Path(tempfile.mkdtemp(prefix=staging_prefix(self.out_dir)
                                          + f"{os.getpid()}-", dir=parent))
        # mkdtemp makes it 0700; the output directory gets the mode mkdir would give it (or
        # the mode of the directory it replaces).
        try:
            mode = self.out_dir.stat().st_mode & 0o7777 if self.out_dir.is_dir() else \
                0o777 & ~_umask()
            os.chmod(self._tmp, mode)
        except OSError:
            pass
        return self

    def path(self, name: str) -> Path:
        """Where to write output ``name`` (inside the staging directory)."""
        assert self._tmp is not None, "use Outputs as a context manager"
        p = self._tmp / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def __exit__(self, exc_type, exc, tb) -> None:
        assert self._tmp is not None
        tmp, self._tmp = self._tmp, None
        try:
            if exc_type is None:
                publish(tmp, self.out_dir)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def staging_prefix(out_dir: str | os.PathLike) -> str:
    """The name prefix of the staging directories of ``out_dir``."""
    return f".{Path(out_dir).name}.stage-"


def remove_stale_staging(out_dir: str | os.PathLike) -> list[Path]:
    """Remove the staging directories of ``out_dir`` whose process no longer runs (a run
    killed by SIGKILL); the removed paths."""
    p = Path(out_dir).absolute()
    prefix = staging_prefix(p)
    gone = []
    try:
        entries = list(p.parent.glob(prefix + "*"))
    except OSError:
        return gone
    for tmp in entries:
        pid = tmp.name[len(prefix):].split("-", 1)[0]
        if tmp.is_dir() and pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(tmp, ignore_errors=True)
            gone.append(tmp)
    return gone


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _files(root: Path) -> list[str]:
    return sorted(str(q.relative_to(root)) for q in root.rglob("*") if q.is_file())


def _old_manifest(out_dir: Path) -> set[str]:
    try:
        data = json.loads((out_dir / MANIFEST).read_text())
        return set(data["files"]) if isinstance(data.get("files"), list) else set()
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return set()


def publish(staged: str | os.PathLike, out_dir: str | os.PathLike) -> None:
    """Make the directory ``staged`` the directory ``out_dir`` in one atomic step (see the
    module docstring); ``staged`` is left holding the old set (or nothing)."""
    staged, out_dir = Path(staged), Path(out_dir)
    files = _files(staged)
    (staged / MANIFEST).write_text(json.dumps({"files": files}, indent=1) + "\n")
    _fsync_tree(staged)
    if out_dir.is_symlink():
        out_dir = out_dir.resolve()     # replace the directory it names, not the link
    if not out_dir.exists():
        try:
            os.rename(staged, out_dir)
            return
        except OSError as exc:
            if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                raise
    if not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a directory")
    # A user's own entries in the old directory come along (hard links: the old directory
    # stays whole until the exchange).
    ours = _old_manifest(out_dir) | {MANIFEST}
    top = {f.split(os.sep, 1)[0] for f in files}
    for entry in out_dir.iterdir():
        rel = entry.name
        if rel in top or rel in ours or any(o.startswith(rel + os.sep) for o in ours):
            continue
        _link_copy(entry, staged / rel)
    if not _exchange(staged, out_dir):
        aside = Path(tempfile.mkdtemp(prefix=staging_prefix(out_dir) + f"{os.getpid()}-old-",
                                      dir=out_dir.absolute().parent))
        os.rmdir(aside)
        os.rename(out_dir, aside)
        os.rename(staged, out_dir)
        os.rename(aside, staged)


def _link_copy(src: Path, dst: Path) -> None:
    def link(a, b):
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    if src.is_dir() and not src.is_symlink():
        shutil.copytree(src, dst, symlinks=True, copy_function=link)
    elif src.is_symlink():
        os.symlink(os.readlink(src), dst)
    else:
        link(src, dst)


_LIBC = None


def _exchange(a: Path, b: Path) -> bool:
    """Swap the directories ``a`` and ``b`` atomically; False where the OS cannot."""
    global _LIBC
    try:
        if _LIBC is None:
            _LIBC = ctypes.CDLL(None, use_errno=True)
        fn = _LIBC.renameat2
    except (OSError, AttributeError):
        return False
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _fsync_tree(root: Path) -> None:
    """Flush the staged files to disk before they become visible (a power cut after the
    rename must not show empty files)."""
    for q in root.rglob("*"):
        if q.is_file():
            try:
                fd = os.open(q, os.O_RDONLY)
            except OSError:
                continue
            try:
                os.fsync(fd)
            except OSError:
                pass
            finally:
                os.close(fd)


#: Name prefix of the probes that test a place for writing (the process id follows).
PROBE_PREFIX = ".ofdpath-probe-"


def _remove_stale_probes(where: Path) -> None:
    """Remove the empty probes of processes that no longer run (killed between creating and
    removing their probe)."""
    try:
        entries = list(Path(where).glob(PROBE_PREFIX + "*"))
    except OSError:
        return
    for q in entries:
        pid = q.name[len(PROBE_PREFIX):].split("-", 1)[0]
        if not pid.isdigit() or _alive(int(pid)):
            continue
        try:
            if q.is_dir():
                q.rmdir()
            elif q.is_file() and q.stat().st_size == 0:
                q.unlink()
        except OSError:
            pass


def check_out_dir(out_dir: str | os.PathLike, what: str = "--out") -> None:
    """Refuse an output directory that cannot be one, before any work is done: a file, the
    current directory or one of its parents (it would be replaced), or a place where no
    directory can be created (probed by creating one)."""
    p = Path(out_dir)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{what} {p}: exists and is not a directory")
    try:
        here = Path.cwd().resolve()
    except OSError:
        here = None
    if here is not None and p.exists() and (p.resolve() == here or p.resolve() in here.parents):
        raise ConfigError(f"{what} {p}: is the current directory or one of its parents; "
                          "give a directory of its own")
    _probe(p, what, "directory")


def check_out_file(path: str | os.PathLike, what: str) -> None:
    """Refuse an output file path that cannot be written, before any work is done: a
    directory, or a place where no file can be created (probed)."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{what} {p}: is a directory, not a file name")
    if p.exists() and not p.is_file():
        raise ConfigError(f"{what} {p}: exists and is not a regular file")
    _probe(p, what, "file")


def _probe(p: Path, what: str, kind: str) -> None:
    """Refuse ``p`` (for ``what``) when no ``kind`` ("file" or "directory") can be created in
    its nearest existing ancestor: one is created there and removed (its name carries the
    process id, :func:`_remove_stale_probes`)."""
    anc = p.absolute().parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(f"{what} {p}: cannot create a {kind} under {anc}")
    _remove_stale_probes(anc)
    prefix = f"{PROBE_PREFIX}{os.getpid()}-"
    try:
        if kind == "directory":
            os.rmdir(tempfile.mkdtemp(prefix=prefix, dir=anc))
        else:
            fd, probe = tempfile.mkstemp(prefix=prefix, dir=anc)
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"{what} {p}: cannot create a {kind} under {anc} "
                          f"({exc.strerror or exc})") from None


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary name in the same directory."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
