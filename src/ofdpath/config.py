"""Frozen option sets with units in the names. Every value is checked when it is built."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ofdpath.errors import ConfigError


def _finite_positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ConfigError(f"{name}: must be a positive finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class ToolConfig:
    """A ball-end mill and the finishing tolerance.

    The shank and holder sizes are used by the collision check of the tool axis.
    """

    radius_mm: float = 2.0
    scallop_mm: float = 0.1
    feed_mm_s: float = 35.0
    shank_length_mm: float = 30.0
    shank_diameter_mm: float = 4.0
    holder_length_mm: float = 40.0
    holder_diameter_mm: float = 30.0

    def __post_init__(self) -> None:
        for name in (
            "radius_mm",
            "scallop_mm",
            "feed_mm_s",
            "shank_length_mm",
            "shank_diameter_mm",
            "holder_length_mm",
            "holder_diameter_mm",
        ):
            object.__setattr__(self, name, _finite_positive(f"--{_opt(name)}", getattr(self, name)))
        if self.scallop_mm >= self.radius_mm:
            raise ConfigError(
                f"--scallop: {self.scallop_mm:g} mm must be smaller than the tool radius "
                f"{self.radius_mm:g} mm"
            )

    @property
    def flat_strip_mm(self) -> float:
        """Strip width on a plane, sqrt(8 h r) (eq 2.1 with R -> infinity)."""
        return math.sqrt(8.0 * self.scallop_mm * self.radius_mm)


def _opt(field: str) -> str:
    """CLI option name of a config field: radius_mm -> tool-radius, scallop_mm -> scallop."""
    names = {"radius_mm": "tool-radius", "scallop_mm": "scallop", "feed_mm_s": "feed"}
    return names.get(field, field.rsplit("_", 1)[0].replace("_", "-"))
