"""Orientation-field files (SPEC §3): ``.npz`` with ``vx``, ``vy`` and an optional ``mask``.

Layout: arrays of shape ``(H, W)``; row index = y, column index = x, both increasing.
The field is an orientation, not a direction: ``(vx, vy)`` and ``(-vx, -vy)`` are the same.
``mask`` (bool, True inside) marks the cells that belong to the parameter domain; when it is
absent every cell is inside.

:func:`save_field` writes atomically (temporary name in the same directory, then rename), so a
failed run never leaves a half-written file. :func:`load_field` validates everything a user can
get wrong and raises :class:`~ofdpath.errors.FieldError` with one line naming the file.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ofdpath._types import BoolArray, FloatArray
from ofdpath.config import MAX_FIELD_SIZE
from ofdpath.errors import FieldError

__all__ = ["save_field", "load_field", "check_field"]

_RESERVED = ("vx", "vy", "mask")

#: The largest field a file may hold: what ``--field-size`` (and ``field --size``) may produce
#: at most, :data:`ofdpath.config.MAX_FIELD_SIZE` cells on the long side, 8 bytes a cell (one
#: limit for writing and reading). :func:`load_field` reads the ``.npy`` headers and refuses a
#: larger array before loading it, so a tiny file cannot claim gigabytes.
MAX_FIELD_SIDE = MAX_FIELD_SIZE
MAX_FIELD_BYTES = MAX_FIELD_SIDE * MAX_FIELD_SIDE * 8


def check_field(vx: ArrayLike, vy: ArrayLike, mask: ArrayLike | None = None, *,
                name: str = "field") -> tuple[FloatArray, FloatArray, BoolArray]:
    """Validate an orientation field given as arrays and return it as float64 / bool.

    Parameters
    ----------
    vx, vy : (H, W) array_like of float
        Field components (any length; only the orientation matters).
    mask : (H, W) array_like of bool, optional
        True inside the domain; all True when omitted. Integer 0/1 masks are accepted.
    name : str
        What to call the input in error messages (usually the file name).

    Returns
    -------
    vx, vy : (H, W) float64
    mask : (H, W) bool

    Raises
    ------
    FieldError
        Non-2D or mismatched arrays, a side over :data:`MAX_FIELD_SIDE` cells, non-finite
        values, an empty mask, or a field that is zero everywhere inside the mask.
    """
    vx = np.asarray(vx)
    vy = np.asarray(vy)
    for key, a in (("vx", vx), ("vy", vy)):
        if a.ndim != 2:
            raise FieldError(f"{name}: '{key}' must be a 2-D (H, W) array, got shape {a.shape}")
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise FieldError(f"{name}: '{key}' must be numeric, got dtype {a.dtype}")
    if vx.shape != vy.shape:
        raise FieldError(f"{name}: 'vx' {vx.shape} and 'vy' {vy.shape} have different shapes")
    if min(vx.shape) < 2:
        raise FieldError(f"{name}: field of shape {vx.shape} is too small (need at least 2x2)")
    if max(vx.shape) > MAX_FIELD_SIDE:
        raise FieldError(f"{name}: field of shape {vx.shape} is larger than {MAX_FIELD_SIDE} "
                         f"cells on a side (the largest --field-size)")
    vx = vx.astype(np.float64)
    vy = vy.astype(np.float64)
    if mask is None:
        m = np.ones(vx.shape, dtype=bool)
    else:
        m = np.asarray(mask)
        if m.shape != vx.shape:
            raise FieldError(f"{name}: 'mask' {m.shape} does not match the field shape {vx.shape}")
        if m.dtype != np.bool_:
            if not np.issubdtype(m.dtype, np.number) or not np.all(np.isin(m, (0, 1))):
                raise FieldError(f"{name}: 'mask' must be boolean (or 0/1), got dtype {m.dtype}")
            m = m.astype(bool)
    if not m.any():
        raise FieldError(f"{name}: 'mask' is empty (no cell inside the domain)")
    bad = ~(np.isfinite(vx) & np.isfinite(vy)) & m
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise FieldError(f"{name}: {int(bad.sum())} non-finite vector(s) inside the mask, "
                         f"first at row {r}, column {c}")
    # Outside the mask values do not matter; make them harmless.
    vx = np.where(m, vx, 0.0)
    vy = np.where(m, vy, 0.0)
    if not np.any((vx != 0.0) | (vy != 0.0)):
        raise FieldError(f"{name}: the field is zero everywhere inside the mask")
    return vx, vy, m


def save_field(path: str | os.PathLike, vx: ArrayLike, vy: ArrayLike,
               mask: ArrayLike | None = None, **extra_arrays: ArrayLike) -> Path:
    """Write an orientation field as a SPEC §3 ``.npz``, atomically.

    Parameters
    ----------
    path : str or PathLike
        Target file; written exactly at this name (no ``.npz`` is appended).
    vx, vy : (H, W) array_like of float
        Field components; row = y, column = x.
    mask : (H, W) array_like of bool, optional
        True inside the domain. Stored only when given.
    **extra_arrays : array_like
        Further arrays stored alongside (e.g. ``weight``, ``extent``); the names ``vx``, ``vy``
        and ``mask`` are reserved.

    Returns
    -------
    Path
        The written path.

    Raises
    ------
    FieldError
        If the arrays do not form a valid field (see :func:`check_field`) or a reserved name is
        used in ``extra_arrays``.
    """
    path = Path(path)
    for key in extra_arrays:
        if key in _RESERVED:
            raise FieldError(f"{path}: extra array name '{key}' is reserved")
    vx, vy, m = check_field(vx, vy, mask, name=str(path))
    arrays = {"vx": vx, "vy": vy}
    if mask is not None:
        arrays["mask"] = m
    arrays.update({k: np.asarray(v) for k, v in extra_arrays.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def load_field(path: str | os.PathLike) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Read and validate a SPEC §3 field file.

    Parameters
    ----------
    path : str or PathLike
        An ``.npz`` file with arrays ``vx``, ``vy`` and optionally ``mask``.

    Returns
    -------
    vx, vy : (H, W) float64
        Components; zero outside the mask.
    mask : (H, W) bool
        True inside the domain (all True when the file has no mask).

    Raises
    ------
    FieldError
        Missing or unreadable file, not an npz archive, no ``vx``/``vy``, or any defect listed in
        :func:`check_field`. The message is one line naming the file.
    """
    path = Path(path)
    name = str(path)
    if not path.exists():
        raise FieldError(f"{name}: no such file")
    if not path.is_file():
        raise FieldError(f"{name}: not a regular file")
    if not zipfile.is_zipfile(path):
        raise FieldError(f"{name}: not an .npz archive")
    try:
        _check_sizes(path, name)
        with np.load(path, allow_pickle=False) as data:
            keys = set(data.files)
            missing = [k for k in ("vx", "vy") if k not in keys]
            if missing:
                have = ", ".join(sorted(keys)) or "nothing"
                raise FieldError(f"{name}: no array {' or '.join(repr(k) for k in missing)} "
                                 f"(the file has {have})")
            vx = data["vx"]
            vy = data["vy"]
            mask = data["mask"] if "mask" in keys else None
    except FieldError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise FieldError(f"{name}: unreadable .npz ({msg})") from None
    return check_field(vx, vy, mask, name=name)


def _check_sizes(path: Path, name: str) -> None:
    """Refuse members ``vx``, ``vy``, ``mask`` larger than :data:`MAX_FIELD_BYTES` (or a
    side longer than :data:`MAX_FIELD_SIDE`) from the zip directory and the ``.npy`` headers,
    before any array is allocated."""
    fmt = np.lib.format
    limit = (f"{MAX_FIELD_SIDE} x {MAX_FIELD_SIDE} cells of 8 bytes (the largest --field-size, "
             f"{MAX_FIELD_SIDE})")
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            key = info.filename.removesuffix(".npy")
            if key not in _RESERVED:
                continue
            if info.file_size > MAX_FIELD_BYTES + 65536:
                raise FieldError(f"{name}: '{key}' holds {info.file_size} bytes, more than a "
                                 f"field of {limit}")
            with zf.open(info) as fh:
                if fh.read(6) != fmt.MAGIC_PREFIX:
                    continue    # not an array: np.load reads it as bytes, check_field refuses
                fh.seek(0)
                version = fmt.read_magic(fh)
                if version == (1, 0):
                    shape, _, dtype = fmt.read_array_header_1_0(fh)
                elif version in ((2, 0), (3, 0)):
                    # 3.0 differs from 2.0 only in the header's text encoding (UTF-8 for
                    # field names of a structured dtype); the shape reads the same.
                    shape, _, dtype = fmt.read_array_header_2_0(fh)
                else:
                    raise FieldError(f"{name}: '{key}' has .npy format version "
                                     f"{version[0]}.{version[1]}, not 1.0, 2.0 or 3.0")
            cells = 1
            for n in shape:
                cells *= int(n)
            nbytes = cells * max(1, dtype.itemsize)
            if (len(shape) == 2 and max(shape) > MAX_FIELD_SIDE) or nbytes > MAX_FIELD_BYTES:
                raise FieldError(f"{name}: '{key}' is a {' x '.join(map(str, shape))} array of "
                                 f"{dtype}, larger than a field of {limit}")
