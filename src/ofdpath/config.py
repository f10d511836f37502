"""Frozen option sets with units in the names. Every value is checked when it is built."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from ofdpath.errors import ConfigError


def _finite_positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ConfigError(f"{name}: must be a positive finite number, got {value!r}")
    return v


#: The programmed feed F0 the G-code can carry (mm/s): its F words print to 0.001 mm/min, and
#: no machine feeds faster than 100 m/s.
FEED_RANGE_MM_S = (0.01, 1.0e5)

# Sizes a table/tilting machine can hold. Checked up front (intake, the option sets and the
# planner's setup) so that an absurd size is one line naming the input, never a MemoryError
# or an overflow deep inside a stage.

#: The largest extent of a part (mm): the tables of the largest table/tilting (trunnion)
#: machines are about 1.5 m across. A machine file's ``[travel_mm]`` bounds it further.
MAX_PART_MM = 2000.0
#: The farthest a coordinate of the part may lie from the file's origin (mm).
MAX_COORD_MM = 1.0e5
#: The largest pivot offset of a machine file (mm): the table's centre from the part origin.
MAX_PIVOT_OFFSET_MM = 1.0e4
#: The smallest largest extent of a part (mm): one micrometre.
MIN_PART_MM = 1.0e-3
#: The largest ball radius (mm): ball-end mills end near 50 mm diameter.
MAX_TOOL_RADIUS_MM = 50.0
#: The longest shank or holder (mm).
MAX_TOOL_LENGTH_MM = 1000.0
#: The most CC points the planner estimates before it plans (the part's area over the strip
#: width and the step): a narrower strip (a scallop far below the tool's reach) is refused.
MAX_CC_POINTS = 2_000_000
#: The most surface samples of a cut simulation (``--verify-samples``, ``verify --samples``):
#: a sample costs about 1 kB while it is judged.
MAX_VERIFY_SAMPLES = 5_000_000
#: The largest orientation field side (``--field-size``): 1024 x 1024 cells take about 0.8 GB
#: in the detection stage (4096 took 12.5 GB).
MAX_FIELD_SIZE = 1024


@dataclass(frozen=True)
class ToolConfig:
    """A ball-end mill and the finishing tolerance.

    The shank and holder sizes are used by the collision checks (tool axis, retracts, the
    simulation). The shank's diameter is the ball's unless given: a plain ball-end mill.
    """

    radius_mm: float = 2.0
    scallop_mm: float = 0.1
    feed_mm_s: float = 35.0
    shank_length_mm: float = 30.0
    shank_diameter_mm: float | None = None
    holder_length_mm: float = 40.0
    holder_diameter_mm: float = 30.0

    def __post_init__(self) -> None:
        if self.shank_diameter_mm is None:
            r = _finite_positive("--tool-radius", self.radius_mm)
            object.__setattr__(self, "shank_diameter_mm", 2.0 * r)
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
        lo, hi = FEED_RANGE_MM_S
        if not lo <= self.feed_mm_s <= hi:
            raise ConfigError(f"--feed: {self.feed_mm_s:g} mm/s is outside {lo:g} to {hi:g} mm/s")
        if self.radius_mm > MAX_TOOL_RADIUS_MM:
            raise ConfigError(f"--tool-radius: {self.radius_mm:g} mm is larger than the "
                              f"{MAX_TOOL_RADIUS_MM:g} mm of the largest ball-end mill")
        for name in ("shank_diameter_mm", "holder_diameter_mm"):
            if getattr(self, name) > 2 * MAX_TOOL_RADIUS_MM * 3:
                raise ConfigError(f"--{_opt(name)}: {getattr(self, name):g} mm is larger than "
                                  f"the {6 * MAX_TOOL_RADIUS_MM:g} mm a spindle holds")
        for name in ("shank_length_mm", "holder_length_mm"):
            if getattr(self, name) > MAX_TOOL_LENGTH_MM:
                raise ConfigError(f"--{_opt(name)}: {getattr(self, name):g} mm is longer than "
                                  f"the {MAX_TOOL_LENGTH_MM:g} mm a spindle holds")
        if self.scallop_mm >= self.radius_mm:
            raise ConfigError(
                f"--scallop: {self.scallop_mm:g} mm must be smaller than the tool radius "
                f"{self.radius_mm:g} mm"
            )


def check_seed(seed: int, name: str = "--seed") -> int:
    """A random seed numpy takes (``default_rng``): a non-negative integer."""
    if isinstance(seed, bool) or int(seed) != seed or int(seed) < 0:
        raise ConfigError(f"{name}: {seed!r} must be a non-negative integer")
    return int(seed)


def check_samples(n: int, name: str = "--samples", least: int = 1) -> int:
    """A count of simulation samples: from ``least`` to :data:`MAX_VERIFY_SAMPLES`."""
    if isinstance(n, bool) or int(n) != n or not least <= int(n) <= MAX_VERIFY_SAMPLES:
        raise ConfigError(f"{name}: {n!r} must be an integer from {least} to "
                          f"{MAX_VERIFY_SAMPLES}")
    return int(n)


def _opt(field: str) -> str:
    """CLI option name of a config field: radius_mm -> tool-radius, scallop_mm -> scallop."""
    names = {"radius_mm": "tool-radius", "scallop_mm": "scallop", "feed_mm_s": "feed"}
    return names.get(field, field.rsplit("_", 1)[0].replace("_", "-"))


#: The competing strategies of the paper's comparisons (ofdpath.paths.baselines).
BASELINES = ("iso-u", "iso-v", "iso-planar", "sfc", "offset")
#: Every ``--strategy``: auto, the pattern strategies, the baselines, iso-scallop, regions.
STRATEGIES = ("auto", "contour", "spiral", "radial", "zigzag", *BASELINES, "iso-scallop", "regions")
#: Tool-axis modes (ofdpath.machine.axis), ``--axis``.
AXIS_MODES = ("normal", "min-rotation", "fixed", "indexed")
FLATTEN_METHODS = ("auto", "harmonic-circle", "harmonic-square")
OFD_MODES = ("strip", "kinematic")
ORIGINS = ("table", "as-is")
#: How the F words are read (``--feed-mode``, SPEC §4): G93 for the moves that turn the
#: rotaries and G94 elsewhere, G93 throughout, or G94 throughout.
FEED_MODES = ("mixed", "inverse-time", "units-per-minute")
#: Pattern detection (ofdpath.field.moments): the window as a share of the field's side, and
#: the largest invariant distance ζ at which a template matches (the paper's threshold).
WINDOW_FRAC = 2.0 / 3.0
ZETA = 0.15


@dataclass(frozen=True)
class PlanConfig:
    """Everything ``ofdpath.plan.plan`` needs besides the mesh. Recorded in plan.json."""

    tool: ToolConfig = ToolConfig()
    machine: str = "haas-vf2tr"
    strategy: str = "auto"
    angle_deg: float | None = None
    flatten: str = "auto"
    ofd: str = "strip"
    field_size: int = 256
    chord_tol_mm: float = 0.005
    max_step_mm: float | None = None
    axis: str = "min-rotation"
    lead_deg: float = 0.0
    tilt_deg: float = 0.0
    max_tilt_deg: float = 60.0
    min_lead_deg: float = 0.0
    axis_tol_deg: float = 1.0
    kin_tol_mm: float = 0.005
    collision_check: bool = True
    origin: str = "table"
    feed_mode: str = "mixed"
    verify: bool = True
    verify_samples: int = 200_000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ConfigError(f"--strategy: unknown {self.strategy!r} (choose from {', '.join(STRATEGIES)})")
        if self.flatten not in FLATTEN_METHODS:
            raise ConfigError(f"--flatten: unknown {self.flatten!r} (choose from {', '.join(FLATTEN_METHODS)})")
        if self.ofd not in OFD_MODES:
            raise ConfigError(f"--ofd: unknown {self.ofd!r} (choose from {', '.join(OFD_MODES)})")
        if self.angle_deg is not None and not math.isfinite(float(self.angle_deg)):
            raise ConfigError(f"--angle: {self.angle_deg!r} is not a finite angle")
        if not (16 <= int(self.field_size) <= MAX_FIELD_SIZE):
            raise ConfigError(f"--field-size: {self.field_size!r} must be between 16 and "
                              f"{MAX_FIELD_SIZE}")
        _finite_positive("--chord-tol", self.chord_tol_mm)
        _finite_positive("--kin-tol", self.kin_tol_mm)
        if self.max_step_mm is not None:
            _finite_positive("--max-step", self.max_step_mm)
        if self.feed_mode not in FEED_MODES:
            raise ConfigError(f"--feed-mode: unknown {self.feed_mode!r} (choose from "
                              f"{', '.join(FEED_MODES)})")
        if self.origin not in ORIGINS:
            raise ConfigError(f"--origin: unknown {self.origin!r} (choose table or as-is)")
        check_samples(self.verify_samples, "--verify-samples", least=1000)
        check_seed(self.seed)

    def to_dict(self) -> dict:
        return asdict(self)
