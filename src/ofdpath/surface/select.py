"""Face selection: the faces of a part that are to be finished.

A part (the whole mesh, closed or open, as :func:`ofdpath.surface.intake.load_mesh` gives it
with ``closed=True``) is finished only where a selection says so; the rest of it stays an
obstacle in every collision and gouge check. A selection is made from

- a list of face indices of the file (``--faces FILE``: one per line, or a JSON list),
- an OBJ group or object (``--group NAME``: the faces after ``g NAME`` / ``o NAME``),
- a face property of a PLY file (``--face-property NAME=VALUE``),
- a containment polygon in the part's XY (``--boundary FILE.json``: the faces whose centroid
  lies inside it, part coordinates after placement on the table, mm),

less the faces the user declares as held by the fixture (``--exclude-faces FILE``,
``--fixture-z MM``: faces lying wholly below MM above the part's bottom).

File face indices are mapped to the part's faces by their centroids (the intake welds, drops
degenerate and duplicate faces and reorders nothing else, so a kept face keeps its centroid up
to the intake's scale, rotation and translation).

:func:`submesh` turns a set of part faces into the design surface the planner flattens: the
part's winding kept (the faces look toward the tool, or outward for a closed part).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ofdpath._types import FloatArray, IntArray
from ofdpath.errors import ConfigError, MeshError
from ofdpath.surface.intake import Mesh, from_arrays

__all__ = ["Selection", "read_face_list", "read_polygon", "faces_in_polygon", "file_faces",
           "obj_group_faces", "ply_property_faces", "fixture_faces", "select_faces", "submesh",
           "translate", "transform"]


@dataclass(frozen=True, eq=False)
class Selection:
    """Faces of a part to finish.

    Attributes
    ----------
    faces : (k,) int64, sorted indices into ``part.F``.
    excluded : (e,) int64, the part's faces declared as fixture (never finished, not counted
        as unreachable).
    how : what made the selection, for plan.json and messages.
    """

    faces: IntArray
    excluded: IntArray
    how: str


# --------------------------------------------------------------------------- reading


def read_face_list(path: str, option: str = "--faces") -> IntArray:
    """Face indices from a file: one integer per line (blank lines and ``#`` comments
    skipped) or a JSON list of integers."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{option} {path}: cannot read ({exc.__class__.__name__})") from None
    body = text.strip()
    if body.startswith("["):
        try:
            vals = json.loads(body)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{option} {path}: not a JSON list of integers ({exc.msg} at line "
                              f"{exc.lineno})") from None
        if not isinstance(vals, list) or not all(isinstance(v, int) and not isinstance(v, bool)
                                                 for v in vals):
            raise ConfigError(f"{option} {path}: expected a JSON list of integers")
    else:
        vals = []
        for n, line in enumerate(text.splitlines(), 1):
            s = line.split("#", 1)[0].strip()
            if not s:
                continue
            if not re.fullmatch(r"[+-]?\d+", s):
                raise ConfigError(f"{option} {path}: line {n}: expected a face index, got {s[:40]!r}")
            vals.append(int(s))
    if not vals:
        raise ConfigError(f"{option} {path}: no face index in the file")
    return np.asarray(vals, dtype=np.int64)


def read_polygon(path: str, option: str = "--boundary") -> FloatArray:
    """A containment polygon from JSON: ``[[x, y], ...]`` or ``{"polygon": [[x, y], ...]}``
    (mm, the part's XY); at least three finite points."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{option} {path}: cannot read ({exc.__class__.__name__})") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{option} {path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if isinstance(data, dict):
        data = data.get("polygon")
    try:
        P = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError):
        P = np.zeros((0,))
    if P.ndim != 2 or P.shape[1] != 2 or len(P) < 3:
        raise ConfigError(f"{option} {path}: expected a list of at least 3 [x, y] points")
    if not np.isfinite(P).all():
        raise ConfigError(f"{option} {path}: non-finite coordinate")
    area = 0.5 * abs(float(np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])))
    if area <= 0:
        raise ConfigError(f"{option} {path}: the polygon encloses no area")
    return P


# --------------------------------------------------------------------------- selecting


def _inside(poly: FloatArray, Q: FloatArray) -> np.ndarray:
    """Even-odd point-in-polygon of ``Q (m, 2)``, vectorised over the points."""
    x, y = Q[:, 0], Q[:, 1]
    inside = np.zeros(len(Q), bool)
    a = poly
    b = np.roll(poly, -1, axis=0)
    for (x0, y0), (x1, y1) in zip(a, b):
        cross = (y0 > y) != (y1 > y)
        if not cross.any():
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= cross & (x < xi)
    return inside


def faces_in_polygon(part: Mesh, poly: FloatArray) -> IntArray:
    """The part's faces whose centroid's XY lies inside ``poly`` (even-odd rule)."""
    c = part.V[part.F].mean(axis=1)
    return np.flatnonzero(_inside(np.asarray(poly, float), c[:, :2]))


def transform(part: Mesh, X: FloatArray) -> FloatArray:
    """File coordinates -> the part's: the intake's scale and rotation, then any translation."""
    rec = part.intake
    R = np.asarray(rec.get("rotation", np.eye(3)), float)
    t = np.asarray(rec.get("translation_mm", [0.0, 0.0, 0.0]), float)
    return float(rec.get("scale", 1.0)) * np.asarray(X, float) @ R.T + t


def _match_centroids(part: Mesh, C: FloatArray) -> IntArray:
    """The part face with each centroid ``C (k, 3)`` (part coordinates), -1 where none."""
    from scipy.spatial import cKDTree

    own = part.V[part.F].mean(axis=1)
    ext = float(np.ptp(part.V, axis=0).max()) or 1.0
    d, i = cKDTree(own).query(C, distance_upper_bound=1e-6 * ext)
    return np.where(np.isfinite(d), i, -1).astype(np.int64)


def file_faces(part: Mesh, idx: IntArray, *, option: str = "--faces") -> IntArray:
    """The part's faces of the file's faces ``idx`` (0-based, as the file stores them)."""
    from ofdpath.surface.read import read_file

    V, F, _ = read_file(Path(part.path), part.name)
    idx = np.asarray(idx, np.int64)
    bad = (idx < 0) | (idx >= len(F))
    if bad.any():
        raise ConfigError(f"{option}: face index {int(idx[bad][0])} out of range 0..{len(F) - 1} "
                          f"of {part.name}")
    return _file_triangles(part, V, F[np.unique(idx)], option)


def _file_triangles(part: Mesh, V: FloatArray, F: IntArray, option: str) -> IntArray:
    hit = _match_centroids(part, transform(part, V[F].mean(axis=1)))
    return np.unique(hit[hit >= 0])


def obj_group_faces(part: Mesh, name: str) -> IntArray:
    """The part's faces of the OBJ group or object ``name`` (``g`` / ``o`` lines; polygons
    split into fans as the reader splits them)."""
    if not part.path.lower().endswith(".obj"):
        raise ConfigError(f"--group: {part.name} is not an OBJ file (groups are an OBJ feature)")
    V: list[list[float]] = []
    tris: list[list[int]] = []
    groups: set[str] = set()
    current: set[str] = set()
    for line in Path(part.path).read_text(errors="replace").splitlines():
        s = line.split()
        if not s:
            continue
        if s[0] == "v" and len(s) >= 4:
            V.append([float(s[1]), float(s[2]), float(s[3])])
        elif s[0] in ("g", "o"):
            current = set(s[1:]) or {"default"}
            groups |= current
        elif s[0] == "f" and name in current:
            ids = [int(t.split("/")[0]) for t in s[1:]]
            ids = [i - 1 if i > 0 else len(V) + i for i in ids]
            tris += [[ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1)]
    if name not in groups:
        known = ", ".join(sorted(groups)[:10]) or "none"
        raise ConfigError(f"--group: no group or object {name!r} in {part.name} (it has: {known})")
    if not tris:
        raise ConfigError(f"--group: group {name!r} of {part.name} has no faces")
    return _file_triangles(part, np.asarray(V), np.asarray(tris, np.int64), "--group")


def ply_property_faces(part: Mesh, spec: str) -> IntArray:
    """The part's faces of a PLY whose face property ``NAME`` equals ``VALUE`` (``spec`` is
    ``NAME=VALUE``)."""
    if "=" not in spec:
        raise ConfigError(f"--face-property: expected NAME=VALUE, got {spec!r}")
    key, value = (s.strip() for s in spec.split("=", 1))
    if not part.path.lower().endswith(".ply"):
        raise ConfigError(f"--face-property: {part.name} is not a PLY file")
    import trimesh

    tm = trimesh.load(part.path, process=False, force="mesh")
    raw = tm.metadata.get("_ply_raw", {}).get("face", {}).get("data")
    if raw is not None and not isinstance(raw, dict):     # a structured array
        raw = {n: raw[n] for n in (raw.dtype.names or ())}
    raw = raw or {}
    names = tuple(raw)
    if key not in names:
        raise ConfigError(f"--face-property: {part.name} has no face property {key!r} "
                          f"(it has: {', '.join(n for n in names if n != 'vertex_indices') or 'none'})")
    col = np.asarray(raw[key]).ravel()
    try:
        want = np.asarray(value, dtype=col.dtype)
    except (TypeError, ValueError):
        raise ConfigError(f"--face-property: {value!r} is no value of {key!r} ({col.dtype})") from None
    idx = np.flatnonzero(col == want)
    V, F = np.asarray(tm.vertices, float), np.asarray(tm.faces, np.int64)
    if len(F) != len(col):
        raise ConfigError(f"--face-property: {part.name}: polygons with more than 3 sides "
                          "cannot be told apart by their property")
    if not len(idx):
        raise ConfigError(f"--face-property: no face of {part.name} has {key} = {value}")
    return _file_triangles(part, V, F[idx], "--face-property")


def fixture_faces(part: Mesh, fixture_z_mm: float) -> IntArray:
    """The part's faces lying wholly below ``fixture_z_mm`` above its lowest point."""
    z = part.V[:, 2] - part.V[:, 2].min()
    return np.flatnonzero(z[part.F].max(axis=1) < fixture_z_mm)


def select_faces(part: Mesh, *, faces: str | None = None, group: str | None = None,
                 face_property: str | None = None, boundary: str | None = None,
                 exclude_faces: str | None = None, fixture_z_mm: float | None = None) -> Selection:
    """The faces of ``part`` to finish: the intersection of the selections given (all faces
    when none is), less the fixture faces. An empty result is an error."""
    chosen = np.ones(len(part.F), bool)
    how: list[str] = []
    if faces is not None:
        m = np.zeros(len(part.F), bool)
        m[file_faces(part, read_face_list(faces))] = True
        chosen &= m
        how.append(f"--faces {faces}")
    if group is not None:
        m = np.zeros(len(part.F), bool)
        m[obj_group_faces(part, group)] = True
        chosen &= m
        how.append(f"--group {group}")
    if face_property is not None:
        m = np.zeros(len(part.F), bool)
        m[ply_property_faces(part, face_property)] = True
        chosen &= m
        how.append(f"--face-property {face_property}")
    if boundary is not None:
        m = np.zeros(len(part.F), bool)
        m[faces_in_polygon(part, read_polygon(boundary))] = True
        if not m.any():
            raise ConfigError(f"--boundary {boundary}: the polygon contains no face of "
                              f"{part.name} (part XY after placement, mm: x "
                              f"{part.V[:, 0].min():.1f}..{part.V[:, 0].max():.1f}, y "
                              f"{part.V[:, 1].min():.1f}..{part.V[:, 1].max():.1f})")
        chosen &= m
        how.append(f"--boundary {boundary}")
    excl = np.zeros(len(part.F), bool)
    if exclude_faces is not None:
        excl[file_faces(part, read_face_list(exclude_faces, "--exclude-faces"),
                        option="--exclude-faces")] = True
        how.append(f"--exclude-faces {exclude_faces}")
    if fixture_z_mm is not None:
        z = float(fixture_z_mm)
        if not np.isfinite(z) or z < 0:
            raise ConfigError(f"--fixture-z: must be a finite number >= 0, got {fixture_z_mm!r}")
        excl[fixture_faces(part, z)] = True
        how.append(f"--fixture-z {z:g}")
    chosen &= ~excl
    if not chosen.any():
        raise ConfigError(f"{part.name}: the selection ({' '.join(how) or 'all faces'}) "
                          "leaves no face to finish")
    return Selection(faces=np.flatnonzero(chosen), excluded=np.flatnonzero(excl),
                     how=" ".join(how) or "all faces")


# --------------------------------------------------------------------------- the design surface


def translate(mesh: Mesh, t: FloatArray) -> Mesh:
    """``mesh`` moved by ``t`` (mm); ``intake["translation_mm"]`` adds it up."""
    t = np.asarray(t, float)
    intake = dict(mesh.intake)
    prev = np.asarray(intake.get("translation_mm", [0.0, 0.0, 0.0]), dtype=float)
    intake["translation_mm"] = (prev + t).tolist()
    return Mesh(mesh.V + t, mesh.F, mesh.path, intake)


def submesh(part: Mesh, faces: IntArray, *, name: str | None = None,
            largest_component: bool = False) -> Mesh:
    """The design surface of the part's faces ``faces``: validated as intake validates a
    file (one manifold component with a boundary; pinch vertices split), the part's
    coordinates and winding kept.

    Raises MeshError (one line) when the faces are not one open surface.
    """
    faces = np.asarray(faces, np.int64)
    label = name or f"{part.name} (selected faces)"
    F = part.F[faces]
    used = np.zeros(len(part.V), bool)
    used[F.ravel()] = True
    new = np.cumsum(used) - 1
    try:
        mesh = from_arrays(part.V[used], new[F], name=label, largest_component=largest_component)
    except MeshError as exc:
        msg = str(exc).replace("keep the largest with --largest-component",
                               "select one connected surface or add --largest-component")
        raise MeshError(msg) from None
    Fm = mesh.F
    if mesh.intake.get("flipped_to_tool"):
        # Intake turned the faces toward +Z; a part's faces keep the part's winding (toward
        # the tool, or outward): which of them a setup reaches is the planner's question.
        Fm = Fm[:, ::-1].copy()
    intake = dict(part.intake)
    intake["selection"] = {"faces": int(len(mesh.F)), "of": int(len(part.F)),
                           "pinch_vertices_split": mesh.intake.get("pinch_vertices_split", 0),
                           "components_dropped": mesh.intake.get("components_dropped", 0)}
    intake["boundary_loops_in"] = mesh.intake.get("boundary_loops_in")
    return Mesh(mesh.V, Fm, part.path, intake)
