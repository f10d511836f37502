"""Mesh intake: real files of shared/data and defects made here."""

from __future__ import annotations

import doctest
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st

import ofdpath.cli as cli
import ofdpath.surface.intake
from ofdpath.errors import ConfigError, MeshError
from ofdpath.surface import builtin as surfaces
from ofdpath.surface.inspect import inspect_report
from ofdpath.surface.intake import Mesh, from_arrays, load_mesh, place_on_table
from ofdpath.surface.read import write_stl



def _wave(nx=21, ny=17):
    return surfaces.height_field(lambda x, y: 2 * np.sin(x / 7) * np.cos(y / 9), (0, 40), (0, 30),
                                 nx, ny)


def _signed_area_xy(P):
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _soup_stl(path, V, F, *, ascii=False):
    tri = V[F]
    if ascii:
        lines = ["solid t"]
        for t in tri:
            lines += ["facet normal 0 0 0", " outer loop"]
            lines += [f"  vertex {float(p[0])!r} {float(p[1])!r} {float(p[2])!r}" for p in t]
            lines += [" endloop", "endfacet"]
        lines.append("endsolid t")
        Path(path).write_text("\n".join(lines) + "\n")
    else:
        m = Mesh(V, F)
        write_stl(m, path)


# ----------------------------------------------------------------------------- real files


def test_bunny_closed_refused(shared_data):
    with pytest.raises(MeshError, match=r"bunny\.off: closed surface"):
        load_mesh(shared_data / "bunny.off")


def test_beetle_holes_and_weld_made_pinches(shared_data):
    # Its 2 duplicate positions, once welded, would pinch two boundary loops together; intake
    # welds, sees that the pinches exist only because of the weld, and splits them again.
    m = load_mesh(shared_data / "beetle.off")
    assert m.intake["welded"] == 2
    assert m.intake["pinch_vertices_split"] == 2
    assert len(m.V) == 19887 and len(m.F) == 38656
    loops = m.boundary_loops
    assert len(loops) == 11
    lengths = [np.linalg.norm(m.V[lp] - m.V[np.roll(lp, -1)], axis=1).sum() for lp in loops]
    assert lengths[0] == max(lengths)
    # Still manifold: re-validating the result changes nothing.
    again = from_arrays(m.V, m.F)
    assert again.intake["welded"] == 2 and again.intake["pinch_vertices_split"] == 2
    assert len(again.F) == len(m.F)


def test_beetle_fill_holes(shared_data):
    m = load_mesh(shared_data / "beetle.off", fill_holes=True)
    assert m.intake["holes_filled"] == 10
    assert len(m.boundary_loops) == 1
    # Euler characteristic of a disk.
    chi = len(m.V) - len(m.edges_unique) + len(m.F)
    assert chi == 1


def test_truck_non_manifold_counts(shared_data):
    with pytest.raises(MeshError) as ei:
        load_mesh(shared_data / "truck.obj")
    msg = str(ei.value)
    assert msg.startswith("truck.obj: not a manifold surface")
    assert "54 edges shared by more than 2 faces" in msg
    assert "55 pinch vertices" in msg
    assert "components" in msg and "\n" not in msg


def test_t6_quads_welded_closed(shared_data):
    with pytest.raises(MeshError, match=r"t6\.obj: closed surface"):
        load_mesh(shared_data / "t6.obj")


def test_nefertiti_odd_whitespace(shared_data):
    m = load_mesh(shared_data / "nefertiti.off")
    assert (len(m.V), len(m.F)) == (4565, 8992)
    assert len(m.boundary_loops) == 1 and len(m.boundary_loops[0]) == m.boundary_vertex.sum()
    assert not m.intake["flipped_to_tool"]


def test_inspired_mesh_flipped_toward_tool(shared_data):
    raw = trimesh.load(shared_data / "inspired_mesh.obj", process=False, force="mesh")
    m = load_mesh(shared_data / "inspired_mesh.obj")
    assert m.intake["flipped_to_tool"]
    assert np.array_equal(m.F, np.asarray(raw.faces)[:, ::-1])
    assert (m.face_areas * m.face_normals[:, 2]).sum() > 0.9 * m.area_mm2
    assert (m.vertex_normals.sum(axis=0) @ [0, 0, 1]) > 0


def test_molar_binary_stl(shared_data):
    m = load_mesh(shared_data / "19.stl")
    assert (len(m.V), len(m.F)) == (20353, 40448)
    assert m.intake["format"] == "stl-binary" and m.intake["welded"] == 3 * 40448 - 20353
    assert len(m.boundary_loops) == 1
    assert np.allclose(m.bbox_mm, [11.07, 11.18, 7.39], atol=0.01)


@pytest.mark.parametrize("name, side", [("camelhead.off", "+z"), ("beetle.off", "+z"),
                                        ("beetle.off", "-z"), ("camelhead.off", "+x")])
def test_wrapped_surfaces_oriented_outward(shared_data, name, side):
    # Nearly closed (camel: open at the neck; beetle: windows and wheel arches): the signed
    # shadow on XY nearly cancels, so intake machines the outside whatever the tool side.
    m = load_mesh(shared_data / name, tool_side=side)
    assert m.intake["orientation"] == "outward"
    P = m.V - m.V.mean(axis=0)
    vol = np.einsum("ij,ij->i", P[m.F[:, 0]], np.cross(P[m.F[:, 1]], P[m.F[:, 2]])).sum()
    assert vol > 0


# ----------------------------------------------------------------------------- defects


@pytest.mark.parametrize("name, content, pattern", [
    ("empty.stl", b"", "empty file"),
    ("blank.obj", b"  \n\n", "empty file"),
    ("garbage.stl", b"\x00\x01garbage" * 3, "not a valid STL"),
    ("garbage.ply", b"this is not a ply", "cannot parse PLY"),
    ("cut.stl", b"solid t\nfacet normal 0 0 1\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n",
     "truncated ASCII STL"),
    ("verts.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("text.obj", b"hello world\n", "no faces"),
    ("nan.obj", b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite"),
    ("inf.off", b"OFF\n3 1 0\n0 0 0\ninf 0 0\n0 1 0\n3 0 1 2\n", "NaN or infinite"),
    ("range.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", ""),
    ("mesh.xyz", b"1 2 3\n", "unknown mesh format"),
    ("noext", b"1 2 3\n", "unknown mesh format"),
])
def test_bad_files_one_line_naming_file(tmp_path, name, content, pattern):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(MeshError) as ei:
        load_mesh(p)
    msg = str(ei.value)
    assert msg.startswith(f"{name}: ") and "\n" not in msg
    assert pattern in msg


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match=r"^nothere\.stl: file not found"):
        load_mesh(tmp_path / "nothere.stl")
    # A missing path is missing whatever its name says (a mistyped directory, no extension).
    with pytest.raises(MeshError, match=r"^parts: file not found"):
        load_mesh(tmp_path / "parts")
    with pytest.raises(MeshError, match=r"^d: not a regular file"):
        (tmp_path / "d").mkdir()
        load_mesh(tmp_path / "d")


def test_closed_stdout_ends_quietly(monkeypatch, capsys):
    """`ofdpath ... | head`: a reader that goes away is not an internal error."""
    class Gone:
        def write(self, s):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

    monkeypatch.setattr("sys.stdout", Gone())
    rc = cli.main(["detect-bench", "--samples", "1", "--sigma", "0.2", "--size", "32"])
    assert rc == 141
    assert "internal error" not in capsys.readouterr().err


def test_truncated_binary_stl(tmp_path):
    V, F = _wave()
    p = tmp_path / "t.stl"
    _soup_stl(p, V, F)
    data = p.read_bytes()
    p.write_bytes(data[:-30])
    with pytest.raises(MeshError, match=r"^t\.stl: truncated binary STL"):
        load_mesh(p)


def test_binary_and_ascii_stl_round_trip(tmp_path):
    V, F = _wave()
    ref = from_arrays(V, F)
    for ascii in (False, True):
        p = tmp_path / f"w{int(ascii)}.stl"
        _soup_stl(p, V, F, ascii=ascii)
        m = load_mesh(p)
        assert m.intake["format"] == ("stl-ascii" if ascii else "stl-binary")
        assert m.intake["welded"] == 3 * len(F) - len(V)
        assert len(m.V) == len(V) and len(m.F) == len(F)
        assert np.allclose(m.V[m.F], ref.V[ref.F], atol=1e-5)  # float32 in binary STL
        assert len(m.boundary_loops) == 1


def test_ply_and_obj_quads(tmp_path):
    V, F = _wave(9, 7)
    p = tmp_path / "w.ply"
    trimesh.Trimesh(V, F, process=False).export(p)
    m = load_mesh(p)
    assert len(m.V) == len(V) and np.array_equal(m.F, F)
    # OBJ with one quad per grid cell: split into two triangles each.
    nx, ny = 5, 4
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1))
    a = (j * nx + i).ravel() + 1
    quads = np.column_stack([a, a + 1, a + nx + 1, a + nx])
    Vg = np.column_stack([np.tile(np.arange(nx), ny), np.repeat(np.arange(ny), nx),
                          np.zeros(nx * ny)]).astype(float)
    text = "".join(f"v {x} {y} {z}\n" for x, y, z in Vg)
    text += "".join(f"f {q[0]} {q[1]} {q[2]} {q[3]}\n" for q in quads)
    po = tmp_path / "q.obj"
    po.write_text(text)
    mq = load_mesh(po)
    assert len(mq.F) == 2 * len(quads)
    assert np.isclose(mq.area_mm2, (nx - 1) * (ny - 1))
    assert np.all(mq.face_normals[:, 2] > 0.999)


def test_weld_tolerance_is_tiny_and_relative():
    # Two strips side by side whose shared column is stored twice; the copy is moved by d.
    V, F = surfaces.height_field(lambda x, y: 0 * x, (0, 1000), (0, 500), 4, 3)
    cut = V[1, 0]                                           # x = 333.33
    left = F[V[F].mean(axis=1)[:, 0] < cut]
    right = F[V[F].mean(axis=1)[:, 0] > cut]
    mid = np.flatnonzero(V[:, 0] == cut)
    for d, merged in [(0.0, True), (1e-8 * 1000, True), (1e-4 * 1000, False)]:
        V2 = np.r_[V, V[mid] + [d, 0, 0]]
        remap = np.arange(len(V))
        remap[mid] = len(V) + np.arange(len(mid))
        F2 = np.r_[left, remap[right]]
        if merged:
            m = from_arrays(V2, F2)
            assert m.intake["welded"] == len(mid) and len(m.boundary_loops) == 1
        else:
            with pytest.raises(MeshError, match="2 separate components"):
                from_arrays(V2, F2)


def test_degenerate_and_duplicate_faces_dropped():
    V, F = _wave(6, 5)
    extra = np.array([[0, 0, 1], [3, 3, 3]])               # repeated indices
    dup = np.r_[F[:3], F[4:5, [1, 2, 0]], F[5:6, ::-1]]    # same, rotated, reversed
    m = from_arrays(V, np.r_[F, extra, dup])
    assert m.intake["dropped_degenerate"] == 2
    assert m.intake["dropped_duplicate"] == 5
    assert len(m.F) == len(F)
    assert np.isclose(m.area_mm2, from_arrays(V, F).area_mm2)


def test_collinear_sliver_dropped():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], float)
    F = np.array([[0, 1, 2], [0, 3, 1]])                   # second face has zero area
    m = from_arrays(V, F)
    assert m.intake["dropped_degenerate"] == 1 and len(m.F) == 1 and len(m.V) == 3


def test_nan_and_shape_errors_from_arrays():
    V, F = _wave(4, 4)
    V2 = V.copy()
    V2[3, 1] = np.nan
    with pytest.raises(MeshError, match=r"^part: 1 vertices with NaN"):
        from_arrays(V2, F, name="part")
    with pytest.raises(MeshError, match="no faces"):
        from_arrays(V, np.zeros((0, 3), int))
    with pytest.raises(MeshError, match="shape"):
        from_arrays(V[:, :2], F)
    with pytest.raises(MeshError, match="out of range"):
        from_arrays(V, F + 100)


def test_units_scale_fit():
    V, F = _wave()
    base = from_arrays(V, F)
    inch = from_arrays(V, F, units="inch")
    assert np.allclose(inch.V, 25.4 * base.V) and inch.intake["scale"] == 25.4
    assert np.allclose(from_arrays(V, F, units="m", scale=0.01).V, 10 * base.V)
    with pytest.raises(MeshError, match="larger than the 2000 mm"):
        from_arrays(V, F, units="m", scale=0.5)          # 20 m: no table holds it
    fit = from_arrays(V, F, fit_mm=120.0, units="inch", scale=3.0)   # --fit overrides
    assert np.isclose(fit.bbox_mm.max(), 120.0)
    assert np.allclose(fit.V / fit.intake["scale"], base.V)


@pytest.mark.parametrize("kw, opt", [
    ({"units": "ft"}, "--units"), ({"scale": 0}, "--scale"), ({"scale": float("nan")}, "--scale"),
    ({"fit_mm": -1}, "--fit"), ({"tool_side": "z"}, "--tool-side"),
])
def test_bad_options(kw, opt):
    V, F = _wave(4, 4)
    with pytest.raises(ConfigError, match=f"^{opt}:"):
        from_arrays(V, F, **kw)


@pytest.mark.parametrize("side, axis, sign", [("+z", 2, 1), ("-z", 2, -1), ("+x", 0, 1),
                                              ("-x", 0, -1), ("+y", 1, 1), ("-y", 1, -1)])
def test_tool_side_rotation(side, axis, sign):
    # A wavy sheet that faces +side in file coordinates becomes a sheet facing +Z.
    V, F = _wave()
    perm = {2: [0, 1, 2], 0: [2, 1, 0], 1: [0, 2, 1]}[axis]
    Vf = V[:, perm] * 1.0
    Vf[:, axis] *= sign
    m = from_arrays(Vf, F, tool_side=side)
    R = np.array(m.intake["rotation"])
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    d = np.zeros(3)
    d[axis] = sign
    assert np.allclose(R @ d, [0, 0, 1])
    assert np.allclose(m.V, Vf @ R.T)
    assert (m.face_areas * m.face_normals[:, 2]).sum() > 0.9 * m.area_mm2
    assert np.isclose(m.bbox_mm[2], np.ptp(V[:, 2]))


def test_tool_side_minus_z_turns_bowl_over():
    V, F = surfaces.sphere_cap(20.0, 40.0, 10)             # dome facing +z
    m = from_arrays(V, F, tool_side="-z")
    # Seen from below, the dome is a bowl: its rim is now above its pole.
    assert m.intake["flipped_to_tool"]
    rim = m.boundary_loops[0]
    assert m.V[rim, 2].min() > m.V[0, 2]
    assert np.all(m.vertex_normals[:, 2] > 0)


def test_edge_on_refused():
    V, F = _wave()
    wall = V[:, [0, 2, 1]] * [1, 0.01, 1]                  # nearly the x-z plane: edge-on from +z
    with pytest.raises(MeshError, match=r"^wall: surface is seen edge-on from the tool side \+z"):
        from_arrays(wall, F, name="wall")
    assert len(from_arrays(wall, F, tool_side="+y").F) == len(F)


def test_components_error_or_largest():
    V, F = _wave(8, 8)
    V2, F2 = _wave(4, 4)
    VV = np.r_[V, V2 + [100, 0, 0]]
    FF = np.r_[F, F2 + len(V)]
    with pytest.raises(MeshError, match=r"^two: 2 separate components.*--largest-component"):
        from_arrays(VV, FF, name="two")
    m = from_arrays(VV, FF, largest_component=True)
    assert m.intake["components_dropped"] == 1 and m.intake["components_in"] == 2
    assert len(m.F) == len(F) and m.V[:, 0].max() < 100


def test_file_pinch_vertex_refused():
    # Two cells of a 2 x 2 grid that touch only at the centre vertex: a bow-tie.
    V = np.array([[x, y, 0.0] for y in range(3) for x in range(3)])
    F = np.array([[0, 1, 4], [0, 4, 3], [4, 5, 8], [4, 8, 7]])
    with pytest.raises(MeshError, match=r"^bow: not a manifold surface: 1 pinch vertices"):
        from_arrays(V, F, name="bow")


def test_non_manifold_edge_refused():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0.5, 0.5, 1.0]], float)
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(MeshError, match="1 edges shared by more than 2 faces"):
        from_arrays(V, F)


def test_mobius_refused():
    n = 24
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = []
    for s in (-1.0, 1.0):
        ring.append(np.column_stack([(10 + s * np.cos(t / 2)) * np.cos(t),
                                     (10 + s * np.cos(t / 2)) * np.sin(t), s * np.sin(t / 2)]))
    V = np.r_[ring[0], ring[1]]
    i = np.arange(n)
    j = (i + 1) % n
    F = np.r_[np.column_stack([i, j, n + i]), np.column_stack([j, n + j, n + i])]
    # The last quad joins the strip with a half twist.
    F[n - 1] = [n - 1, n + 0, 2 * n - 1]
    F[2 * n - 1] = [n + 0, 0, 2 * n - 1]
    with pytest.raises(MeshError, match="non-orientable"):
        from_arrays(V, F)


@settings(max_examples=25, deadline=None)
@given(st.integers(3, 12), st.integers(3, 12), st.integers(0, 2**31 - 1))
def test_soup_weld_and_random_flips_restore_the_surface(nx, ny, seed):
    V, F = surfaces.height_field(lambda x, y: 0.3 * x * y - x ** 2, (0, 3), (0, 2), nx, ny)
    rng = np.random.default_rng(seed)
    flip = rng.random(len(F)) < 0.4
    Fs = F.copy()
    Fs[flip] = Fs[flip][:, ::-1]
    order = rng.permutation(len(F))
    soup_V = V[Fs[order]].reshape(-1, 3)
    soup_F = np.arange(len(soup_V)).reshape(-1, 3)
    m = from_arrays(soup_V, soup_F)
    assert len(m.V) == len(V) and len(m.F) == len(F)
    assert np.all(m.face_normals[:, 2] > 0)                 # every face toward +Z
    k = int(flip.sum())
    assert m.intake["winding_flipped_faces"] == min(k, len(F) - k)  # the cheaper colouring
    assert np.isclose(m.area_mm2, from_arrays(V, F).area_mm2)
    assert len(m.boundary_loops) == 1 and len(m.boundary_loops[0]) == 2 * (nx + ny) - 4


def test_boundary_loops_ordered_outer_ccw_and_hole():
    V, F = surfaces.height_field(lambda x, y: 0 * x, (0, 10), (0, 10), 11, 11)
    c = V[F].mean(axis=1)
    hole = (np.abs(c[:, 0] - 5) < 2) & (np.abs(c[:, 1] - 5) < 2)
    m = from_arrays(V, F[~hole])
    outer, inner = m.boundary_loops
    assert len(outer) == 40 and len(inner) == 16
    edges = {tuple(e) for e in m.edges_unique}
    for lp in (outer, inner):
        nxt = np.roll(lp, -1)
        assert all((min(a, b), max(a, b)) in edges for a, b in zip(lp, nxt))
    # Along the faces' half-edges: counter-clockwise outside, clockwise around the hole.
    assert _signed_area_xy(m.V[outer]) > 0 and _signed_area_xy(m.V[inner]) < 0
    assert m.boundary_vertex.sum() == 56
    filled = from_arrays(V, F[~hole], fill_holes=True)
    assert len(filled.boundary_loops) == 1 and filled.intake["holes_filled"] == 1
    assert np.isclose(filled.area_mm2, 100.0)
    assert np.all(filled.face_normals[:, 2] > 0.999)


def test_flip_to_tool_keeps_topology_consistent():
    # Intake reverses the half-edge topology instead of rebuilding it: compare with a rebuild.
    V, F = _wave()
    c = V[F].mean(axis=1)
    hole = (np.hypot(c[:, 0] - 20, c[:, 1] - 15) < 5) | (np.hypot(c[:, 0] - 8, c[:, 1] - 8) < 4)
    m = from_arrays(V, F[~hole][:, ::-1])
    assert m.intake["flipped_to_tool"]
    fresh = Mesh(m.V, m.F)
    assert len(m.boundary_loops) == len(fresh.boundary_loops) > 1
    for a, b in zip(m.boundary_loops, fresh.boundary_loops):
        assert np.array_equal(a, b)
    assert np.allclose(m.face_normals, fresh.face_normals)
    assert np.allclose(m.vertex_normals, fresh.vertex_normals)


def test_clean_arrays_pass_through_unchanged():
    # Stages downstream index the caller's arrays (e.g. SurfaceMap(V, F, V[:, :2])).
    V, F = surfaces.demo_surface(31)
    m = from_arrays(V, F)
    assert np.array_equal(m.V, V) and np.array_equal(m.F, F)
    assert m.intake["welded"] == 0 and m.intake["winding_flipped_faces"] == 0
    assert m.intake["dropped_degenerate"] == 0 and m.intake["dropped_duplicate"] == 0


def test_properties_of_a_cap():
    V, F = surfaces.sphere_cap(20.0, 50.0, 16)
    m = from_arrays(V, F)
    assert np.allclose(np.linalg.norm(m.vertex_normals, axis=1), 1.0, atol=1e-12)
    assert np.allclose(np.linalg.norm(m.face_normals, axis=1), 1.0, atol=1e-12)
    # Area-weighted vertex normals of a sphere point along the radius.
    radial = m.V / np.linalg.norm(m.V, axis=1, keepdims=True)
    inner = ~m.boundary_vertex
    assert np.all(np.einsum("ij,ij->i", m.vertex_normals[inner], radial[inner]) > 0.999)
    cap_area = 2 * np.pi * 20.0 ** 2 * (1 - np.cos(np.radians(50.0)))
    assert abs(m.area_mm2 - cap_area) / cap_area < 0.01
    assert np.allclose(m.bbox_mm, np.ptp(m.V, axis=0))


def test_place_on_table_and_write_stl(tmp_path):
    V, F = _wave()
    m = from_arrays(V + [5, -3, 7], F)
    t = place_on_table(m)
    lo, hi = t.V.min(axis=0), t.V.max(axis=0)
    assert np.allclose([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], 0.0)
    assert np.allclose(t.V - m.V, t.intake["translation_mm"])
    assert place_on_table(m, "as-is") is m
    with pytest.raises(ConfigError, match="--origin"):
        place_on_table(m, "centre")
    p = tmp_path / "surface.stl"
    write_stl(t, p)
    assert p.stat().st_size == 84 + 50 * len(t.F)
    n = struct.unpack("<I", p.read_bytes()[80:84])[0]
    assert n == len(t.F)
    back = load_mesh(p)
    assert np.allclose(back.V[back.F], t.V[t.F], atol=1e-5) and not back.intake["flipped_to_tool"]


def test_inspect_report_keys():
    V, F = _wave()
    rep = inspect_report(from_arrays(V, F))
    assert list(rep) == ["vertices", "faces", "boundary_loops", "components", "manifold",
                         "bbox_mm", "area_mm2", "curvature", "flatten"]
    assert set(rep["curvature"]) == {"k1_p50", "k2_p50", "abs_max"}
    assert set(rep["flatten"]) == {"method", "flipped", "angle_distortion_p95"}
    assert rep["vertices"] == len(V) and rep["boundary_loops"] == 1 and rep["manifold"] is True


def test_doctests():
    assert doctest.testmod(ofdpath.surface.intake).failed == 0
