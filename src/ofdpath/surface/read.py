"""Reading surface files into arrays, and writing the planned surface back (intake stage).

:func:`read_file` turns a file (binary/ASCII STL read here, OBJ, PLY and OFF through trimesh's
parsers) into raw ``V, F`` arrays and the format name; every defect that makes a file
unreadable is a ``MeshError`` of one line naming the file. Nothing is repaired here: welding,
cleaning and orienting are :mod:`ofdpath.surface.intake`'s. :func:`write_stl` writes a mesh
as binary STL.
"""

from __future__ import annotations

import hashlib
import io
import logging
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
        if data[:2] in (b"\xff\xfe", b"\xfe\xff") and b"s\x00o\x00l\x00i\x00d" in data[:64].lower():
            raise MeshError(f"{name}: not an ASCII text STL file (UTF-16 or UTF-32 text); save "
                            "it as ASCII or binary STL")
        binary = _read_stl_binary(data, name)
        if binary is not None:
            return binary[0], binary[1], "stl-binary"
        if b"endsolid" not in data[-4096:].lower():
            raise MeshError(f"{name}: truncated ASCII STL (no 'endsolid' at the end)")
        fmt = "stl-ascii"
    else:
        fmt = ext[1:]
    if fmt in ("stl-ascii", "obj", "off"):
        data = _text(data, name, fmt)
    _check_counts(data, ext[1:], name)
    V, F = _read_trimesh(data, ext[1:], name)
    return V, F, fmt


def file_sha256(p: str | os.PathLike) -> str | None:
    """The SHA-256 of a file's bytes (hex); None when it cannot be read."""
    h = hashlib.sha256()
    try:
        with open(p, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    except OSError:
        return None
    return h.hexdigest()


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
        with np.errstate(invalid="ignore"):     # a signalling NaN: intake refuses it by name
            V = rec["v"].reshape(-1, 3).astype(np.float64)
        return V, np.arange(3 * n, dtype=np.int64).reshape(-1, 3)
    if data.lstrip()[:5].lower() == b"solid" and b"facet" in data[:4096].lower():
        return None
    if n >= 0 and len(data) < 84 + 50 * n:
        raise MeshError(f"{name}: truncated binary STL ({n} triangles need {84 + 50 * n} bytes, "
                        f"file has {len(data)})")
    raise MeshError(f"{name}: not a valid STL file (neither ASCII nor binary)")


def _text(data: bytes, name: str, fmt: str) -> bytes:
    """The bytes of a text mesh file as UTF-8.

    The encoding rule: OBJ, OFF and ASCII STL files are ASCII text; their numbers and keywords
    always are. Other bytes may only be in comments and names: they are read as UTF-8 when
    they are valid UTF-8, else as Latin-1 (every byte one character), and never change a
    number. A file with NUL bytes (UTF-16 or UTF-32, or binary data) is refused.
    """
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    if b"\x00" in data:
        bom = data[:2] in (b"\xff\xfe", b"\xfe\xff")
        raise MeshError(f"{name}: not an ASCII text {fmt.upper().replace('-ASCII', '')} file "
                        f"({'UTF-16 or UTF-32 text' if bom else 'NUL bytes'}); save it as "
                        "ASCII or UTF-8")
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        data = data.decode("latin-1").encode("utf-8")
    return data


def _first_number_lines(data: bytes, n: int) -> list[bytes]:
    """The first ``n`` lines of ``data`` that are neither empty nor ``#`` comments."""
    out: list[bytes] = []
    for line in data.splitlines():
        t = line.split(b"#", 1)[0].strip()
        if t:
            out.append(t)
            if len(out) >= n:
                break
    return out


def _check_counts(data: bytes, ftype: str, name: str) -> None:
    """Refuse an OFF or ASCII PLY file that holds fewer elements than its header promises (a
    truncated file would otherwise be planned as if it were whole)."""
    if ftype == "off":
        head = _first_number_lines(data, 2)
        if not head or not head[0].split()[0].upper().endswith(b"OFF"):
            return                        # no OFF keyword: the parser says what is wrong
        if b"BINARY" in head[0].upper():
            return
        words = head[0].split()[1:] or (head[1].split() if len(head) > 1 else [])
        skip = 1 if head[0].split()[1:] else 2
        try:
            nv, nf = int(words[0]), int(words[1])
        except (IndexError, ValueError):
            raise MeshError(f"{name}: OFF header has no vertex and face counts") from None
        if nv < 0 or nf < 0:
            raise MeshError(f"{name}: OFF header counts {nv} {nf} are negative")
        lines = sum(1 for line in data.splitlines() if line.split(b"#", 1)[0].strip())
        have = lines - skip
        if have < nv + nf:
            raise MeshError(f"{name}: truncated OFF file (the header promises {nv} vertices and "
                            f"{nf} faces, {nv + nf} lines; the file holds {max(have, 0)})")
    elif ftype == "ply":
        end = data.find(b"end_header")
        if end < 0 or not data.startswith(b"ply"):
            return
        header = data[:end].decode("ascii", errors="replace").splitlines()
        if not any(h.split()[:2] == ["format", "ascii"] for h in header if h.split()):
            return                        # binary: trimesh checks the length
        counts = {}
        for h in header:
            w = h.split()
            if len(w) >= 3 and w[0] == "element":
                try:
                    counts[w[1]] = int(w[2])
                except ValueError:
                    raise MeshError(f"{name}: PLY header: bad element count {w[2]!r}") from None
        body = data[end:].split(b"\n", 1)[1] if b"\n" in data[end:] else b""
        have = sum(1 for line in body.splitlines() if line.strip())
        want = sum(counts.values())
        if have < want:
            shown = ", ".join(f"{v} {k}" for k, v in counts.items())
            raise MeshError(f"{name}: truncated PLY file (the header promises {shown}: {want} "
                            f"lines; the file holds {have})")


def _read_trimesh(data: bytes, ftype: str, name: str) -> tuple[FloatArray, IntArray]:
    # trimesh costs 2.1 s of import (python -X importtime, after numpy and scipy) and only
    # OBJ, PLY and OFF files need it.
    import trimesh

    # Its parsers log tracebacks of what they recover from (to stderr, through logging's
    # last-resort handler): nothing below CRITICAL while they run.
    was = logging.root.manager.disable
    logging.disable(logging.ERROR)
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
    finally:
        logging.disable(was)
    if len(V) == 0 or F.size == 0:
        raise MeshError(f"{name}: no faces found (an empty or invalid {ftype.upper()} file)")
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"{name}: vertices do not have 3 coordinates after parsing (shape "
                        f"{V.shape}); a damaged {ftype.upper()} file")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"{name}: faces are not triangles after parsing (shape {F.shape})")
    return V, F.astype(np.int64)

