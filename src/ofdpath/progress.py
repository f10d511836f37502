"""Progress on long stages, for the terminal only.

:func:`stage_progress` returns a :class:`StageProgress`: call it with a stage name when the
stage starts (it is a valid ``progress`` for :func:`ofdpath.plan.plan`); it prints one
line per finished stage with its time and, inside ``with``, a spinner for the running one.
``bar(total, label)`` gives a bar for a loop of known length. Everything is silent when the
stream is not a terminal (pipes, CI logs, tests) or with ``quiet=True``, so ``--json`` output
and redirected runs stay clean.

>>> import io
>>> p = stage_progress(stream=io.StringIO())   # not a terminal: silent
>>> p.enabled
False
>>> p("curvature"); p.close()
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from typing import IO, Any, Callable, Iterator


class StageProgress:
    """Stage-by-stage progress on a terminal (rich); a no-op when ``enabled`` is False.

    Parameters
    ----------
    enabled : bool
        Draw anything at all.
    stream : text stream
        Where to draw (default ``sys.stderr``).
    force_terminal : bool
        Draw even if ``stream`` is not a terminal (tests).
    """

    def __init__(self, *, enabled: bool, stream: IO[str] | None = None,
                 force_terminal: bool = False) -> None:
        self.enabled = bool(enabled)
        self._stream = stream if stream is not None else sys.stderr
        self._console: Any = None
        self._status: Any = None
        self._stage: str | None = None
        self._t0 = 0.0
        self._start = time.perf_counter()
        self.times_s: dict[str, float] = {}
        if self.enabled:
            # rich is imported only to draw: every command loads this module, and rich's
            # console costs ~25 ms (its progress bars ~50 ms) on a ~270 ms start-up
            # (python -X importtime, after `import ofdpath.cli` and the parser).
            from rich.console import Console

            self._console = Console(file=self._stream, force_terminal=force_terminal or None,
                                    highlight=False, soft_wrap=True)

    # -- stages -------------------------------------------------------------------------
    def __call__(self, stage: str) -> None:
        """Stage ``stage`` starts now (the previous one, if any, is finished)."""
        now = time.perf_counter()
        self._finish(now)
        self._stage, self._t0 = stage, now
        if self._status is not None:
            self._status.update(f"[bold]{stage}[/] ...")

    def _finish(self, now: float) -> None:
        if self._stage is None:
            return
        dt = now - self._t0
        self.times_s[self._stage] = self.times_s.get(self._stage, 0.0) + dt
        if self._console is not None:
            self._console.print(f"  [green]✓[/] {self._stage:<22} {dt:7.2f} s")
        self._stage = None

    def close(self) -> None:
        """Finish the running stage and remove the spinner."""
        self._finish(time.perf_counter())
        if self._status is not None:
            self._status.stop()
            self._status = None

    def __enter__(self) -> "StageProgress":
        if self._console is not None:
            self._status = self._console.status("starting ...", spinner="dots")
            self._status.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
        if self._console is not None and exc[0] is None and self.times_s:
            total = time.perf_counter() - self._start
            self._console.print(f"  [bold]done[/] {'':<22} {total:7.2f} s")

    # -- bars ---------------------------------------------------------------------------
    @contextmanager
    def bar(self, total: int, label: str) -> Iterator[Callable[[int], None]]:
        """A bar for ``total`` steps; yields ``advance(n=1)``.

        >>> import io
        >>> with stage_progress(stream=io.StringIO()).bar(3, "x") as advance:
        ...     for _ in range(3):
        ...         advance(1)
        """
        if self._console is None:
            yield lambda n=1: None
            return
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn  # ~50 ms, see above

        # rich shows one live display at a time: pause the spinner while the bar runs.
        if self._status is not None:
            self._status.stop()
        prog = Progress(TextColumn("  {task.description}"), BarColumn(),
                        TextColumn("{task.completed}/{task.total}"), TimeRemainingColumn(),
                        console=self._console, transient=True)
        with prog:
            task = prog.add_task(label, total=total)
            yield lambda n=1: prog.advance(task, n)
        if self._status is not None:
            self._status.start()


def stage_progress(*, quiet: bool = False, stream: IO[str] | None = None,
                   force_terminal: bool = False) -> StageProgress:
    """A :class:`StageProgress` that draws only on a terminal and never with ``quiet``.

    Parameters
    ----------
    quiet : bool
        ``--quiet`` (or ``--json``): draw nothing.
    stream : text stream, default ``sys.stderr``
    force_terminal : bool
        Draw even when ``stream`` is not a terminal.
    """
    stream = stream if stream is not None else sys.stderr
    tty = bool(getattr(stream, "isatty", lambda: False)())
    return StageProgress(enabled=not quiet and (tty or force_terminal), stream=stream,
                         force_terminal=force_terminal)


def progress_from_args(args: Any) -> StageProgress:
    """:func:`stage_progress` for a command's ``args`` (``--quiet`` and ``--json`` silence it)."""
    return stage_progress(quiet=bool(getattr(args, "quiet", False) or getattr(args, "json", False)))
