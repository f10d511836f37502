"""Reading surface files into arrays, and writing the planned surface back (intake stage).

:func:`read_file` turns a file (binary/ASCII STL read here, OBJ, PLY and OFF through trimesh's
parsers) into raw ``V, F`` arrays and the format name; every defect that makes a file
unreadable is a ``MeshError`` of one line naming the file. Nothing is repaired here: welding,
cleaning and orienting are :mod:`ofdpath.surface.intake`'s. :func:`write_stl` writes a mesh
as binary STL.
"""

from __future__ import annotations

import io
import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ofdpath._types import FloatArray, IntArray
from ofdpath.errors import MeshError

if TYPE_CHECKING:  # annotation only: intake imports this module
    from ofdpath.surface.intake import Mesh

FORMATS = (".stl", ".obj", ".ply", ".off")

_STL_DTYPE = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def read_file(p: Path, name: str) -> tuple[FloatArray, IntArray, str]:
    """Raw arrays of a surface file, as the file holds them.

    Parameters
    ----------
    p : Path
        The file; the format follows the extension (one of ``FORMATS``).
    name : str
        Name used in messages.

    Returns
    -------
    V : (n, 3) float64, file units
    F : (m, 3) int64
    fmt : str, ``"stl-binary"``, ``"stl-ascii"``, ``"obj"``, ``"ply"`` or ``"off"``

    Raises
    ------
    MeshError
        Missing, unreadable, empty, truncated, unknown or unparsable file.
    """
    ext = p.suffix.lower()
    if not p.exists():
        raise MeshError(f"{name}: file not found")
    if not p.is_file():
        raise MeshError(f"{name}: not a regular file")
    if ext not in FORMATS:
        raise MeshError(f"{name}: unknown mesh format {ext or '(no extension)'!r}; "
                        f"expected one of {', '.join(FORMATS)}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise MeshError(f"{name}: cannot read file ({exc.strerror or exc})") from None
    if not data.strip():
        raise MeshError(f"{name}: empty file")
    if ext == ".stl":
        binary = _read_stl_binary(data, name)
        if binary is not None:
            return binary[0], binary[1], "stl-binary"
        if b"endsolid" not in data[-4096:].lower():
            raise MeshError(f"{name}: truncated ASCII STL (no 'endsolid' at the end)")
        fmt = "stl-ascii"
    else:
        fmt = ext[1:]
    V, F = _read_trimesh(data, ext[1:], name)
    return V, F, fmt


def write_stl(mesh: Mesh, path: str | os.PathLike) -> None:
    """Write ``mesh`` as binary STL (float32, face normals toward the tool), exactly as planned."""
    tri = mesh.V[mesh.F]
    rec = np.zeros(len(mesh.F), dtype=_STL_DTYPE)
    rec["normal"] = mesh.face_normals
    rec["v"] = tri
    header = b"ofdpath surface (part coordinates, mm, normals toward the tool)".ljust(80, b" ")
    with open(path, "wb") as fh:
        fh.write(header)
        fh.write(np.uint32(len(rec)).tobytes())
        fh.write(rec.tobytes())


def _read_stl_binary(data: bytes, name: str) -> tuple[FloatArray, IntArray] | None:
    """Parse a binary STL; ``None`` if the bytes are an ASCII STL instead."""
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if n >= 0 and len(data) == 84 + 50 * n:
        rec = np.frombuffer(data, dtype=_STL_DTYPE, count=n, offset=84)
        V = rec["v"].reshape(-1, 3).astype(np.float64)
        return V, np.arange(3 * n, dtype=np.int64).reshape(-1, 3)
    if data.lstrip()[:5].lower() == b"solid" and b"facet" in data[:4096].lower():
        return None
    if n >= 0 and len(data) < 84 + 50 * n:
        raise MeshError(f"{name}: truncated binary STL ({n} triangles need {84 + 50 * n} bytes, "
                        f"file has {len(data)})")
    raise MeshError(f"{name}: not a valid STL file (neither ASCII nor binary)")


def _read_trimesh(data: bytes, ftype: str, name: str) -> tuple[FloatArray, IntArray]:
    # trimesh costs 2.1 s of import (python -X importtime, after numpy and scipy) and only
    # OBJ, PLY and OFF files need it.
    import trimesh

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = trimesh.load(io.BytesIO(data), file_type=ftype, process=False, force="mesh")
        V = np.asarray(m.vertices, dtype=np.float64)
        F = np.asarray(m.faces)
    except MeshError:
        raise
    except Exception as exc:  # parsers raise anything on garbage; the user only needs one line
        msg = str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__
        raise MeshError(f"{name}: cannot parse {ftype.upper()} file ({msg})") from None
    if len(V) == 0 or F.size == 0:
        raise MeshError(f"{name}: no faces found (an empty or invalid {ftype.upper()} file)")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"{name}: faces are not triangles after parsing (shape {F.shape})")
    return V, F.astype(np.int64)

