"""Face selections of a part: file indices, OBJ groups, PLY face properties, a containment
polygon, fixture faces; the design surface of a selection."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ofdpath.errors import ConfigError, MeshError
from ofdpath.surface.builtin import sphere_cap
from ofdpath.surface.intake import from_arrays, load_mesh, place_on_table
from ofdpath.surface.select import (faces_in_polygon, file_faces, fixture_faces,
                                    obj_group_faces, ply_property_faces, read_face_list,
                                    read_polygon, select_faces, submesh, transform)


def _grid(n=10, size=10.0):
    xs = np.linspace(0, size, n + 1)
    X, Y = np.meshgrid(xs, xs)
    V = np.column_stack([X.ravel(), Y.ravel(), 0.1 * X.ravel()])
    F = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            F += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return V, np.asarray(F)


def _write_off(path, V, F):
    lines = ["OFF", f"{len(V)} {len(F)} 0"] + [" ".join(map(repr, map(float, v))) for v in V]
    lines += [f"3 {a} {b} {c}" for a, b, c in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_face_list_lines_and_json(tmp_path):
    a = tmp_path / "a.txt"
    a.write_text("# faces\n3\n\n 7 \n1  # a comment\n")
    assert read_face_list(str(a)).tolist() == [3, 7, 1]
    b = tmp_path / "b.json"
    b.write_text("[4, 0, 2]")
    assert read_face_list(str(b)).tolist() == [4, 0, 2]


@pytest.mark.parametrize("text, what", [("", "no face index"), ("1\nx\n", "line 2"),
                                        ("[1, 2.5]", "JSON list of integers"),
                                        ("[1, 2", "not a JSON list")])
def test_face_list_errors_name_the_file(tmp_path, text, what):
    p = tmp_path / "f.txt"
    p.write_text(text)
    with pytest.raises(ConfigError, match=what) as e:
        read_face_list(str(p))
    assert str(p) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("data, what", [([[0, 0], [1, 1]], "at least 3"),
                                        ([[0, 0], [1, 1], [2, 2]], "no area"),
                                        ({"points": []}, "at least 3")])
def test_polygon_errors(tmp_path, data, what):
    p = tmp_path / "p.json"
    p.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=what):
        read_polygon(str(p))


def test_polygon_selects_the_faces_whose_centroid_is_inside():
    V, F = _grid()
    part = from_arrays(V, F)
    # A square of 4 x 4 cells (1 mm each) holds the 32 triangles of those cells, and a
    # non-convex L of three cells 6 triangles.
    sq = np.array([[2.0, 2.0], [6.0, 2.0], [6.0, 6.0], [2.0, 6.0]])
    got = faces_in_polygon(part, sq)
    c = part.V[part.F[got]].mean(axis=1)
    assert len(got) == 32 and (c[:, :2] > 2).all() and (c[:, :2] < 6).all()
    L = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    assert len(faces_in_polygon(part, L)) == 6


def test_file_indices_map_through_scale_rotation_and_placement(tmp_path):
    V, F = _grid(6)
    path = _write_off(tmp_path / "g.off", V, F)
    part = place_on_table(load_mesh(path, fit_mm=50.0, tool_side="-z"))
    idx = np.array([0, 5, 17, 40])
    got = file_faces(part, idx)
    assert len(got) == 4
    want = np.sort(transform(part, V[F[idx]].mean(axis=1)), axis=0)
    have = np.sort(part.V[part.F[got]].mean(axis=1), axis=0)
    assert np.allclose(want, have, atol=1e-9)
    with pytest.raises(ConfigError, match=r"face index 72 out of range 0\.\.71"):
        file_faces(part, np.array([3, 72]))


def test_obj_group_and_ply_property(tmp_path):
    V, F = _grid(4)
    top = np.arange(len(F)) >= 16
    obj = ["o part"] + [f"v {x} {y} {z}" for x, y, z in V] + ["g bottom"]
    obj += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F[~top]] + ["g top"]
    obj += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F[top]]
    p = tmp_path / "g.obj"
    p.write_text("\n".join(obj) + "\n")
    part = load_mesh(p)
    sel = obj_group_faces(part, "top")
    assert len(sel) == int(top.sum())
    assert np.allclose(np.sort(part.V[part.F[sel]].mean(axis=1), axis=0),
                       np.sort(V[F[top]].mean(axis=1), axis=0))
    with pytest.raises(ConfigError, match="no group or object 'side'"):
        obj_group_faces(part, "side")

    ply = ["ply", "format ascii 1.0", f"element vertex {len(V)}", "property float x",
           "property float y", "property float z", f"element face {len(F)}",
           "property list uchar int vertex_indices", "property uchar label", "end_header"]
    ply += [f"{x} {y} {z}" for x, y, z in V]
    ply += [f"3 {a} {b} {c} {int(t)}" for (a, b, c), t in zip(F, top)]
    q = tmp_path / "g.ply"
    q.write_text("\n".join(ply) + "\n")
    part = load_mesh(q)
    assert len(ply_property_faces(part, "label=1")) == int(top.sum())
    assert len(ply_property_faces(part, "label=0")) == int((~top).sum())
    with pytest.raises(ConfigError, match="no face property 'colour'"):
        ply_property_faces(part, "colour=3")
    with pytest.raises(ConfigError, match="no face of g.ply has label = 7"):
        ply_property_faces(part, "label=7")


def test_fixture_band_and_empty_selection(tmp_path):
    V, F = _grid()
    part = from_arrays(V, F)      # z = 0.1 x: 0 .. 1 mm
    low = fixture_faces(part, 0.5)
    zmax = part.V[part.F[low]][:, :, 2].max(axis=1)
    assert len(low) and (zmax < 0.5).all()
    rest = np.setdiff1d(np.arange(len(F)), low)
    assert (part.V[part.F[rest]][:, :, 2].max(axis=1) >= 0.5).all()
    sel = select_faces(part, fixture_z_mm=0.5)
    assert np.array_equal(sel.faces, rest) and np.array_equal(sel.excluded, low)
    with pytest.raises(ConfigError, match="leaves no face to finish"):
        select_faces(part, fixture_z_mm=5.0)
    with pytest.raises(ConfigError, match="--fixture-z: must be"):
        select_faces(part, fixture_z_mm=-1.0)


def test_submesh_keeps_the_parts_winding_and_refuses_pieces():
    V, F = sphere_cap(radius=20.0, half_angle_deg=60.0, n_rings=16)
    part = from_arrays(V, F)
    fn = part.face_normals
    down = np.flatnonzero(fn[:, 2] < 0.9)       # the outer ring, away from the pole
    sub = submesh(part, down)
    c_sub = sub.V[sub.F].mean(axis=1)
    c_part = part.V[part.F[down]].mean(axis=1)
    order_s, order_p = np.lexsort(c_sub.T), np.lexsort(c_part.T)
    assert np.allclose(c_sub[order_s], c_part[order_p])
    assert np.allclose(sub.face_normals[order_s], fn[down][order_p], atol=1e-12)
    # Two separate pieces: refused unless the largest is kept.
    x = part.V[part.F].mean(axis=1)[:, 0]
    span = np.ptp(x)
    two = np.flatnonzero(np.abs(x) > 0.3 * span)
    with pytest.raises(MeshError, match="2 separate components"):
        submesh(part, two)
    assert len(submesh(part, two, largest_component=True).F) < len(two)
