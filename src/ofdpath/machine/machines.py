"""Machines: the :class:`Machine` description of a table-table 5-axis machine and its TOML
files (the built-in ones in ``ofdpath/machine/builtin/*.toml``, or a user's), read by
:func:`load_machine`.

Kinds (SPEC §4, LinuxCNC's ``xyzac-trt`` / ``xyzbc-trt``): the part sits on a table that
rotates by C about Z and tilts by A about X (or B about Y); axis order X Y Z tilt C, mm and
degrees. The transforms are in :mod:`ofdpath.machine.ik`.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ofdpath._types import FloatArray
from ofdpath.config import MAX_COORD_MM, MAX_PIVOT_OFFSET_MM
from ofdpath.errors import MachineError

__all__ = ["Machine", "load_machine", "builtin_machines", "KINDS", "DEFAULT_VMAX",
           "DEFAULT_AMAX"]

KINDS = {"xyzac-trt": ("X", "Y", "Z", "A", "C"), "xyzbc-trt": ("X", "Y", "Z", "B", "C")}

# SPEC §4 defaults (mm/s, deg/s; mm/s², deg/s²).
DEFAULT_VMAX = (275.0, 275.0, 275.0, 100.0, 150.0)
DEFAULT_AMAX = (5000.0, 5000.0, 5000.0, 1000.0, 1000.0)


def _ro(a) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Machine:
    """A table-table 5-axis machine.

    Attributes
    ----------
    name : str
    kind : {"xyzac-trt", "xyzbc-trt"}
    axis_names : tuple of 5 str
        ``("X", "Y", "Z", "A", "C")`` or ``("X", "Y", "Z", "B", "C")``.
    vmax : (5,) float
        Maximum feed velocity per axis [mm/s, mm/s, mm/s, deg/s, deg/s].
    amax : (5,) float
        Maximum acceleration per axis [mm/s², ..., deg/s², deg/s²].
    rapid : (5,) float
        Rapid (G0) velocity per axis, same units as ``vmax``.
    tilt_limits_deg : (lo, hi) float
        Range of the tilt axis (A or B).
    travel_mm : (3, 2) float or None
        Linear travel limits [[xlo, xhi], [ylo, yhi], [zlo, zhi]] of the programmed tip.
    pivot_offset_mm : (3,) float
        Table rotation centre relative to the part origin (part = machine coordinates at
        tilt = C = 0).
    singular_cone_deg : float
        Half-angle of the cone around +Z (tilt ≈ 0) where C is treated as undefined and held.
    description : str
    """

    name: str
    kind: str = "xyzac-trt"
    axis_names: tuple[str, ...] = KINDS["xyzac-trt"]
    vmax: FloatArray = DEFAULT_VMAX  # type: ignore[assignment]  (arrays after __post_init__)
    amax: FloatArray = DEFAULT_AMAX  # type: ignore[assignment]
    rapid: FloatArray = DEFAULT_VMAX  # type: ignore[assignment]
    tilt_limits_deg: tuple[float, float] = (-120.0, 120.0)
    travel_mm: FloatArray | None = None
    pivot_offset_mm: FloatArray = (0.0, 0.0, 0.0)  # type: ignore[assignment]
    singular_cone_deg: float = 0.01
    description: str = ""

    def __post_init__(self) -> None:
        where = f"machine {self.name!r}"
        if self.kind not in KINDS:
            raise MachineError(f"{where}: kind must be one of {sorted(KINDS)}, got {self.kind!r}")
        object.__setattr__(self, "axis_names", KINDS[self.kind])
        for field, n in (("vmax", 5), ("amax", 5), ("rapid", 5), ("pivot_offset_mm", 3)):
            arr = _vector(getattr(self, field), n, f"{where}: {field}")
            if field != "pivot_offset_mm" and not (arr > 0).all():
                raise MachineError(f"{where}: {field} must be positive, got {arr.tolist()}")
            if field == "pivot_offset_mm" and np.abs(arr).max() > MAX_PIVOT_OFFSET_MM:
                raise MachineError(f"{where}: pivot_offset_mm {arr.tolist()} lies farther than "
                                   f"{MAX_PIVOT_OFFSET_MM:g} mm from the part origin")
            object.__setattr__(self, field, _ro(arr))
        lo, hi = _vector(self.tilt_limits_deg, 2, f"{where}: tilt_limits_deg")
        if not (-180.0 <= lo < hi <= 180.0):
            raise MachineError(f"{where}: tilt_limits_deg must satisfy -180 <= lo < hi <= 180, "
                               f"got [{lo:g}, {hi:g}]")
        object.__setattr__(self, "tilt_limits_deg", (float(lo), float(hi)))
        if self.travel_mm is not None:
            tr = np.array(self.travel_mm, dtype=np.float64)
            if tr.shape != (3, 2) or not np.isfinite(tr).all() or not (tr[:, 0] < tr[:, 1]).all():
                raise MachineError(f"{where}: travel_mm must be [[lo, hi]] for X, Y, Z "
                                   "with lo < hi")
            if np.abs(tr).max() > MAX_COORD_MM:
                raise MachineError(f"{where}: travel_mm reaches {np.abs(tr).max():g} mm, "
                                   f"beyond the {MAX_COORD_MM:g} mm of any machine")
            object.__setattr__(self, "travel_mm", _ro(tr))
        cone = float(self.singular_cone_deg)
        if not (0.0 <= cone < 10.0):
            raise MachineError(f"{where}: singular_cone_deg must be in [0, 10), got {cone:g}")
        object.__setattr__(self, "singular_cone_deg", cone)

    @property
    def tilt_name(self) -> str:
        """Letter of the tilt axis: ``"A"`` or ``"B"``."""
        return self.axis_names[3]


def _vector(value, n: int, where: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise MachineError(f"{where}: expected {n} numbers, got {value!r}") from None
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise MachineError(f"{where}: expected {n} finite numbers, got {value!r}")
    return arr


# --------------------------------------------------------------------------- loading

_KEYS = {"name", "kind", "description", "velocity_max", "acceleration_max", "rapid_velocity",
         "tilt_limits_deg", "pivot_offset_mm", "travel_mm", "singular_cone_deg"}
_REQUIRED = ("kind", "velocity_max", "acceleration_max")


def builtin_machines() -> list[str]:
    """Names of the machines shipped in ``ofdpath/machine/builtin/*.toml``."""
    root = resources.files("ofdpath.machine") / "builtin"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_machine(name_or_path: str | os.PathLike | Machine) -> Machine:
    """Load a machine by built-in name (``"haas-vf2tr"``) or from a TOML file.

    The file holds ``kind``, ``velocity_max`` and ``acceleration_max`` (5 numbers each, axis
    order X Y Z tilt C, mm/s and deg/s), and optionally ``name``, ``description``,
    ``rapid_velocity`` (default: ``velocity_max``), ``tilt_limits_deg`` (default [-120, 120]),
    ``pivot_offset_mm`` (default [0, 0, 0]), ``singular_cone_deg`` and a ``[travel_mm]`` table
    with ``x``, ``y``, ``z`` = [lo, hi].

    Raises
    ------
    MachineError
        Unknown name, unreadable or invalid file, missing or unknown keys, bad limits; the
        message names the machine or file.
    """
    if isinstance(name_or_path, Machine):
        return name_or_path
    text_name = os.fspath(name_or_path)
    looks_like_path = (text_name.endswith(".toml") or os.sep in text_name
                       or (os.altsep is not None and os.altsep in text_name))
    try:
        is_file = Path(text_name).is_file()
    except (OSError, ValueError):   # a name too long for a path, a NUL byte
        is_file = False
    if looks_like_path or (is_file and text_name not in builtin_machines()):
        path = Path(text_name)
        where = f"machine file {text_name}"
        try:
            if path.exists() and not path.is_file():   # a named pipe would block the read
                raise MachineError(f"{where}: not a regular file")
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise MachineError(f"{where}: not a UTF-8 text file") from None
        except tomllib.TOMLDecodeError as exc:
            raise MachineError(f"{where}: invalid TOML ({str(exc).splitlines()[0]})") from None
        except (OSError, ValueError) as exc:    # ValueError: a NUL byte in the name
            msg = getattr(exc, "strerror", None) or exc
            raise MachineError(f"{where}: cannot read ({msg})") from None
        default_name = path.stem
    else:
        names = builtin_machines()
        if text_name not in names:
            raise MachineError(f"--machine: unknown machine {text_name!r} "
                               f"(built-in: {', '.join(names)}; or give a .toml file)")
        where = f"machine {text_name!r}"
        res = resources.files("ofdpath.machine") / "builtin" / f"{text_name}.toml"
        data = tomllib.loads(res.read_text(encoding="utf-8"))
        default_name = text_name
    return _from_dict(data, where, default_name)


_LISTS = {"velocity_max": 5, "acceleration_max": 5, "rapid_velocity": 5, "pivot_offset_mm": 3,
          "tilt_limits_deg": 2}


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_types(data: dict, where: str) -> None:
    """Every key of a machine file has the TOML type it needs (a string, a number, a list of
    numbers), so that a wrong type is one line naming the key, not an error inside."""
    for key in ("name", "kind", "description"):
        if key in data and not isinstance(data[key], str):
            raise MachineError(f"{where}: {key} must be a string, got {data[key]!r}")
    for key, n in _LISTS.items():
        if key in data:
            v = data[key]
            if not isinstance(v, list) or len(v) != n or not all(_number(x) for x in v):
                raise MachineError(f"{where}: {key} must be a list of {n} numbers, got {v!r}")
    if "singular_cone_deg" in data and not _number(data["singular_cone_deg"]):
        raise MachineError(f"{where}: singular_cone_deg must be a number, got "
                           f"{data['singular_cone_deg']!r}")
    travel = data.get("travel_mm")
    if isinstance(travel, dict):
        for axis, v in travel.items():
            if not isinstance(v, list) or len(v) != 2 or not all(_number(x) for x in v):
                raise MachineError(f"{where}: travel_mm.{axis} must be [lo, hi] (two numbers), "
                                   f"got {v!r}")


def _from_dict(data: dict, where: str, default_name: str) -> Machine:
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise MachineError(f"{where}: unknown key(s) {', '.join(unknown)}")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise MachineError(f"{where}: missing key(s) {', '.join(missing)}")
    _check_types(data, where)
    travel = data.get("travel_mm")
    if travel is not None:
        if not isinstance(travel, dict) or set(travel) != {"x", "y", "z"}:
            raise MachineError(f"{where}: [travel_mm] needs exactly x, y, z = [lo, hi]")
        travel = [travel["x"], travel["y"], travel["z"]]
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise MachineError(f"{where}: name must be a non-empty string")
    kind = data["kind"]
    if kind not in KINDS:
        raise MachineError(f"{where}: kind must be one of {sorted(KINDS)}, got {kind!r}")
    try:
        return Machine(
            name=name,
            kind=kind,
            description=str(data.get("description", "")),
            vmax=data["velocity_max"],
            amax=data["acceleration_max"],
            rapid=data.get("rapid_velocity", data["velocity_max"]),
            tilt_limits_deg=tuple(data.get("tilt_limits_deg", (-120.0, 120.0))),
            pivot_offset_mm=data.get("pivot_offset_mm", (0.0, 0.0, 0.0)),
            travel_mm=travel,
            singular_cone_deg=data.get("singular_cone_deg", 0.01),
        )
    except MachineError as exc:
        msg = str(exc)
        # Re-anchor the message on the file rather than the machine's name.
        tail = msg.split(": ", 1)[1] if ": " in msg else msg
        raise MachineError(f"{where}: {tail}") from None
    except (TypeError, ValueError) as exc:
        raise MachineError(f"{where}: invalid value ({exc})") from None
