"""The planner's lazy weighing of candidates (planner._fastest, planner._next_to_settle): on
random candidates whose full times are never below their bounds, it picks and settles the
very programs that planning every candidate in full picks and settles, and plans fewer."""

from types import SimpleNamespace

import numpy as np
import pytest

from ofdpath.plan import planner


class Entry(planner._Lazy):
    """A candidate whose full time is known to the test, counted when planned."""

    def __init__(self, quick_s, full_s, calls):
        super().__init__(None, None, SimpleNamespace(time_s=quick_s,
                                                     axes=SimpleNamespace(mode="min-rotation")),
                         None)
        self.full_s, self.calls = full_s, calls

    def realise(self):
        if self.full is None:
            self.calls.append(self)
            self.full = SimpleNamespace(time_s=self.full_s)
        return self.full


def _settle_all(full_s, settled_s, margin, most):
    """The reference: every program planned, taken in the order of full times."""
    order = sorted(range(len(full_s)), key=lambda k: full_s[k])
    done, out = [], []
    for k in order[:most]:
        if done and full_s[k] > margin * min(done):
            break
        out.append(k)
        done.append(settled_s[k])
    return out


@pytest.mark.parametrize("seed", range(40))
def test_lazy_weighing_picks_and_settles_what_full_planning_does(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    floor = 0.9
    monkeypatch.setitem(planner.QUICK_FLOOR, "min-rotation", floor)
    quick = rng.uniform(100.0, 200.0, n)
    full = quick * rng.uniform(floor, 1.6, n)            # never below the bound
    settled = full * rng.uniform(0.8, 1.1, n)             # settling moves the time either way
    calls = []
    entries = [Entry(q, f, calls) for q, f in zip(quick, full)]
    best = planner._fastest(entries)
    assert best is entries[int(np.argmin(full))]
    # Settling, as choose() does it (a settled program passes with the time drawn here).
    taken, done = [], []
    while len(taken) < planner.SETTLE_MAX:
        bar = planner.SETTLE_MARGIN * min(done) if done else np.inf
        p = planner._next_to_settle(entries, bar)
        if p is None:
            break
        k = next(i for i, e in enumerate(entries) if e.full is p)
        taken.append(k)
        if p.time_s > bar:
            break
        done.append(settled[k])
    ref = _settle_all(full, settled, planner.SETTLE_MARGIN, planner.SETTLE_MAX)
    # The lazy loop also takes (and stops at) the first program over the bar, as choose() does.
    assert [k for k in taken if k in ref] == ref
    assert len(taken) <= len(ref) + 1
    assert len(calls) <= n


def test_a_clear_loser_is_never_planned_in_full(monkeypatch):
    monkeypatch.setitem(planner.QUICK_FLOOR, "min-rotation", 0.9)
    calls = []
    entries = [Entry(100.0, 101.0, calls), Entry(150.0, 140.0, calls)]
    assert planner._fastest(entries) is entries[0]
    p = planner._next_to_settle(entries, np.inf)
    assert p is entries[0].full
    # Settled at 100 s: the loser's bound 135 s is past the bar of 110 s.
    assert planner._next_to_settle(entries, planner.SETTLE_MARGIN * 100.0) is None
    assert calls == [entries[0]]
