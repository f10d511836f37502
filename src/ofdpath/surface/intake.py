"""Mesh intake, the first stage: repair what is safe to repair, refuse what is not.

Every path into the pipeline goes through :func:`_intake`, shared by :func:`load_mesh`
(files, read by :mod:`ofdpath.surface.read`) and :func:`from_arrays` (arrays), so a mesh is
always welded, cleaned, consistently wound, in millimetres, rotated so that the tool side is
+Z of the part, and oriented with its normals toward +Z. What intake did is recorded in
``Mesh.intake``.

Topology conventions: half-edge ``h = 3 f + j`` of face ``f`` runs from ``F[f, j]`` to
``F[f, (j + 1) % 3]``; an edge used by exactly one face is a boundary edge; the boundary
loops are ordered along the half-edges of their faces (counter-clockwise seen from +Z for the
outer loop of a surface facing +Z).

Refused (``MeshError``, one line naming the file): unreadable, empty, truncated or unknown
files, NaN/Inf coordinates, no faces, edges shared by more than two faces, pinch vertices
present in the file, non-orientable surfaces, closed surfaces, several components (unless
``largest_component``), and surfaces seen edge-on from the tool side.

Repaired and recorded: duplicate vertex positions are welded; a pinch vertex that exists only
because the weld merged separate file vertices (two boundary loops touching at a point, as in
beetle.off) is split again, one vertex per fan; degenerate and duplicate faces are dropped;
the winding is made consistent; the whole surface is flipped so that its area-weighted normal
points toward +Z. A surface that wraps around the tool axis (nearly closed: its shadow on
the XY plane, counted with sign, is under ``WRAP_RATIO`` of the unsigned one) is instead
oriented outward (positive enclosed volume).

>>> from ofdpath.surface.builtin import plane
>>> V, F = plane(20.0, 5)
>>> m = from_arrays(V[:, [0, 2, 1]], F, tool_side="-y", name="wall")
>>> m.intake["tool_side"], bool(m.face_normals[:, 2].min() > 0.999), len(m.boundary_loops)
('-y', True, 1)
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.config import MAX_COORD_MM, MAX_PART_MM, MIN_PART_MM
from ofdpath.errors import ConfigError, MeshError
from ofdpath.geom import edge_loops, face_cross, vertex_normals
from ofdpath.surface import graph
from ofdpath.surface.read import file_sha256, read_file

UNITS_MM = {"mm": 1.0, "inch": 25.4, "m": 1000.0}
TOOL_SIDES = ("+z", "-z", "+x", "-x", "+y", "-y")

# Rotations R (proper, det +1) with R @ side = +Z.
_ROTATIONS = {
    "+z": np.eye(3),
    "-z": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),
    "+x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),
    "-x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
    "+y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
}

#: Weld grid: positions that round to the same cell of a 2**21 grid over the largest extent
#: are one vertex. Exact duplicates always merge; positions closer than ~1e-8 of the extent
#: merge unless they straddle a cell face (cells are 4.8e-7 of the extent).
WELD_BITS = 21
#: A surface whose projected area on the tool plane is below this share of its area is edge-on.
EDGE_ON_RATIO = 0.02
#: Below this ratio of net to total projected area the surface wraps around: orient outward.
WRAP_RATIO = 0.25
#: Intake keywords of :func:`load_mesh` and the command-line option (argparse ``dest``) of each,
#: as plan.json records them under ``params.intake``.
INTAKE_OPTIONS = {"units": "units", "scale": "scale", "fit_mm": "fit", "tool_side": "tool_side",
                  "largest_component": "largest_component", "fill_holes": "fill_holes"}


# --------------------------------------------------------------------------- the Mesh


@dataclass(frozen=True, eq=False)
class Mesh:
    """A validated open triangle surface in part coordinates (mm), normals toward +Z.

    Attributes
    ----------
    V : (n, 3) float64
        Vertex positions in mm, part coordinates (tool side = +Z).
    F : (m, 3) int64
        Triangles, wound so that the right-hand normal points toward the tool side.
    path : str
        File the mesh came from (or the name given to :func:`from_arrays`).
    intake : dict
        What intake did: ``format``, ``vertices_in``, ``faces_in``, ``welded`` (vertices
        merged), ``dropped_degenerate``, ``dropped_duplicate``, ``pinch_vertices_split``,
        ``components_in``, ``components_dropped``, ``winding_flipped_faces``, ``units``,
        ``scale`` (factor applied, file units -> mm), ``tool_side``, ``rotation`` (3 x 3, file
        -> part), ``orientation`` ("toward +Z" or "outward"), ``flipped_to_tool``,
        ``projected_area_ratio``, ``boundary_loops_in``, ``holes_filled``, and after
        :func:`place_on_table` ``translation_mm``. All values are JSON-serialisable.

    Built by :func:`load_mesh` / :func:`from_arrays`; the connectivity properties assume the
    manifold, pinch-free surface intake guarantees.
    """

    V: FloatArray
    F: IntArray
    path: str = "<arrays>"
    intake: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """File name used in messages."""
        return os.path.basename(self.path) or self.path

    @cached_property
    def _face_cross(self) -> FloatArray:
        return face_cross(self.V, self.F)

    @cached_property
    def face_areas(self) -> FloatArray:
        """(m,) float64 triangle areas in mm²."""
        return 0.5 * np.linalg.norm(self._face_cross, axis=1)

    @cached_property
    def face_normals(self) -> FloatArray:
        """(m, 3) float64 unit face normals (right-hand winding, toward the tool)."""
        c = self._face_cross
        return c / np.maximum(np.linalg.norm(c, axis=1), 1e-300)[:, None]

    @cached_property
    def vertex_normals(self) -> FloatArray:
        """(n, 3) float64 unit area-weighted vertex normals, toward +Z of the part."""
        return vertex_normals(self.V, self.F, cross=self._face_cross)

    @cached_property
    def _topology(self) -> "_Topology":
        return _Topology(self.F, len(self.V))

    @cached_property
    def edges_unique(self) -> IntArray:
        """(k, 2) int64 undirected edges, each once, ``a < b``."""
        return self._topology.edges

    @cached_property
    def boundary_loops(self) -> list[IntArray]:
        """Boundary loops: int64 vertex arrays ordered along the loop, longest (mm) first."""
        return _boundary_loops(self.V, self._topology)

    @cached_property
    def boundary_vertex(self) -> BoolArray:
        """(n,) bool, True on the boundary."""
        b = np.zeros(len(self.V), dtype=bool)
        for loop in self.boundary_loops:
            b[loop] = True
        return b

    @cached_property
    def bbox_mm(self) -> FloatArray:
        """(3,) float64 extent along x, y, z in mm."""
        return self.V.max(axis=0) - self.V.min(axis=0)

    @cached_property
    def area_mm2(self) -> float:
        """Total surface area in mm²."""
        return float(self.face_areas.sum())


# --------------------------------------------------------------------------- public API


def load_mesh(path: str | os.PathLike, *, units: str = "mm", scale: float = 1.0,
              fit_mm: float | None = None, tool_side: str = "+z",
              largest_component: bool = False, fill_holes: bool = False,
              closed: bool = False) -> Mesh:
    """Read and validate a surface file (STL binary/ASCII, OBJ, PLY, OFF).

    Parameters
    ----------
    path : str or PathLike
        The mesh file; the format follows the extension.
    units : {"mm", "inch", "m"}
        Unit of the file's coordinates.
    scale : float
        Factor applied after the unit conversion.
    fit_mm : float, optional
        Scale so that the largest extent is ``fit_mm`` mm (overrides ``units`` and ``scale``).
    tool_side : {"+z", "-z", "+x", "-x", "+y", "-y"}
        Side of the file's coordinates the tool comes from; rotated to +Z of the part.
    largest_component : bool
        Keep the largest connected component (by area) instead of refusing several.
    fill_holes : bool
        Close the inner boundary loops (the longest loop stays the outer boundary).
    closed : bool
        Accept a closed surface (a whole part: its faces are then oriented outward); the
        planner machines the faces a selection or the setups pick of it.

    Returns
    -------
    Mesh

    Raises
    ------
    MeshError
        One line naming the file and the defect.
    ConfigError
        An option value that makes no sense.
    """
    opts = _check_options(units, scale, fit_mm, tool_side)
    p = Path(path)
    name = p.name or str(path)
    V, F, fmt = read_file(p, name)
    mesh = _intake(V, F, path=str(path), name=name, fmt=fmt, opts=opts,
                   largest_component=largest_component, fill_holes=fill_holes, closed=closed)
    mesh.intake["sha256"] = file_sha256(p)
    return mesh


def from_arrays(V: FloatArray, F: IntArray, *, name: str = "<arrays>", units: str = "mm",
                scale: float = 1.0, fit_mm: float | None = None, tool_side: str = "+z",
                largest_component: bool = False, fill_holes: bool = False,
                closed: bool = False) -> Mesh:
    """Validate in-memory arrays exactly as :func:`load_mesh` validates a file.

    Parameters
    ----------
    V : (n, 3) array_like of float
        Vertex positions in ``units``.
    F : (m, 3) array_like of int
        Triangles (indices into ``V``).
    name : str
        Name used in messages and as ``Mesh.path``.

    Other parameters are those of :func:`load_mesh`.
    """
    opts = _check_options(units, scale, fit_mm, tool_side)
    try:
        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{name}: vertices or faces are not numeric arrays ({exc})") from None
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"{name}: vertices must have shape (n, 3), got {V.shape}")
    if F.size == 0:
        raise MeshError(f"{name}: no faces")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"{name}: faces must have shape (m, 3), got {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        raise MeshError(f"{name}: face indices must be integers, got {F.dtype}")
    return _intake(V, F.astype(np.int64), path=name, name=name, fmt="arrays", opts=opts,
                   largest_component=largest_component, fill_holes=fill_holes, closed=closed)


def place_on_table(mesh: Mesh, origin: str = "table") -> Mesh:
    """Translate the part so the bottom centre of its bounding box is at the pivot.

    Parameters
    ----------
    mesh : Mesh
    origin : {"table", "as-is"}
        ``"table"``: (centre x, centre y, min z) of the bbox goes to (0, 0, 0).
        ``"as-is"``: the mesh is returned unchanged.

    Returns
    -------
    Mesh
        A new mesh; ``intake["translation_mm"]`` records the shift (added to any earlier one).
    """
    if origin == "as-is":
        return mesh
    if origin != "table":
        raise ConfigError(f"--origin: expected 'table' or 'as-is', got {origin!r}")
    lo, hi = mesh.V.min(axis=0), mesh.V.max(axis=0)
    t = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    intake = dict(mesh.intake)
    prev = np.asarray(intake.get("translation_mm", [0.0, 0.0, 0.0]), dtype=float)
    intake["translation_mm"] = (prev + t).tolist()
    out = Mesh(mesh.V + t, mesh.F, mesh.path, intake)
    _seed_topology(out, mesh)
    return out



# --------------------------------------------------------------------------- intake


def _check_options(units: str, scale: float, fit_mm: float | None, tool_side: str) -> dict:
    if units not in UNITS_MM:
        raise ConfigError(f"--units: expected one of {', '.join(UNITS_MM)}, got {units!r}")
    if tool_side not in TOOL_SIDES:
        raise ConfigError(f"--tool-side: expected one of {', '.join(TOOL_SIDES)}, "
                          f"got {tool_side!r}")
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise ConfigError(f"--scale: expected a number, got {scale!r}") from None
    if not math.isfinite(scale) or scale <= 0:
        raise ConfigError(f"--scale: must be a positive finite number, got {scale!r}")
    if fit_mm is not None:
        try:
            fit_mm = float(fit_mm)
        except (TypeError, ValueError):
            raise ConfigError(f"--fit: expected a number, got {fit_mm!r}") from None
        if not math.isfinite(fit_mm) or fit_mm <= 0:
            raise ConfigError(f"--fit: must be a positive finite number, got {fit_mm!r}")
    return {"units": units, "scale": scale, "fit_mm": fit_mm, "tool_side": tool_side}


def _intake(V: FloatArray, F: IntArray, *, path: str, name: str, fmt: str, opts: dict,
            largest_component: bool, fill_holes: bool, closed: bool = False) -> Mesh:
    rec: dict[str, Any] = {"format": fmt, "vertices_in": int(len(V)), "faces_in": int(len(F))}
    if len(F) == 0:
        raise MeshError(f"{name}: no faces")
    if len(V) == 0:
        raise MeshError(f"{name}: no vertices")
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise MeshError(f"{name}: {int(bad.sum())} vertices with NaN or infinite coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(f"{name}: face indices out of range 0..{len(V) - 1}")
    # Coordinates far from 1 (1e100, 1e-300) would overflow or underflow the cross products
    # below: work on them scaled by a power of two (exact, so nothing else changes) and put
    # that power back into the factor of step 5.
    pow2 = 0
    vmax = float(np.abs(V).max())
    if vmax > _RESCALE_ABOVE or 0.0 < vmax < 1.0 / _RESCALE_ABOVE:
        pow2 = math.frexp(vmax)[1]
        V = np.ldexp(V, -pow2)

    # 1. Weld by position only; drop degenerate and duplicate faces; drop unused vertices.
    V, F = _compact(V, F)
    Forig = F  # indices as in the file (after compaction), to tell weld-made pinches apart
    V, F, welded = _weld(V, F)
    rec["welded"] = welded
    # c: the (unnormalised) face cross products, carried along with F so they are computed once.
    c = face_cross(V, F)
    keep = _nondegenerate(V, F, c)
    rec["dropped_degenerate"] = int((~keep).sum())
    if not keep.all():
        F, Forig, c = F[keep], Forig[keep], c[keep]
    if len(F) == 0:
        raise MeshError(f"{name}: all {rec['faces_in']} faces are degenerate (zero area)")
    first = _group(_row_keys(_sorted_rows(F)))[1]
    rec["dropped_duplicate"] = int(len(F) - len(first))
    if len(first) < len(F):
        first.sort()
        F, Forig, c = F[first], Forig[first], c[first]
    V, F = _compact(V, F)

    # 2. Manifold: edges with more than two faces, pinch vertices.
    topo = _Topology(F, len(V))
    n_nm = int((topo.counts > 2).sum())
    F, V, n_split, n_pinch = _split_pinches(V, F, Forig, topo)
    if n_nm or n_pinch:
        parts = []
        if n_nm:
            parts.append(f"{n_nm} edges shared by more than 2 faces")
        if n_pinch:
            parts.append(f"{n_pinch} pinch vertices (where separate fans of faces meet)")
        parts.append(f"{_count_components(F, topo)} components")
        raise MeshError(f"{name}: not a manifold surface: {', '.join(parts)}")
    rec["pinch_vertices_split"] = n_split
    if n_split:
        topo = _Topology(F, len(V))

    # 3. Components and consistent winding.
    comp, flip, orientable = _components_and_winding(F, topo)
    if not orientable:
        raise MeshError(f"{name}: non-orientable surface (a Moebius-like band): no side faces "
                        "the tool")
    n_comp = int(comp.max()) + 1
    rec["components_in"] = n_comp
    rec["winding_flipped_faces"] = int(flip.sum())
    if flip.any():
        F = F.copy()
        F[flip] = F[flip][:, ::-1]
        c[flip] *= -1.0
        topo = _Topology(F, len(V))
    rec["components_dropped"] = 0
    if n_comp > 1:
        if not largest_component:
            raise MeshError(f"{name}: {n_comp} separate components; machine one surface or "
                            "keep the largest with --largest-component")
        area = 0.5 * np.linalg.norm(c, axis=1)
        big = int(np.argmax(np.bincount(comp, weights=area, minlength=n_comp)))
        sel = comp == big
        F, c = F[sel], c[sel]
        V, F = _compact(V, F)
        topo = _Topology(F, len(V))
        rec["components_dropped"] = n_comp - 1

    # 4. An open surface is needed.
    if len(topo.boundary_halfedges) == 0 and not closed:
        raise MeshError(f"{name}: closed surface (no boundary edge); ofdpath machines an open "
                        "surface: export only the face to be machined")

    # 5. Units, scale, tool side, orientation toward +Z.
    ext = V.max(axis=0) - V.min(axis=0)
    if opts["fit_mm"] is not None:
        if ext.max() <= 0:
            raise MeshError(f"{name}: zero extent, cannot --fit")
        factor = opts["fit_mm"] / float(ext.max())
        how = f"--fit {opts['fit_mm']:g}"
    else:
        factor = _scaled(UNITS_MM[opts["units"]] * opts["scale"], pow2)
        how = f"--units {opts['units']} --scale {opts['scale']:g}"
    _check_size(name, float(ext.max()), float(np.abs(V).max()), factor, how)
    R = _ROTATIONS[opts["tool_side"]]
    V = _rotate(V, R, factor)
    rec.update(units=opts["units"], scale=_scaled(factor, -pow2), tool_side=opts["tool_side"],
               rotation=R.tolist())
    # Ratios of areas do not depend on the scale; the rotated z is R[2] . c.
    cz = _rotate(c, R[2:3])[:, 0]
    total = float(np.sqrt(np.einsum("ij,ij->i", c, c)).sum())
    if total <= 0:
        raise MeshError(f"{name}: zero surface area")
    proj = float(cz.sum())
    seen = float(np.abs(cz).sum()) / total
    rec["projected_area_ratio"] = round(proj / total, 6)
    if seen < EDGE_ON_RATIO:
        raise MeshError(f"{name}: surface is seen edge-on from the tool side "
                        f"{opts['tool_side']} (projected area {100 * seen:.2g}% of its area); "
                        "choose another --tool-side")
    if abs(proj) >= WRAP_RATIO * seen * total:
        rec["orientation"] = "toward +Z"
        down = proj < 0
    else:
        # The surface wraps around the tool axis (a nearly closed part: its faces toward +Z
        # and toward -Z nearly cancel): the net shadow says little, so machine the outside
        # (positive enclosed volume about the centroid).
        rec["orientation"] = "outward"
        P = V - V.mean(axis=0)
        vol = float(np.einsum("ij,ij->i", P[F[:, 0]], np.cross(P[F[:, 1]], P[F[:, 2]])).sum())
        down = vol < 0
    rec["flipped_to_tool"] = bool(down)
    if down:
        F = F[:, ::-1].copy()
        c = -c
        topo = topo.reversed()
        rec["projected_area_ratio"] = -rec["projected_area_ratio"]
    c = _rotate(c, R, factor * factor)

    # 6. Holes.
    loops = _boundary_loops(V, topo)
    rec["boundary_loops_in"] = len(loops)
    rec["holes_filled"] = 0
    if fill_holes and len(loops) > 1:
        V, F = _fill_loops(V, F, loops[1:])
        rec["holes_filled"] = len(loops) - 1
        topo = _Topology(F, len(V))
        loops = _boundary_loops(V, topo)
        c = face_cross(V, F)

    mesh = Mesh(np.ascontiguousarray(V, dtype=np.float64),
                np.ascontiguousarray(F, dtype=np.int64), path, rec)
    mesh.__dict__["_topology"] = topo
    mesh.__dict__["boundary_loops"] = loops
    mesh.__dict__["_face_cross"] = c
    return mesh


def _seed_topology(dst: Mesh, src: Mesh) -> None:
    """Reuse the caches of ``src`` in ``dst``: same faces, vertices translated."""
    for key in ("_topology", "boundary_loops", "boundary_vertex", "edges_unique", "_face_cross",
                "face_areas", "face_normals", "vertex_normals", "bbox_mm", "area_mm2"):
        if key in src.__dict__:
            dst.__dict__[key] = src.__dict__[key]


# --------------------------------------------------------------------------- helpers


#: Intake works on coordinates scaled by a power of two when the largest is beyond this (or
#: below its inverse), so that squares of areas stay finite.
_RESCALE_ABOVE = 1.0e30


def _scaled(x: float, pow2: int) -> float:
    """``x * 2**pow2`` without overflow (inf when it is out of range)."""
    try:
        return math.ldexp(x, pow2)
    except OverflowError:
        return math.inf


def _check_size(name: str, ext: float, vmax: float, factor: float, how: str) -> None:
    """Refuse a part whose size in mm (``ext * factor``, coordinates up to ``vmax * factor``)
    no table/tilting machine holds, before anything is computed at that size."""
    size = ext * factor
    if not math.isfinite(size) or size > MAX_PART_MM:
        raise MeshError(f"{name}: the part is {size:.4g} mm across with {how}, larger than the "
                        f"{MAX_PART_MM:g} mm a table/tilting machine holds (check --units and "
                        "--scale, or give --fit MM)")
    if size < MIN_PART_MM:
        raise MeshError(f"{name}: the part is {size:.4g} mm across with {how}, smaller than the "
                        f"{MIN_PART_MM:g} mm ofdpath plans (check --units and --scale, or give "
                        "--fit MM)")
    if not math.isfinite(vmax * factor) or vmax * factor > MAX_COORD_MM:
        raise MeshError(f"{name}: coordinates reach {vmax * factor:.4g} mm with {how}, farther "
                        f"than {MAX_COORD_MM:g} mm from the file's origin")


def _rotate(X: FloatArray, R: FloatArray, factor: float = 1.0) -> FloatArray:
    """``factor * X @ R.T`` for a signed permutation ``R`` (k, 3): exact, and no BLAS threads."""
    col = np.abs(R).argmax(axis=1)
    sign = R[np.arange(len(R)), col] * factor
    return X[:, col] * sign


def _compact(V: FloatArray, F: IntArray) -> tuple[FloatArray, IntArray]:
    """Drop vertices no face uses (keeping their order)."""
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    if used.all():
        return V, F
    new = np.cumsum(used) - 1
    return V[used], new[F]


def _sorted_rows(F: IntArray) -> IntArray:
    """Each row of an (m, 3) int array in increasing order (faster than ``np.sort(axis=1)``)."""
    lo = np.minimum(np.minimum(F[:, 0], F[:, 1]), F[:, 2])
    hi = np.maximum(np.maximum(F[:, 0], F[:, 1]), F[:, 2])
    return np.column_stack([lo, F.sum(axis=1) - lo - hi, hi])


def _group(key: IntArray) -> tuple[IntArray, IntArray]:
    """Group equal keys: ``(inverse, first)``, numbered by first occurrence (:func:`graph.group`)."""
    return graph.group(key)


def _row_keys(A: IntArray) -> IntArray:
    """One int64 key per row of three non-negative ints below 2**21, else per unique row."""
    A = np.asarray(A, dtype=np.int64)
    if len(A) and A.max() < (1 << 21) and A.min() >= 0:
        key = A[:, 0] << 42
        key |= A[:, 1] << 21
        key |= A[:, 2]
        return key
    return np.unique(A, axis=0, return_inverse=True)[1].ravel().astype(np.int64)


def _weld(V: FloatArray, F: IntArray) -> tuple[FloatArray, IntArray, int]:
    """Merge vertices at the same position (exact, or in the same cell of the weld grid)."""
    lo = V.min(axis=0)
    span = float((V.max(axis=0) - lo).max())
    if span <= 0:
        q = np.zeros((len(V), 3), dtype=np.int64)
    else:
        x = V - lo  # in place from here: soups of millions of vertices, keep the traffic low
        x *= ((1 << WELD_BITS) - 1) / span
        np.rint(x, out=x)
        q = x.astype(np.int64)
        del x
    inv, first = _group(_row_keys(q))
    if len(first) == len(V):
        return V, F, 0
    return V[first], inv[F], int(len(V) - len(first))


def _nondegenerate(V: FloatArray, F: IntArray, cross: FloatArray) -> BoolArray:
    distinct = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
    ext = float((V.max(axis=0) - V.min(axis=0)).max()) or 1.0
    area2sq = np.einsum("ij,ij->i", cross, cross)
    return distinct & (area2sq > (1e-14 * ext * ext) ** 2)


class _Topology:
    """Undirected edges of a triangle mesh and the half-edges on each.

    Attributes
    ----------
    edges : (k, 2) int64, a < b
    counts : (k,) int64, faces on each edge
    pair : (p, 2) int64, the two half-edges of every edge with exactly two faces
    """

    def __init__(self, F: IntArray | None, n: int = 0) -> None:
        if F is None:
            return
        a = F.ravel()
        b = F[:, [1, 2, 0]].ravel()
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        grp, first = graph.group(lo * np.int64(n) + hi)   # edge of each half-edge
        counts = np.bincount(grp, minlength=len(first))
        self.edges = np.column_stack([lo[first], hi[first]])
        self.counts = counts
        # Every half-edge after the first on its edge (so on an edge with 2+ faces), with the
        # first half-edge of its edge.
        later = np.flatnonzero(np.arange(len(grp)) != first[grp])
        self.joined = np.column_stack([first[grp[later]], later])
        second = np.empty(len(first), dtype=np.int64)
        second[grp[later]] = later          # well defined where an edge has exactly two
        two = np.flatnonzero(counts == 2)
        self.pair = np.column_stack([first[two], second[two]])
        self.boundary_halfedges = first[counts == 1]
        self.start_v = a
        self.end_v = b

    def reversed(self) -> "_Topology":
        """The topology of ``F[:, ::-1]`` without recomputing it.

        Face (a, b, c) becomes (c, b, a): its half-edges 0, 1, 2 are the reverses of the old
        half-edges 1, 0, 2.
        """
        m = len(self.start_v) // 3
        perm = (3 * np.arange(m)[:, None] + np.array([1, 0, 2])).ravel()  # an involution
        t = _Topology(None)
        t.edges, t.counts = self.edges, self.counts
        t.start_v, t.end_v = self.end_v[perm], self.start_v[perm]
        t.pair, t.joined = perm[self.pair], perm[self.joined]
        t.boundary_halfedges = perm[self.boundary_halfedges]
        return t


def _split_pinches(V: FloatArray, F: IntArray, Forig: IntArray,
                   topo: _Topology) -> tuple[IntArray, FloatArray, int, int]:
    """Find pinch vertices (several fans of faces) and split those that welding created.

    Corners ``3 f + j`` around a vertex are joined across every shared edge; each connected
    set of corners is one fan. A vertex with several fans is a pinch. If every file vertex at
    the pinch lies in one fan, the pinch exists only because the weld merged separate file
    vertices (e.g. two boundary loops touching at a point): it is split again, one vertex per
    fan. Otherwise the file itself has the pinch and it is counted as a defect.

    Returns
    -------
    F, V : the faces and vertices after splitting
    n_split : number of vertices added by splitting
    n_pinch : number of pinch vertices present in the file itself
    """
    m = len(F)
    if len(topo.joined) == 0:  # no shared edge at all: every vertex of every face is its own fan
        h1 = h2 = np.zeros(0, dtype=np.int64)
    else:
        h1, h2 = topo.joined[:, 0], topo.joined[:, 1]
    f1, j1, f2, j2 = h1 // 3, h1 % 3, h2 // 3, h2 % 3
    s1, e1 = 3 * f1 + j1, 3 * f1 + (j1 + 1) % 3
    s2, e2 = 3 * f2 + j2, 3 * f2 + (j2 + 1) % 3
    same = topo.start_v[h1] == topo.start_v[h2]  # inconsistent winding across this edge
    u = np.r_[s1, e1]
    v = np.r_[np.where(same, s2, e2), np.where(same, e2, s2)]
    n_fan, lab = graph.components(u, v, 3 * m)
    if n_fan == len(V):
        return F, V, 0, 0
    corner_v = F.ravel()
    fan_v = np.empty(n_fan, dtype=np.int64)
    fan_v[lab] = corner_v
    fans_per_v = np.bincount(fan_v, minlength=len(V))
    pinch = fans_per_v > 1
    # File vertices that span several fans are pinches of the file itself.
    at = pinch[corner_v]
    o, lb = Forig.ravel()[at], lab[at]
    pairs = np.unique(np.column_stack([o, lb]), axis=0)
    fans_per_orig = np.bincount(pairs[:, 0])
    n_file_pinch = int((fans_per_orig > 1).sum())
    if n_file_pinch:
        return F, V, 0, n_file_pinch
    # Split: the first fan of each vertex keeps its index, the others get new vertices.
    first = np.unique(fan_v, return_index=True)[1]
    extra = np.ones(n_fan, dtype=bool)
    extra[first] = False
    newid = np.empty(n_fan, dtype=np.int64)
    newid[~extra] = fan_v[~extra]
    newid[extra] = len(V) + np.arange(int(extra.sum()))
    V = np.concatenate([V, V[fan_v[extra]]])
    return newid[lab].reshape(m, 3), V, int(extra.sum()), 0


def _count_components(F: IntArray, topo: _Topology) -> int:
    """Connected components of faces joined across any shared edge."""
    f1, f2 = topo.joined[:, 0] // 3, topo.joined[:, 1] // 3
    return graph.components(f1, f2, len(F))[0]


def _components_and_winding(F: IntArray, topo: _Topology) -> tuple[IntArray, BoolArray, bool]:
    """Connected components of faces and the faces to flip for a consistent winding.

    Consistent winding is a two-colouring: faces across an edge agree when they traverse it in
    opposite directions. On the doubled graph (face f as f+ and f-), agreeing neighbours join
    f+~g+ and f-~g-, disagreeing ones f+~g- and f-~g+; f+ and f- in one component means the
    surface is not orientable. In each component the choice flipping fewer faces is kept.

    Returns
    -------
    comp : (m,) int64 component of each face, 0..c-1
    flip : (m,) bool faces to reverse
    orientable : bool
    """
    m = len(F)
    f1, f2 = topo.pair[:, 0] // 3, topo.pair[:, 1] // 3
    same = topo.start_v[topo.pair[:, 0]] == topo.start_v[topo.pair[:, 1]]
    if not same.any():
        _, comp = graph.components(f1, f2, m)
        return comp, np.zeros(m, dtype=bool), True
    u = np.r_[f1, f1 + m]
    v = np.r_[np.where(same, f2 + m, f2), np.where(same, f2, f2 + m)]
    _, lab = graph.components(u, v, 2 * m)
    lp, lm = lab[:m], lab[m:]
    if (lp == lm).any():
        return np.zeros(m, dtype=np.int64), np.zeros(m, dtype=bool), False
    key = np.minimum(lp, lm)
    _, comp = np.unique(key, return_inverse=True)
    comp = comp.ravel().astype(np.int64)
    flip = lp > lm
    # Per component, keep the orientation that changes fewer faces.
    n_c = int(comp.max()) + 1
    nflip = np.bincount(comp, weights=flip, minlength=n_c)
    size = np.bincount(comp, minlength=n_c)
    invert = nflip > size / 2
    flip = flip ^ invert[comp]
    return comp, flip, True


def _boundary_loops(V: FloatArray, topo: _Topology) -> list[IntArray]:
    """Boundary loops ordered along the half-edges, longest (in mm) first."""
    h = topo.boundary_halfedges
    loops = edge_loops(topo.start_v[h], topo.end_v[h])
    if not loops:
        return []
    # Each loop's length summed over its vertices in increasing index order.
    cat = np.concatenate(loops)
    nxt = np.concatenate([np.roll(lp, -1) for lp in loops])
    lid = np.repeat(np.arange(len(loops)), [len(lp) for lp in loops])
    by_vertex = np.argsort(cat)
    seg = np.linalg.norm(V[nxt[by_vertex]] - V[cat[by_vertex]], axis=1)
    length = np.bincount(lid[by_vertex], weights=seg, minlength=len(loops))
    rank = np.argsort(-length, kind="stable")
    return [loops[i] for i in rank]


def _fill_loops(V: FloatArray, F: IntArray, loops: list[IntArray]) -> tuple[FloatArray, IntArray]:
    """Close each loop with a fan around its centroid (a new vertex per loop)."""
    sizes = np.array([len(lp) for lp in loops])
    cat = np.concatenate(loops)
    nxt = np.concatenate([np.roll(lp, -1) for lp in loops])
    lid = np.repeat(np.arange(len(loops)), sizes)
    cent = np.zeros((len(loops), 3))
    for k in range(3):
        cent[:, k] = np.bincount(lid, V[cat, k], len(loops)) / sizes
    c = len(V) + lid
    # The loop runs along the faces' half-edges a -> b; the fill must use b -> a.
    newF = np.column_stack([nxt, cat, c]).astype(np.int64)
    return np.concatenate([V, cent]), np.concatenate([F, newF])
