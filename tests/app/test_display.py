"""Meshes reduced for display (report/display.py) and the plots that draw them."""

from __future__ import annotations

import numpy as np
import pytest

from ofdpath.geom import face_cross, unit
from ofdpath.report import display
from ofdpath.surface.builtin import grid_faces


def wavy(n: int = 300, size: float = 50.0):
    """A height field of 2 (n - 1)^2 triangles over [-size, size]^2 and its UV layout."""
    x, y = np.meshgrid(np.linspace(-size, size, n), np.linspace(-size, size, n))
    z = 6 * np.sin(x / 9) * np.cos(y / 13)
    V = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    return V, grid_faces(n, n), (V[:, :2] + size) / (2 * size)


def height(P):
    return 6 * np.sin(P[:, 0] / 9) * np.cos(P[:, 1] / 13)


def test_a_small_mesh_is_drawn_as_it_is():
    V, F, _ = wavy(20)
    w = np.arange(len(V), dtype=float)
    Vr, Fr, (wr,) = display.reduce_mesh(V, F, len(F), w)
    assert Vr is V and Fr is F and np.array_equal(wr, w)


def test_reduction_keeps_the_box_and_the_shape_of_the_surface():
    V, F, _ = wavy()
    Vr, Fr, (zr,) = display.reduce_mesh(V, F, 20000, V[:, 2])
    assert len(Fr) <= 20000 and len(Fr) > 20000 / 3        # a surface, not a handful of faces
    assert Fr.min() == 0 and Fr.max() == len(Vr) - 1          # every cluster drawn is used
    # The box: inside the mesh's, and within about a cell (100 / sqrt(10000) = 1 mm) of it.
    lo, hi = V.min(axis=0), V.max(axis=0)
    assert (Vr.min(axis=0) >= lo - 1e-9).all() and (Vr.max(axis=0) <= hi + 1e-9).all()
    assert np.abs(Vr.min(axis=0) - lo).max() < 1.5 and np.abs(Vr.max(axis=0) - hi).max() < 1.5
    # The faces: near the surface, the same area, the same side up (the winding is kept),
    # no sliver standing on edge.
    assert np.abs(Vr[:, 2] - height(Vr)).max() < 0.1
    area = 0.5 * np.linalg.norm(face_cross(V, F), axis=1).sum()
    nr = face_cross(Vr, Fr)
    assert 0.5 * np.linalg.norm(nr, axis=1).sum() == pytest.approx(area, rel=0.03)
    assert (unit(nr)[:, 2] > 0.5).mean() > 0.99
    # A per-vertex value is each cluster's mean: z of the mean vertex for z.
    assert np.allclose(zr, Vr[:, 2])


def test_uv_reduction_tiles_the_layout():
    V, F, uv = wavy()
    uvr, Fr, _ = display.reduce_mesh(uv, F, 20000)
    e1, e2 = uvr[Fr[:, 1]] - uvr[Fr[:, 0]], uvr[Fr[:, 2]] - uvr[Fr[:, 0]]
    signed = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert len(Fr) <= 20000
    assert np.abs(signed).sum() == pytest.approx(1.0, rel=0.03)     # the unit square, once
    assert (signed > 0).mean() > 0.99


def test_dense_cluster_numbers_are_the_sorted_cells():
    # The bincount numbering and np.unique's agree (the display of report.html depends on it).
    rng = np.random.default_rng(7)
    P = rng.uniform(0, 10, (5000, 3))
    lab = display.cell_labels(P, P.min(axis=0), 0.7)
    key = np.floor((P - P.min(axis=0)) / 0.7).astype(np.int64)
    dims = key.max(axis=0) + 1
    flat = key[:, 0] + dims[0] * (key[:, 1] + dims[1] * key[:, 2])
    assert np.array_equal(lab, np.unique(flat, return_inverse=True)[1].ravel())


def test_large_mesh_plots_draw_the_whole_surface(tmp_path):
    import matplotlib.image as mpimg

    from ofdpath.report.plot_field import MAX_MAP_FACES, plot_strip_width
    from ofdpath.report.plot_mesh import MAX_FACES, plot_mesh

    V, F, uv = wavy(260)
    assert len(F) > max(MAX_FACES, MAX_MAP_FACES)
    plot_mesh(V, F, tmp_path / "mesh.png", uv=uv, loops=[np.arange(260)])
    w = 0.5 + 0.01 * V[:, 2]
    w[:3] = np.inf                                          # where the tool does not fit
    feed = type("Feed", (), {"w_mm": w, "mode": "test"})()
    plot_strip_width(V, F, feed, tmp_path / "strip.png", loops=[np.arange(260)])
    for name in ("mesh.png", "strip.png"):
        img = mpimg.imread(tmp_path / name)
        assert img.shape[0] > 200 and img[..., :3].std() > 0.05


def test_pinned_outline_stays_on_the_outline():
    # Pinning the boundary vertices: the clusters on the outline sit on it, so the layout's
    # box is the mesh's and its area the full square's (an unpinned outline lies inside).
    V, F, uv = wavy()
    n = 300
    ij = np.arange(n * n).reshape(n, n)
    rim = np.unique(np.concatenate([ij[0], ij[-1], ij[:, 0], ij[:, -1]]))

    def area(P, Fr):
        e1, e2 = P[Fr[:, 1]] - P[Fr[:, 0]], P[Fr[:, 2]] - P[Fr[:, 0]]
        return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()

    free, Ff, _ = display.reduce_mesh(uv, F, 5000)
    held, Fh, (zh,) = display.reduce_mesh(uv, F, 5000, V[:, 2], pin=rim)
    assert np.array_equal(Fh, Ff)                       # the same clusters and triangles
    assert np.allclose(held.min(axis=0), 0.0, atol=1e-12)
    assert np.allclose(held.max(axis=0), 1.0, atol=1e-12)
    assert abs(area(held, Fh) - 1.0) < 0.5 * abs(area(free, Ff) - 1.0)
    on = (np.isclose(held, 0.0) | np.isclose(held, 1.0)).any(axis=1)
    assert on.sum() > 4 * 30                            # the outline's clusters, all on it
    assert np.abs(zh - 6 * np.sin((held[:, 0] * 100 - 50) / 9)
                  * np.cos((held[:, 1] * 100 - 50) / 13)).max() < 0.5


def test_track_runs_cover_every_cutting_move_once():
    # tracks.png draws one polyline per run of cutting moves along a track: together the
    # runs hold every cutting move (point i - 1 to i with link[i] == 0) and nothing else.
    from ofdpath.report.plot_tracks import track_runs

    link = np.array([2, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 0], np.int8)
    track = np.array([0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 3, 3])      # 3 starts within a run of cuts
    cut = np.flatnonzero(link[1:] == 0) + 1
    runs = track_runs(cut, track)
    moves = {(int(r[j]), int(r[j + 1])) for r in runs for j in range(len(r) - 1)}
    assert moves == {(int(i) - 1, int(i)) for i in cut}
    # Each run one track's colour: the track of the points its moves arrive at.
    assert all(len(set(track[r[1:]].tolist())) == 1 for r in runs)
    assert [r.tolist() for r in runs] == [[0, 1, 2], [3, 4, 5, 6], [7, 8, 9], [9, 10, 11]]
