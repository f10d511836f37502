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


#: Cutter shapes (``--tool SHAPE:R[:RC]``): a ball-end mill of radius R, a bull-nose
#: (toroidal) end mill of radius R with corners of radius RC (0 < RC < R), a flat end mill.
TOOL_SHAPES = ("ball", "bullnose", "flat")


@dataclass(frozen=True)
class ToolConfig:
    """A cutter and the finishing tolerance.

    ``shape`` is ``ball`` (radius ``radius_mm``), ``bullnose`` (radius ``radius_mm``, corner
    radius ``corner_radius_mm``) or ``flat`` (corner radius 0). The shank and holder sizes are
    used by the collision checks (tool axis, retracts, the simulation). The shank's diameter is
    the cutter's unless given. A flat or bull-nose cutter is inclined to the surface by a lead
    between ``lead_min_deg`` and ``lead_max_deg`` in the feed direction (:mod:`ofdpath.machine.shape`).
    """

    radius_mm: float = 2.0
    scallop_mm: float = 0.1
    feed_mm_s: float = 35.0
    shank_length_mm: float = 30.0
    shank_diameter_mm: float | None = None
    holder_length_mm: float = 40.0
    holder_diameter_mm: float = 30.0
    shape: str = "ball"
    corner_radius_mm: float | None = None
    lead_min_deg: float = 3.0
    lead_max_deg: float = 30.0

    def __post_init__(self) -> None:
        if self.shape not in TOOL_SHAPES:
            raise ConfigError(f"--tool: unknown shape {self.shape!r} (choose from "
                              f"{', '.join(TOOL_SHAPES)})")
        if self.shape == "ball":
            if self.corner_radius_mm is not None and self.corner_radius_mm != self.radius_mm:
                raise ConfigError("--tool: a ball's corner radius is its radius")
            object.__setattr__(self, "corner_radius_mm",
                               _finite_positive("--tool-radius", self.radius_mm))
        elif self.shape == "flat":
            if self.corner_radius_mm not in (None, 0, 0.0):
                raise ConfigError("--tool: a flat end mill has no corner radius "
                                  "(use bullnose:R:RC)")
            object.__setattr__(self, "corner_radius_mm", 0.0)
        else:
            R = _finite_positive("--tool", self.radius_mm)
            rc = _finite_positive("--tool: corner radius", self.corner_radius_mm
                                  if self.corner_radius_mm is not None else math.nan)
            if not rc < R:
                raise ConfigError(f"--tool: bullnose corner radius {rc:g} mm must be smaller "
                                  f"than the radius {R:g} mm (bullnose:R:RC; RC = R is a ball)")
            object.__setattr__(self, "corner_radius_mm", rc)
        for name in ("lead_min_deg", "lead_max_deg"):
            try:
                v = float(getattr(self, name))
            except (TypeError, ValueError):
                raise ConfigError(f"--tool-lead: expected a number, got {getattr(self, name)!r}") from None
            object.__setattr__(self, name, v)
        if not (0.5 <= self.lead_min_deg <= self.lead_max_deg <= 60.0):
            raise ConfigError(f"--tool-lead: {self.lead_min_deg:g}..{self.lead_max_deg:g} deg must "
                              "satisfy 0.5 <= min <= max <= 60")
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

    @property
    def is_ball(self) -> bool:
        return self.shape == "ball"

    @property
    def core_radius_mm(self) -> float:
        """Radius of the flat part of the bottom, ``R - rc`` (0 for a ball)."""
        return float(self.radius_mm - self.corner_radius_mm)

    def label(self) -> str:
        """``ball:2``, ``bullnose:5:1``, ``flat:3`` (the ``--tool`` spelling)."""
        if self.shape == "bullnose":
            return f"bullnose:{self.radius_mm:g}:{self.corner_radius_mm:g}"
        return f"{self.shape}:{self.radius_mm:g}"


def parse_tool(text: str) -> tuple[str, float, float | None]:
    """``--tool SHAPE:R[:RC]`` -> (shape, R, RC or None); RC only for ``bullnose``."""
    parts = str(text).strip().split(":")
    shape = parts[0].lower()
    if shape not in TOOL_SHAPES:
        raise ConfigError(f"--tool: {text!r}: unknown shape {parts[0]!r} (choose from "
                          f"{', '.join(TOOL_SHAPES)}: ball:R, bullnose:R:RC, flat:R)")
    want = 3 if shape == "bullnose" else 2
    if len(parts) != want:
        spell = "bullnose:R:RC" if shape == "bullnose" else f"{shape}:R"
        raise ConfigError(f"--tool: {text!r}: expected {spell} (radii in mm)")
    try:
        vals = [float(x) for x in parts[1:]]
    except ValueError:
        raise ConfigError(f"--tool: {text!r}: radii must be numbers in mm") from None
    for v in vals:
        if not math.isfinite(v) or v <= 0:
            raise ConfigError(f"--tool: {text!r}: radii must be positive finite numbers")
    return shape, vals[0], (vals[1] if shape == "bullnose" else None)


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
    hold_tol_deg: float = 1.5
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
        if not self.tool.is_ball and self.axis in ("normal", "indexed"):
            raise ConfigError(f"--axis {self.axis}: a {self.tool.shape} cutter's axis leans by "
                              "its lead, held over stretches (the default) or is fixed "
                              "(--axis fixed)")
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
        if not math.isfinite(float(self.hold_tol_deg)) or not (0.0 <= self.hold_tol_deg <= 10.0):
            raise ConfigError(f"--hold-tol: {self.hold_tol_deg!r} deg must be in [0, 10]")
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
