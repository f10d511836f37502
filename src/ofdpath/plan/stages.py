"""The planner's stage timer: wall time per stage name, and a progress callback."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["ProgressFn", "StageTimer"]

ProgressFn = Callable[[str], None]


class StageTimer:
    """``with timer("tracks"): ...`` adds the block's wall time to ``timings["tracks"]`` (s)
    and tells ``progress`` the stage's name as it starts."""

    def __init__(self, timings: dict[str, float] | None = None,
                 progress: ProgressFn | None = None) -> None:
        self.timings = timings if timings is not None else {}
        self.progress = progress

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        if self.progress:
            self.progress(name)
        t0 = time.perf_counter()
        yield
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
