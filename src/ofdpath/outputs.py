"""Write a command's outputs so that a failed run never leaves a half-written file.

Files are written into a hidden staging directory beside the target and moved into place
only when the whole command succeeded.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from ofdpath.errors import ConfigError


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
        parent = self.out_dir.resolve().parent
        parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.out_dir.name}.", dir=parent))
        return self

    def path(self, name: str) -> Path:
        """Where to write output ``name`` (inside the staging directory)."""
        assert self._tmp is not None, "use Outputs as a context manager"
        p = self._tmp / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def __exit__(self, exc_type, exc, tb) -> None:
        assert self._tmp is not None
        try:
            if exc_type is None:
                self.out_dir.mkdir(parents=True, exist_ok=True)
                for src in sorted(self._tmp.rglob("*")):
                    if src.is_file():
                        dst = self.out_dir / src.relative_to(self._tmp)
                        dst.parent.mkdir(parents=True, exist_ok=True)
                        os.replace(src, dst)
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


def check_out_dir(out_dir: str | os.PathLike) -> None:
    """Refuse an output directory that cannot be one, before any work is done."""
    p = Path(out_dir)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"--out {p}: exists and is not a directory")
    anc = p.resolve().parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK):
        raise ConfigError(f"--out {p}: cannot create a directory under {anc}")


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary name in the same directory."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
