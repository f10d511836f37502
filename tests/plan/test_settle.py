"""Settling's widening steps: a trial no faster than the program it must beat is never kept,
and is not verified (its time decides before the simulation would)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import pytest

from ofdpath.plan import settle
from ofdpath.plan.stages import StageTimer


@dataclasses.dataclass(frozen=True)
class _Prog:
    """The fields of a Program that settle_spacing reads."""
    t: float
    verify: object = None
    width_factor: float = 1.0
    strategy: str = "zigzag"
    alpha_deg: float | None = 0.0
    toolpath: object = dataclasses.field(default_factory=lambda: SimpleNamespace(meta={}))
    axes: object = dataclasses.field(default_factory=lambda: SimpleNamespace(mode="inclined"))

    @property
    def time_s(self) -> float:
        return self.t


def _verdict(ok: float = 0.9995, passed: bool = True):
    return SimpleNamespace(scallop_ok_fraction=ok, passed=passed, max_gouge_mm=0.001,
                           rapid_contacts=0)


@pytest.mark.parametrize("times, kept, checked", [
    # 1.05 x faster and passing, 1.1 x slower than it: kept 1.05, 1.1 never verified.
    ({1.05: 95.0, 1.1: 96.0}, 1.05, [1.05]),
    # 1.05 x no faster than the program itself: nothing verified, the program kept.
    ({1.05: 100.0}, 1.0, []),
    # Every step faster: each verified, the widest kept.
    ({f: 100.0 - 10 * i for i, f in enumerate(settle.WIDEN_FACTORS, 1)},
     settle.WIDEN_FACTORS[-1], list(settle.WIDEN_FACTORS)),
])
def test_a_widening_step_no_faster_is_not_verified(monkeypatch, times, kept, checked):
    calls: list[float] = []
    monkeypatch.setattr(settle, "make_tracks",
                        lambda analysis, s, a, *, width_factor, local_factor:
                        SimpleNamespace(meta={"factor": width_factor}))
    monkeypatch.setattr(settle, "realise",
                        lambda analysis, tp, s, a, stage, *, verify, axis_mode:
                        _Prog(t=times[tp.meta["factor"]],
                              verify=_verdict() if verify else None))

    def verified(analysis, prog, stage):
        calls.append(prog.width_factor)
        return dataclasses.replace(prog, verify=_verdict())

    monkeypatch.setattr(settle, "verified", verified)
    prog = _Prog(t=100.0, verify=_verdict())
    out, notes = settle.settle_spacing(None, prog, StageTimer())
    assert calls == checked
    assert out.width_factor == kept and out.verify is not None
    assert len(notes) == len(checked) and all("widened" in n for n in notes)
