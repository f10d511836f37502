"""Five-axis table-table kinematics: machines from TOML, inverse and forward transforms.

Convention (SPEC §4, LinuxCNC's ``xyzac-trt`` / ``xyzbc-trt``): the part sits on a table that
rotates by C about Z and tilts by A about X (or B about Y). For a point p in part coordinates

    m = R_tilt · Rz(C) · (p − o) + o,      R_tilt = Rx(A) or Ry(B),

with o the table rotation centre (``pivot_offset_mm``) relative to the part origin (zero by
default: the pivot is the part origin). The tool axis is +Z of the machine, so in part
coordinates it is ``t = Rz(−C) · R_tilt(−tilt) · ẑ``:

    xyzac-trt:  t = ( sin A sin C,  sin A cos C,  cos A)
    xyzbc-trt:  t = (−sin B cos C,  sin B sin C,  cos B)

Both are ``t = sin(tilt) · u(C) + cos(tilt) · ẑ`` with a horizontal unit vector u(C), so every
orientation has two solutions: (tilt, C) and (−tilt, C + 180°). Programmed X Y Z is the tool tip.

Joints are ``(N, 5)``: X Y Z in mm (machine coordinates of the tip), then tilt and C in degrees.
Angles are degrees at the interface, radians inside.

Near tilt = 0 the C angle of an axis is ill-defined: a path passing beside +Z turns C by up to
180° over a few points, and the controller's joint-linear interpolation then turns the part
under the tool. ``ik(..., axis_tol_deg=)`` lets the programmed axis deviate by a small angle
(the ball centre stays exact) and chooses the smoothest C inside that tolerance; after it,
:func:`refine_path` inserts points wherever a joint-linear move would still take the ball centre
off the chord by more than a tolerance (the kinematic, or nonlinearity, error).
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.errors import MachineError

__all__ = [
    "Machine",
    "load_machine",
    "builtin_machines",
    "ik",
    "ik_checked",
    "ik_pointwise",
    "fk",
    "tool_axis",
    "machine_coords",
    "part_coords",
    "refine_path",
    "Refined",
    "DEFAULT_AXIS_TOL_DEG",
]

# Axis deviation a ball-end mill tolerates near A = 0 (deg): the ball centre stays exact, only
# the shank leans by this much more or less. Used by the pipeline; ``ik`` defaults to exact.
DEFAULT_AXIS_TOL_DEG = 1.0

KINDS = {"xyzac-trt": ("X", "Y", "Z", "A", "C"), "xyzbc-trt": ("X", "Y", "Z", "B", "C")}

# SPEC §4 defaults (mm/s, deg/s; mm/s², deg/s²).
DEFAULT_VMAX = (275.0, 275.0, 275.0, 100.0, 150.0)
DEFAULT_AMAX = (5000.0, 5000.0, 5000.0, 1000.0, 1000.0)

# Penalty (in seconds of axis motion) for a point outside the limits in the branch choice:
# larger than any C or tilt move between neighbours, so limits are honoured first.
_LIMIT_PENALTY = 1.0e6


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
    if looks_like_path or (Path(text_name).is_file() and text_name not in builtin_machines()):
        path = Path(text_name)
        where = f"machine file {text_name}"
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise MachineError(f"{where}: cannot read ({exc.strerror or exc})") from None
        except UnicodeDecodeError:
            raise MachineError(f"{where}: not a UTF-8 text file") from None
        except tomllib.TOMLDecodeError as exc:
            raise MachineError(f"{where}: invalid TOML ({str(exc).splitlines()[0]})") from None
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


def _from_dict(data: dict, where: str, default_name: str) -> Machine:
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise MachineError(f"{where}: unknown key(s) {', '.join(unknown)}")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise MachineError(f"{where}: missing key(s) {', '.join(missing)}")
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


# --------------------------------------------------------------------------- rotations

def _wrap(deg: np.ndarray) -> np.ndarray:
    """Angle in [-180, 180)."""
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def _rotate(machine: Machine, p: np.ndarray, tilt_deg: np.ndarray, c_deg: np.ndarray,
            inverse: bool = False) -> np.ndarray:
    """Apply ``R_tilt · Rz(C)`` (or its inverse) to vectors p (N, 3)."""
    a = np.radians(tilt_deg)
    c = np.radians(c_deg)
    ca, sa, cc, sc = np.cos(a), np.sin(a), np.cos(c), np.sin(c)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    out = np.empty_like(p, dtype=np.float64)
    if not inverse:
        qx, qy = cc * x - sc * y, sc * x + cc * y
        if machine.kind == "xyzac-trt":
            out[:, 0], out[:, 1], out[:, 2] = qx, ca * qy - sa * z, sa * qy + ca * z
        else:
            out[:, 0], out[:, 1], out[:, 2] = ca * qx + sa * z, qy, -sa * qx + ca * z
        return out
    if machine.kind == "xyzac-trt":
        qx, qy, qz = x, ca * y + sa * z, -sa * y + ca * z
    else:
        qx, qy, qz = ca * x - sa * z, y, sa * x + ca * z
    out[:, 0], out[:, 1], out[:, 2] = cc * qx + sc * qy, -sc * qx + cc * qy, qz
    return out


def _azimuth(machine: Machine, c_deg: np.ndarray) -> np.ndarray:
    """Horizontal unit vector u(C) (N, 2) with ``t = sin(tilt) u(C) + cos(tilt) ẑ``."""
    c = np.radians(c_deg)
    if machine.kind == "xyzac-trt":
        return np.stack([np.sin(c), np.cos(c)], axis=-1)
    return np.stack([-np.cos(c), np.sin(c)], axis=-1)


def _c_of(machine: Machine, h: np.ndarray) -> np.ndarray:
    """C (deg, in (-180, 180]) of the positive-tilt branch for horizontal axis parts h (N, 2)."""
    if machine.kind == "xyzac-trt":
        return np.degrees(np.arctan2(h[:, 0], h[:, 1]))
    return np.degrees(np.arctan2(h[:, 1], -h[:, 0]))


def tool_axis(machine: Machine, joints: FloatArray) -> FloatArray:
    """Unit tool axis in part coordinates, (N, 3), of joints (N, 5)."""
    j = np.asarray(joints, dtype=np.float64).reshape(-1, 5)
    a = np.radians(j[:, 3])
    u = _azimuth(machine, j[:, 4])
    return np.column_stack([np.sin(a) * u[:, 0], np.sin(a) * u[:, 1], np.cos(a)])


def machine_coords(machine: Machine, p_part: FloatArray, joints: FloatArray) -> FloatArray:
    """Machine coordinates (N, 3) of part points p_part (N, 3) at the rotary positions of joints.

    ``m = R_tilt(joints[:, 3]) · Rz(joints[:, 4]) · (p − o) + o``; joints (N, 5) or (5,)
    (broadcast); only the rotary columns are used.
    """
    p = np.asarray(p_part, dtype=np.float64).reshape(-1, 3)
    j = np.broadcast_to(np.asarray(joints, dtype=np.float64).reshape(-1, 5), (len(p), 5))
    o = machine.pivot_offset_mm
    return _rotate(machine, p - o, j[:, 3], j[:, 4]) + o


def part_coords(machine: Machine, m_machine: FloatArray, joints: FloatArray) -> FloatArray:
    """Inverse of :func:`machine_coords`: part coordinates (N, 3) of machine points."""
    m = np.asarray(m_machine, dtype=np.float64).reshape(-1, 3)
    j = np.broadcast_to(np.asarray(joints, dtype=np.float64).reshape(-1, 5), (len(m), 5))
    o = machine.pivot_offset_mm
    return _rotate(machine, m - o, j[:, 3], j[:, 4], inverse=True) + o


def fk(machine: Machine, joints: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Forward kinematics.

    Parameters
    ----------
    joints : (N, 5) float
        X Y Z (mm, machine coordinates of the tool tip), tilt and C (deg).

    Returns
    -------
    tip : (N, 3) float
        Tool tip in part coordinates (mm).
    axis : (N, 3) float
        Unit tool axis in part coordinates (from tip toward spindle).
    """
    j = np.asarray(joints, dtype=np.float64).reshape(-1, 5)
    return part_coords(machine, j[:, :3], j), tool_axis(machine, j)


# --------------------------------------------------------------------------- inverse

def _check_inputs(tip, axis) -> tuple[np.ndarray, np.ndarray]:
    tip = np.asarray(tip, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64)
    if tip.ndim != 2 or tip.shape[1] != 3 or axis.shape != tip.shape:
        raise ValueError(f"tip and axis must both be (N, 3), got {tip.shape} and {axis.shape}")
    norm = np.linalg.norm(axis, axis=1, keepdims=True)
    if not (np.isfinite(norm).all() and (norm > 1e-12).all() and np.isfinite(tip).all()):
        raise ValueError("tip and axis must be finite, axis non-zero")
    return tip, axis / norm


def _candidates(machine: Machine, axis: np.ndarray, cone_deg: float,
                hold_c: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw C of the positive branch per point (held inside the singular cone) and the mask.

    hold_c : (N,) or None. C to use at singular points; None = previous/next defined C.
    """
    h = axis[:, :2]
    sing = np.hypot(h[:, 0], h[:, 1]) <= math.sin(math.radians(cone_deg)) + 1e-15
    c = _c_of(machine, h)
    if sing.any():
        if hold_c is not None:
            c = np.where(sing, hold_c, c)
        else:
            idx = np.arange(len(c))
            defined = ~sing
            if not defined.any():
                c = np.zeros_like(c)
            else:
                prev = np.maximum.accumulate(np.where(defined, idx, -1))
                nxt = np.minimum.accumulate(np.where(defined, idx, len(c))[::-1])[::-1]
                src = np.where(prev >= 0, prev, nxt)
                c = c[src]
    return c, sing, h


def _tilt_for(machine: Machine, axis: np.ndarray, c_deg: np.ndarray) -> np.ndarray:
    """Tilt (deg) nearest to the axis for a given C: exact wherever C is the axis' own."""
    u = _azimuth(machine, c_deg)
    return np.degrees(np.arctan2(axis[:, 0] * u[:, 0] + axis[:, 1] * u[:, 1], axis[:, 2]))


def _outside(machine: Machine, xyz: np.ndarray, tilt: np.ndarray) -> np.ndarray:
    lo, hi = machine.tilt_limits_deg
    bad = (tilt < lo - 1e-9) | (tilt > hi + 1e-9)
    if machine.travel_mm is not None:
        tr = machine.travel_mm
        bad |= ((xyz < tr[:, 0] - 1e-9) | (xyz > tr[:, 1] + 1e-9)).any(axis=1)
    return bad


def _branches(machine: Machine, tip: np.ndarray, axis: np.ndarray, c0: np.ndarray,
              tool_radius_mm: float):
    """Joint candidates for both branches: list of two (N, 5) arrays, and their limit masks."""
    out, bad = [], []
    for flip in (0.0, 180.0):
        c = _wrap(c0 + flip)
        tilt = _tilt_for(machine, axis, c)
        j = np.empty((len(tip), 5))
        j[:, 3], j[:, 4] = tilt, c
        t_prog = tool_axis(machine, j)
        # Keep the ball centre tip + r·t where the held C leaves the axis slightly off.
        tip_eff = tip + tool_radius_mm * (axis - t_prog) if tool_radius_mm else tip
        j[:, :3] = machine_coords(machine, tip_eff, j)
        out.append(j)
        bad.append(_outside(machine, j[:, :3], tilt))
    return out, bad


def _scan(x: tuple[np.ndarray, ...], op) -> tuple[np.ndarray, ...]:
    """Inclusive prefix scan of an associative ``op`` over tuples of equal-length arrays.

    Pairwise reduction and expansion (O(N) work, log₂N vectorised levels).
    """
    n = len(x[0])
    if n <= 1:
        return tuple(a.copy() for a in x)
    even = tuple(a[0:n - 1:2] for a in x)
    odd = tuple(a[1::2] for a in x)
    s = _scan(op(even, odd), op)  # s[i] = x_0 ⊕ ... ⊕ x_{2i+1}
    out = tuple(np.empty_like(a) for a in x)
    for o, a, si in zip(out, x, s):
        o[0] = a[0]
        o[1::2] = si
    if n > 2:
        rest = op(tuple(si[: (n - 1) // 2] for si in s), tuple(a[2::2] for a in x))
        for o, r in zip(out, rest):
            o[2::2] = r
    return out


def _minplus(a, b):
    """2×2 min-plus product a ⊗ b of component arrays (m00, m01, m10, m11)."""
    a00, a01, a10, a11 = a
    b00, b01, b10, b11 = b
    return (np.minimum(a00 + b00, a01 + b10), np.minimum(a00 + b01, a01 + b11),
            np.minimum(a10 + b00, a11 + b10), np.minimum(a10 + b01, a11 + b11))


def _after(a, b):
    """Composition b ∘ a of maps {0, 1} → {0, 1} stored as (image of 0, image of 1)."""
    a0, a1 = a
    b0, b1 = b
    return np.where(a0 == 1, b1, b0), np.where(a1 == 1, b1, b0)


def _choose_branch(cand: list[np.ndarray], bad: list[np.ndarray],
                   machine: Machine) -> np.ndarray:
    """Viterbi over the two branches, vectorised by parallel prefix scans.

    The cost of a step is the time the rotary axes need to move between neighbours
    (|Δtilt|/v_tilt + |wrapped ΔC|/v_C); a point outside the limits costs a large penalty.
    A min-plus prefix scan of the 2×2 step matrices gives the cost of the best path into each
    state; the back-pointers are then composed by a second scan (from the end), so the chosen
    path is exactly one optimal, consistent path.
    """
    n = len(cand[0])
    u0 = bad[0] * _LIMIT_PENALTY
    u1 = bad[1] * _LIMIT_PENALTY + 1e-9  # ties go to the positive tilt
    if n == 1:
        return np.array([0 if u0[0] <= u1[0] else 1])
    vt, vc = machine.vmax[3], machine.vmax[4]
    T = {}
    for s_ in range(2):
        for t in range(2):
            dt = np.abs(cand[t][1:, 3] - cand[s_][:-1, 3]) * (1.0 / vt)
            dc = np.abs(_wrap(cand[t][1:, 4] - cand[s_][:-1, 4])) * (1.0 / vc)
            T[s_, t] = dt + dc + (u1[1:] if t else u0[1:])
    p00, p01, p10, p11 = _scan((T[0, 0], T[0, 1], T[1, 0], T[1, 1]), _minplus)
    f0 = np.empty(n)
    f1 = np.empty(n)
    f0[0], f1[0] = u0[0], u1[0]
    f0[1:] = np.minimum(u0[0] + p00, u1[0] + p10)
    f1[1:] = np.minimum(u0[0] + p01, u1[0] + p11)
    # Back-pointer of step k: best state at k given the state at k+1.
    g0 = (f1[:-1] + T[1, 0] < f0[:-1] + T[0, 0]).astype(np.int8)
    g1 = (f1[:-1] + T[1, 1] < f0[:-1] + T[0, 1]).astype(np.int8)
    # G_k = g_k ∘ g_{k+1} ∘ ... : a prefix scan over the reversed steps.
    r0, r1 = _scan((g0[::-1].copy(), g1[::-1].copy()), _after)
    last = 0 if f0[-1] <= f1[-1] else 1
    state = np.empty(n, dtype=np.int64)
    state[-1] = last
    state[:-1] = (r1 if last else r0)[::-1]
    return state


def _unwrap_c(c: np.ndarray, start: float | None = None) -> np.ndarray:
    """Continuous C: neighbours differ by at most 180°; values keep their exact fraction."""
    if len(c) == 0:
        return c
    first = c[0] if start is None else start + _wrap(c[0] - start)
    cont = first + np.concatenate([[0.0], np.cumsum(_wrap(np.diff(c)))])
    turns = np.round((cont - c) / 360.0)
    return c + 360.0 * turns


def ik_checked(machine: Machine, tip: FloatArray, axis: FloatArray, *,
               tool_radius_mm: float = 0.0, singular_cone_deg: float | None = None,
               c_start_deg: float | None = None, axis_tol_deg: float | None = None,
               link: IntArray | None = None,
               exact: BoolArray | None = None) -> tuple[FloatArray, BoolArray]:
    """Inverse kinematics of a continuous path, with a reachability mask.

    Chooses per point the tilt branch ((tilt, C) or (−tilt, C + 180°)) minimising the total
    rotary motion along the path while staying inside the tilt (and travel) limits, unwraps C
    so that neighbours never differ by more than 180°, and holds C (previous defined value,
    or the next one at the start of the path) where the axis is within
    ``singular_cone_deg`` of +Z, instead of spinning the table.

    Parameters
    ----------
    machine : Machine
    tip : (N, 3) float
        Tool tip in part coordinates (mm).
    axis : (N, 3) float
        Tool axis in part coordinates (normalised here).
    tool_radius_mm : float
        Ball radius r. Inside the singular cone the programmed axis differs from the requested
        one by at most the cone angle; with r given the tip is shifted by r·(t − t_prog) so the
        ball centre tip + r·t stays exact. 0 keeps the tip exact instead.
    singular_cone_deg : float, optional
        Overrides ``machine.singular_cone_deg``.
    c_start_deg : float, optional
        Start C at the turn nearest this value (e.g. the end of a previous path).
    axis_tol_deg : float, optional
        Let the programmed axis deviate from the requested one by up to this angle to keep C
        from swinging near the singularity (see :func:`_smooth_c`): C is the smoothest path
        (least sum of squared C steps per mm) whose axis stays within the tolerance; where
        the axis is within the tolerance of +Z, C is free and moves linearly between the
        values its neighbours need. Use with ``tool_radius_mm`` so the ball centre stays
        exact. None (default): C exact outside the singular cone, held inside it.
    link : (N,) int, optional
        Link code per point (0 cut, 1 fed link, 2 retract before the point): C is smoothed
        within each run between retracts only. Used with ``axis_tol_deg``.
    exact : (N,) bool, optional
        Points whose axis ``axis_tol_deg`` must not bend (e.g. where the tool leaves or
        reaches the part along its axis, whose line was checked clear).

    Returns
    -------
    joints : (N, 5) float
        X Y Z (mm, machine), tilt, C (deg, continuous).
    reachable : (N,) bool
        False where the point violates the tilt or travel limits on the chosen branch (then on
        both branches).

    Notes
    -----
    Outside the cone ``fk(ik(tip, axis)) == (tip, axis)`` to round-off. The branch choice is
    an exact 2-state dynamic programme, evaluated by log₂N vectorised scan steps.
    """
    tip, axis = _check_inputs(tip, axis)
    n = len(tip)
    if n == 0:
        return np.zeros((0, 5)), np.zeros(0, dtype=bool)
    cone = machine.singular_cone_deg if singular_cone_deg is None else float(singular_cone_deg)
    c0, _, _ = _candidates(machine, axis, cone, None)
    cand, bad = _branches(machine, tip, axis, c0, float(tool_radius_mm))
    state = _choose_branch(cand, bad, machine)
    pick = state[:, None] == 1
    joints = np.where(pick, cand[1], cand[0])
    joints[:, 4] = _unwrap_c(joints[:, 4], c_start_deg)
    reachable = ~np.where(state == 1, bad[1], bad[0])
    if axis_tol_deg is not None and float(axis_tol_deg) > 0 and n > 1:
        lo, hi = machine.tilt_limits_deg
        c_new = _smooth_c(tip, axis, joints[:, 4], float(axis_tol_deg), link,
                          tilt_max_deg=min(abs(lo), abs(hi)), exact=exact)
        j = np.empty_like(joints)
        j[:, 3], j[:, 4] = _tilt_for(machine, axis, c_new), c_new
        t_prog = tool_axis(machine, j)
        tip_eff = tip + float(tool_radius_mm) * (axis - t_prog) if tool_radius_mm else tip
        j[:, :3] = machine_coords(machine, tip_eff, j)
        joints = j
        reachable = ~_outside(machine, j[:, :3], j[:, 3])
    return joints, reachable


def _smooth_c(tip: np.ndarray, axis: np.ndarray, c_des: np.ndarray, tol_deg: float,
              link: np.ndarray | None, tilt_max_deg: float = 180.0,
              exact: np.ndarray | None = None) -> np.ndarray:
    """A smooth C path keeping the axis within ``tol_deg`` of the requested one.

    With C off by ΔC from the axis' own azimuth C* and the best tilt for that C, the
    programmed axis is off by ε with sin ε = |h| |sin ΔC| (|h| the horizontal length of the
    unit axis). So C may move in [C* − w, C* + w], w = asin(sin tol / |h|), and is free where
    |h| <= sin tol. Start from C* on the constrained points, linear in arc length across the
    free runs (no spinning near A = 0); then alternate a moving average over arc length and a
    clip into the intervals, from wide windows to narrow ones: the path tightens toward the
    taut string in the tube, i.e. the table turns as evenly as the tolerance allows. Runs
    between retracts (``link == 2``) are independent. O(N) per pass, a fixed number of passes.

    Beyond 90° from +Z a C off the azimuth raises the tilt (tan(tilt) = |h| cos ΔC / z with
    z < 0), so there the interval is narrowed to keep |tilt| <= ``tilt_max_deg``. Points
    marked ``exact`` keep C = C* (no interval), unless their axis is vertical.
    """
    n = len(c_des)
    hn = np.hypot(axis[:, 0], axis[:, 1])
    sin_tol = math.sin(math.radians(tol_deg))
    free = hn <= sin_tol
    pinned = np.zeros(n, bool) if exact is None else np.asarray(exact, bool).reshape(-1) & (hn > 1e-9)
    free &= ~pinned
    if free.all():
        return np.full(n, c_des[0])
    idx = np.arange(n)
    defined = ~free
    # C* of the constrained points, continuous over them only (free points carry no azimuth).
    prev = np.maximum.accumulate(np.where(defined, idx, -1))
    nxt = np.minimum.accumulate(np.where(defined, idx, n)[::-1])[::-1]
    src = np.where(prev >= 0, prev, nxt)
    cd = c_des[src]
    cd = cd[0] + np.concatenate([[0.0], np.cumsum(_wrap(np.diff(cd)))])
    w = np.degrees(np.arcsin(np.clip(sin_tol / np.maximum(hn, 1e-300), 0.0, 1.0)))
    w[pinned] = 0.0
    below = axis[:, 2] < 0
    if below.any():
        lim = math.radians(tilt_max_deg) - 1e-7
        if lim <= math.pi / 2:
            w_lim = np.zeros(int(below.sum()))
        else:
            ratio = -axis[below, 2] * math.tan(math.pi - lim) / np.maximum(hn[below], 1e-300)
            w_lim = np.degrees(np.arccos(np.clip(ratio, -1.0, 1.0)))
        w[below] = np.minimum(w[below], w_lim)
        free &= ~below
    lo = np.where(free, -np.inf, cd - w * (1 - 1e-9))
    hi = np.where(free, np.inf, cd + w * (1 - 1e-9))
    step = np.zeros(n)
    step[1:] = np.linalg.norm(np.diff(tip, axis=0), axis=1)
    piece = np.zeros(n, np.int64)
    if link is not None:
        piece = np.cumsum(np.asarray(link).reshape(-1) == 2)
        step[1:][piece[1:] != piece[:-1]] = 0.0
    s = np.cumsum(step)
    gap = float(s[-1]) + 1e3
    key = s + piece * gap  # arc length with the pieces far apart: windows never straddle
    c = np.interp(key, key[defined], cd[defined])  # linear across free runs
    c = np.clip(c, lo, hi)
    span = float(np.ptp(s)) if n > 1 else 0.0
    width = min(64.0, max(span, 1.0))
    csum_pad = np.zeros(n + 1)
    while width >= 0.5:
        lo_i = np.searchsorted(key, key - width / 2, side="left")
        hi_i = np.searchsorted(key, key + width / 2, side="right")
        cnt = hi_i - lo_i
        for _ in range(3):
            csum_pad[1:] = np.cumsum(c)
            c = np.clip((csum_pad[hi_i] - csum_pad[lo_i]) / cnt, lo, hi)
        width /= 2.0
    return c


def _taut_side(c, q, px, X, Y, head, tail, vx, vy, m):  # pragma: no cover - see _taut_py
    """Add the gate point ``(px, q)`` to chain ``c`` of :func:`_taut_py`'s funnel.

    Chain 0 holds upper bounds as y, chain 1 lower bounds as -y, so that both are the same
    convex chain seen from their own side. The point prunes its chain's tail; while it lies
    beyond the other chain's first edge from the apex, the string must pass that chain's next
    point, which becomes the apex (a vertex of the string, written to ``vx, vy``). Returns the
    vertex count."""
    o = 1 - c
    sign_o = -1.0 if c == 0 else 1.0     # y of chain o's values
    t = tail[c]
    while t - head[c] >= 2 and ((q - Y[c, t - 2]) * (X[c, t - 1] - X[c, t - 2])
                                <= (Y[c, t - 1] - Y[c, t - 2]) * (px - X[c, t - 2])):
        t -= 1
    h = head[o]
    moved = False
    while tail[o] - h >= 2 and ((-q - Y[o, h]) * (X[o, h + 1] - X[o, h])
                                >= (Y[o, h + 1] - Y[o, h]) * (px - X[o, h])):
        h += 1
        vx[m] = X[o, h]
        vy[m] = sign_o * Y[o, h]
        m += 1
        moved = True
    head[o] = h
    if moved:
        X[c, t] = X[o, h]
        Y[c, t] = -Y[o, h]
        head[c] = t
        t += 1
    X[c, t] = px
    Y[c, t] = q
    tail[c] = t + 1
    return m


def _taut_py(x, lo, hi, vx, vy):  # pragma: no cover - compiled by numba (tested through taut_string)
    """The taut string through the gates ``lo[k] <= y <= hi[k]`` at strictly increasing
    ``x[k]``, from ``(x[0], lo[0])`` to ``(x[-1], lo[-1])`` (the end gates are points).

    A funnel of two chains from the apex (:func:`_taut_side`): the upper bounds the string may
    touch and the lower ones. O(N) amortised. Writes the vertices into ``vx, vy`` and returns
    their count.
    """
    n = x.shape[0]
    cap = 3 * n + 3
    X = np.empty((2, cap))
    Y = np.empty((2, cap))
    head = np.zeros(2, np.int64)
    tail = np.ones(2, np.int64)
    X[0, 0] = X[1, 0] = x[0]
    Y[0, 0] = lo[0]
    Y[1, 0] = -lo[0]
    vx[0] = x[0]
    vy[0] = lo[0]
    m = 1
    for k in range(1, n):
        m = _taut_side_jit(0, hi[k], x[k], X, Y, head, tail, vx, vy, m)
        m = _taut_side_jit(1, -lo[k], x[k], X, Y, head, tail, vx, vy, m)
        if tail[0] + 3 >= cap or tail[1] + 3 >= cap:  # compact the chains (never in practice)
            for c in range(2):
                cnt = tail[c] - head[c]
                X[c, :cnt] = X[c, head[c]:tail[c]].copy()
                Y[c, :cnt] = Y[c, head[c]:tail[c]].copy()
                head[c] = 0
                tail[c] = cnt
    # The end is in both chains; at most one bends between the apex and it.
    c = 0 if tail[0] - head[0] > 2 else 1
    for i in range(head[c] + 1, tail[c]):
        vx[m] = X[c, i]
        vy[m] = Y[c, i] if c == 0 else -Y[c, i]
        m += 1
    return m


_taut_side_jit = _taut_side


def taut_string(s: np.ndarray, piece: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """The shortest path through the tube ``lo <= y <= hi`` over arc length ``s``.

    Each run of equal ``piece`` is one string, from its first gate to its last, held there
    at ``start`` and ``end`` (the values at those points, clipped into their gates); points
    with an infinite bound are no gates (the string passes them straight, and keeps its end
    values before the first gate and after the last). Among all paths through the tube the
    taut string minimises every sum of a convex function of the slope, e.g. eq 2.8's
    Σ l_k max(1/F0, |dC/ds|/v_C): it is the least rotary time any path through the tube
    can take, and it keeps the least steepest slope. Returns y at every point.
    """
    from ofdpath import _jit

    s = np.asarray(s, np.float64)
    n = len(s)
    y = np.zeros(n)
    if n == 0:
        return y
    piece = np.asarray(piece)
    bounds = np.flatnonzero(np.concatenate([[True], piece[1:] != piece[:-1], [True]]))
    kern = _jit.compiled(globals(), ("_taut_py",), helpers={"_taut_side_jit": "_taut_side"}) \
        if n >= _jit.NUMBA_MIN else None
    run = kern[0] if kern else _taut_py
    for a, b in zip(bounds[:-1], bounds[1:]):
        gate = np.isfinite(lo[a:b]) & np.isfinite(hi[a:b])
        if not gate.any():
            y[a:b] = start[a]
            continue
        idx = a + np.flatnonzero(gate)
        g_lo = np.minimum(lo[idx], hi[idx]).astype(np.float64)
        g_hi = np.maximum(lo[idx], hi[idx]).astype(np.float64)
        g_lo[0] = g_hi[0] = np.clip(start[idx[0]], g_lo[0], g_hi[0])
        g_lo[-1] = g_hi[-1] = np.clip(end[idx[-1]], g_lo[-1], g_hi[-1])
        if len(idx) == 1:
            y[a:b] = g_lo[0]
            continue
        # Strictly increasing x (a point the contact does not leave is a hair further on).
        x = s[idx] + 1e-9 * np.arange(len(idx))
        vx = np.empty(3 * len(idx) + 3)
        vy = np.empty_like(vx)
        m = run(x, g_lo, g_hi, vx, vy)
        xs = s[a:b] + 1e-9 * np.interp(np.arange(a, b), idx, np.arange(len(idx)))
        y[a:b] = np.interp(xs, vx[:m], vy[:m])
    return y


def ik(machine: Machine, tip: FloatArray, axis: FloatArray, *, tool_radius_mm: float = 0.0,
       singular_cone_deg: float | None = None, c_start_deg: float | None = None,
       axis_tol_deg: float | None = None, link: IntArray | None = None,
       exact: BoolArray | None = None) -> FloatArray:
    """Inverse kinematics of a continuous path; see :func:`ik_checked`.

    Returns
    -------
    joints : (N, 5) float

    Raises
    ------
    MachineError
        If some orientation is outside the tilt limits (or a tip outside the travel) on both
        branches; the message names the first point.
    """
    joints, ok = ik_checked(machine, tip, axis, tool_radius_mm=tool_radius_mm,
                            singular_cone_deg=singular_cone_deg, c_start_deg=c_start_deg,
                            axis_tol_deg=axis_tol_deg, link=link, exact=exact)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        lo, hi = machine.tilt_limits_deg
        raise MachineError(
            f"machine {machine.name!r}: {int((~ok).sum())} of {len(ok)} points unreachable, first "
            f"at index {i} ({machine.tilt_name}={joints[i, 3]:.3f} deg, limits [{lo:g}, {hi:g}]; "
            f"tip {np.round(joints[i, :3], 3).tolist()} mm)")
    return joints


def ik_pointwise(machine: Machine, tip: FloatArray, axis: FloatArray, *,
                 ref: FloatArray | None = None, tool_radius_mm: float = 0.0,
                 singular_cone_deg: float | None = None) -> FloatArray:
    """Inverse kinematics of independent points.

    Each point takes the branch nearest the reference joints (rotary time
    |Δtilt|/v_tilt + |ΔC|/v_C, limits first) and the turn of C nearest the reference C;
    inside the singular cone C is the reference C. Without ``ref`` the reference is
    tilt = C = 0 (positive tilt preferred, C in [-180, 180)).

    Parameters
    ----------
    tip, axis : (m, 3) float
        Part coordinates.
    ref : (m, 5) float, optional

    Returns
    -------
    joints : (m, 5) float
    """
    tip, axis = _check_inputs(tip, axis)
    m = len(tip)
    if ref is None:
        ref_arr = np.zeros((m, 5))
    else:
        ref_arr = np.asarray(ref, dtype=np.float64).reshape(-1, 5)
        if len(ref_arr) != m:
            raise ValueError(f"ref must be ({m}, 5), got {np.shape(ref)}")
    cone = machine.singular_cone_deg if singular_cone_deg is None else float(singular_cone_deg)
    c0, _, _ = _candidates(machine, axis, cone, _wrap(ref_arr[:, 4]))
    cand, bad = _branches(machine, tip, axis, c0, float(tool_radius_mm))
    vt, vc = machine.vmax[3], machine.vmax[4]
    cost = [np.abs(j[:, 3] - ref_arr[:, 3]) / vt + np.abs(_wrap(j[:, 4] - ref_arr[:, 4])) / vc
            + b * _LIMIT_PENALTY for j, b in zip(cand, bad)]
    pick = (cost[1] < cost[0] - 1e-12)[:, None]
    joints = np.where(pick, cand[1], cand[0])
    joints[:, 4] = ref_arr[:, 4] + _wrap(joints[:, 4] - ref_arr[:, 4])
    return joints


# --------------------------------------------------------------------------- kinematic error

@dataclass(frozen=True, eq=False)
class Refined:
    """A path with points inserted against the kinematic (nonlinearity) error.

    Attributes
    ----------
    joints : (M, 5) float
        The refined joints; M >= N.
    index : (M,) int64
        For each point, the original point i at the end of the segment it lies on
        (``i - 1 -> i``); for an original point, its own index.
    frac : (M,) float
        Position along that segment, in (0, 1]; exactly 1 for the original points.
    max_dev_mm : float
        Largest ball-centre deviation from the chords left after refinement (sampled).
    rounds : int
        Refinement rounds run.
    """

    joints: FloatArray
    index: IntArray
    frac: FloatArray
    max_dev_mm: float
    rounds: int

    @property
    def inserted(self) -> BoolArray:
        """(M,) bool, True for the inserted points."""
        return self.frac < 1.0

    @property
    def n_inserted(self) -> int:
        return int(np.count_nonzero(self.frac < 1.0))

    def take(self, values: FloatArray, *, unit: bool = False) -> FloatArray:
        """Per-point values (N, ...) carried to the refined path: linear along each segment.

        ``unit=True`` renormalises rows (normals, axes).
        """
        v = np.asarray(values)
        out = v[self.index].astype(np.float64, copy=True)
        ins = np.flatnonzero(self.frac < 1.0)
        if len(ins):
            f = self.frac[ins].reshape((-1,) + (1,) * (v.ndim - 1))
            out[ins] = v[self.index[ins] - 1] * (1.0 - f) + v[self.index[ins]] * f
        if unit:
            out /= np.linalg.norm(out, axis=-1, keepdims=True)
        return out

    def take_int(self, values: IntArray) -> IntArray:
        """Integer labels (track ids) carried to the refined path: those of the segment end."""
        return np.asarray(values)[self.index]

    def take_link(self, link: IntArray) -> np.ndarray:
        """Link codes on the refined path: the original code at original points, 0 (cut) at
        the inserted ones (they continue the move they split)."""
        out = np.asarray(link)[self.index].copy()
        out[self.frac < 1.0] = 0
        return out


def _segment_deviation(machine: Machine, joints: np.ndarray, target: np.ndarray,
                       seg: np.ndarray, radius: float, samples: int) -> np.ndarray:
    """Max distance (mm) of the joint-linear ball centre of segments seg -> seg+1 from the
    chord between their target centres, at ``samples - 1`` interior sub-samples."""
    if len(seg) == 0:
        return np.zeros(0)
    s = np.arange(1, samples) / samples
    j0, j1 = joints[seg], joints[seg + 1]
    J = (j0[:, None, :] + s[None, :, None] * (j1 - j0)[:, None, :]).reshape(-1, 5)
    tip, ax = fk(machine, J)
    c = (tip + radius * ax).reshape(len(seg), samples - 1, 3)
    a, b = target[seg], target[seg + 1]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    t = np.clip(np.einsum("kij,kj->ki", c - a[:, None], ab) / L2[:, None], 0.0, 1.0)
    near = a[:, None] + t[..., None] * ab[:, None]
    return np.linalg.norm(c - near, axis=2).max(axis=1)


def refine_path(machine: Machine, joints: FloatArray, link: IntArray, *, tool_radius_mm: float,
                centres: FloatArray | None = None, tol_mm: float = 0.005, samples: int = 16,
                max_rounds: int = 6, max_split: int = 64) -> Refined:
    """Insert points where joint-linear motion would move the ball centre off the path.

    The controller interpolates every joint linearly between two program points; seen from
    the rotating part, the ball centre then follows a curve, not the chord between the
    intended centres. Each round measures, for every fed segment at once (link of its end
    != 2), the largest distance of the ball centre from the chord at ``samples - 1`` interior
    sub-samples, and splits each segment over ``tol_mm`` into n equal parts
    (n ≈ sqrt(dev / tol), the error being quadratic in the step). An inserted point has
    rotary joints linear between its neighbours and X Y Z chosen so its ball centre is
    exactly on the chord; rounds repeat until every segment is within tolerance.

    Parameters
    ----------
    machine : Machine
    joints : (N, 5) float
        Joints of the path (from :func:`ik`, ball centres exact).
    link : (N,) int
        0 cut, 1 fed link, 2 retract before the point (that move is not refined).
    tool_radius_mm : float
        Ball radius r (centre = tip + r·axis).
    centres : (N, 3) float, optional
        Intended ball centres (part coordinates, mm); default: those of ``joints``.
    tol_mm : float
        Largest allowed deviation of the ball centre from the chord (default 0.005 mm).
    samples : int
        Sub-samples per segment in each round.
    max_rounds, max_split : int
        Rounds of refinement and the most parts a segment is split into per round.

    Returns
    -------
    Refined
        Joints and the map from the refined points to the original ones; carry cc, normal,
        axis, track and link with ``take`` / ``take_int`` / ``take_link``.
    """
    J = np.asarray(joints, dtype=np.float64).reshape(-1, 5)
    lk = np.asarray(link).reshape(-1)
    n = len(J)
    if lk.shape != (n,):
        raise ValueError(f"link must be ({n},), got {lk.shape}")
    if not (np.isfinite(tol_mm) and tol_mm > 0):
        raise ValueError(f"tol_mm must be positive, got {tol_mm!r}")
    r = float(tool_radius_mm)
    if centres is None:
        tip, ax = fk(machine, J)
        C = tip + r * ax
    else:
        C = np.asarray(centres, dtype=np.float64).reshape(-1, 3).copy()
        if len(C) != n:
            raise ValueError(f"centres must be ({n}, 3), got {np.shape(centres)}")
    u = np.arange(n, dtype=np.float64)  # position: original index, fractions in between
    fed = np.zeros(n, bool)
    fed[1:] = lk[1:] != 2  # segment k-1 -> k is fed (joint-linear)
    aim = 0.8 * tol_mm  # measure against a margin: the sampled maximum may miss the peak
    rounds = 0
    dev = np.zeros(0)
    for rounds in range(1, max_rounds + 1):
        seg = np.flatnonzero(fed[1:])
        dev = _segment_deviation(machine, J, C, seg, r, samples)
        over = dev > aim
        if not over.any():
            break
        s_over = seg[over]
        parts = np.clip(np.ceil(np.sqrt(dev[over] / aim) * 1.05), 2, max_split).astype(np.int64)
        k = np.repeat(s_over, parts - 1)
        # Fractions j / p for j = 1 .. p-1 of every split segment (vectorised ragged range).
        starts = np.cumsum(parts - 1) - (parts - 1)
        jj = np.arange(len(k)) - np.repeat(starts, parts - 1) + 1
        f = jj / np.repeat(parts, parts - 1)
        Jn = J[k] + f[:, None] * (J[k + 1] - J[k])
        Cn = C[k] + f[:, None] * (C[k + 1] - C[k])
        tn = tool_axis(machine, Jn)
        Jn[:, :3] = machine_coords(machine, Cn - r * tn, Jn)
        un = u[k] + f * (u[k + 1] - u[k])
        order = np.argsort(np.concatenate([u, un]), kind="stable")
        J = np.concatenate([J, Jn])[order]
        C = np.concatenate([C, Cn])[order]
        u = np.concatenate([u, un])[order]
        fed = np.concatenate([fed, np.ones(len(un), bool)])[order]
    else:
        seg = np.flatnonzero(fed[1:])
        dev = _segment_deviation(machine, J, C, seg, r, samples)
    index = np.ceil(u - 1e-12).astype(np.int64)
    frac = np.where(np.abs(u - np.round(u)) < 1e-12, 1.0, u - (index - 1))
    index = np.where(frac == 1.0, np.round(u).astype(np.int64), index)
    return Refined(joints=J, index=index, frac=frac,
                   max_dev_mm=float(dev.max()) if len(dev) else 0.0, rounds=rounds)
