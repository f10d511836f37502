"""Orientation field: push-forward through the Jacobians, doubled-angle rasterisation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from ofdpath.cli import main
from ofdpath.config import MAX_FIELD_SIZE, ToolConfig
from ofdpath.errors import ConfigError, FieldError
from ofdpath.field.fieldfile import load_field, save_field
from ofdpath.field.ofd import optimal_feed
from ofdpath.field.raster import (OrientationField, doubled_angle, grid_for, push_corners,
                                  rasterise, save)
from ofdpath.surface.builtin import cylinder_patch, plane
from ofdpath.surface.curvature import principal_curvature
from ofdpath.surface.harmonic import harmonic
from ofdpath.surface.intake import from_arrays
from ofdpath.surface.locate import SurfaceMap
from ofdpath.surface.read import write_stl



@dataclass(frozen=True)
class Feed:
    f: np.ndarray
    confidence: np.ndarray


def affine(theta_deg=35.0, sx=1.7, sy=0.6):
    t = np.radians(theta_deg)
    Rm = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return Rm @ np.diag([sx, sy]), np.array([3.0, -2.0])


def planar_map(n=21):
    V, F = plane(size=20.0, n=n)
    A, b = affine()
    return SurfaceMap(V, F, V[:, :2] @ A.T + b), A


def test_push_forward_is_the_affine_image():
    smap, A = planar_map()
    rng = np.random.default_rng(0)
    ang = rng.uniform(0, np.pi, len(smap.V))
    f = np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)])
    g = push_corners(smap, f)                                  # (m, 3, 2)
    ref = f[smap.F][..., :2] @ A.T
    np.testing.assert_allclose(g, ref, atol=1e-9)


def test_constant_field_rasterises_to_known_orientation():
    smap, A = planar_map()
    f0 = np.array([np.cos(0.4), np.sin(0.4), 0.0])
    n = len(smap.V)
    feed = Feed(np.tile(f0, (n, 1)), np.full(n, 0.3))
    of = rasterise(smap, feed, size=64)
    assert isinstance(of, OrientationField)
    assert max(of.vx.shape) == 64 and of.mask.sum() > 0.2 * of.mask.size
    g = A @ f0[:2]
    th = np.arctan2(g[1], g[0])
    z = of.doubled()[of.mask]
    np.testing.assert_allclose(z, np.exp(2j * th), atol=1e-6)
    np.testing.assert_allclose(of.weight[of.mask], 0.3, atol=1e-9)
    assert np.all(of.vx[~of.mask] == 0) and np.all(of.weight[~of.mask] == 0)
    np.testing.assert_allclose(np.hypot(of.vx, of.vy)[of.mask], 1.0, atol=1e-12)


def test_mask_matches_domain_and_cells_are_square():
    smap, A = planar_map()
    of = rasterise(smap, Feed(np.tile([1.0, 0, 0], (len(smap.V), 1)), np.ones(len(smap.V))),
                   size=80)
    du, dv = of.cell_size
    assert du == pytest.approx(dv, rel=1e-12)
    H, W = of.vx.shape
    ii, jj = np.nonzero(np.ones((H, W), bool))
    uv = of.cell_to_uv(np.column_stack([jj, ii]).astype(float))
    # Inside the image of the square [-10, 10]^2 under the affine map?
    b = affine()[1]
    xy = np.linalg.solve(A, (uv - b).T).T
    inside = np.all(np.abs(xy) < 10 - 1e-9, axis=1)
    strict = np.all(np.abs(xy) < 10 - 1.5 * du, axis=1)
    m = of.mask[ii, jj]
    assert np.all(m[strict]) and not np.any(m[~inside])
    np.testing.assert_allclose(of.uv_to_cell(uv), np.column_stack([jj, ii]), atol=1e-9)


def test_sign_flips_do_not_change_the_field():
    smap, _ = planar_map()
    n = len(smap.V)
    rng = np.random.default_rng(3)
    ang = 0.02 * smap.V[:, 0] + 0.01 * smap.V[:, 1] ** 2 / 10
    f = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n)])
    conf = rng.uniform(0.1, 1.0, n)
    sign = rng.choice([-1.0, 1.0], n)
    a = rasterise(smap, Feed(f, conf), size=48)
    b = rasterise(smap, Feed(f * sign[:, None], conf), size=48)
    np.testing.assert_allclose(a.doubled(), b.doubled(), atol=1e-12)
    np.testing.assert_allclose(a.weight, b.weight, atol=1e-12)
    np.testing.assert_array_equal(a.mask, b.mask)


def test_opposing_corners_lose_weight():
    # Orthogonal directions at alternating vertices cancel in the doubled representation.
    smap, _ = planar_map(n=11)
    n = len(smap.V)
    odd = (np.arange(n) % 2).astype(bool)
    f = np.where(odd[:, None], [[1.0, 0, 0]], [[0, 1.0, 0]])
    of = rasterise(smap, Feed(f, np.ones(n)), size=40)
    assert of.weight[of.mask].max() < 1.0 and of.weight[of.mask].min() < 0.5


def test_doubled_angle_zero_vector():
    z = doubled_angle(np.array([[0.0, 0.0], [0.0, 2.0]]))
    np.testing.assert_allclose(z, [0.0, -1.0], atol=1e-15)


def test_grid_checks_size():
    with pytest.raises(ConfigError, match="--size"):
        grid_for(np.array([[0.0, 0.0], [1.0, 1.0]]), 1)
    H, W, ext = grid_for(np.array([[0.0, 0.0], [2.0, 1.0]]), 10)
    assert (H, W) == (5, 10) and ext == pytest.approx((0.0, 2.0, 0.0, 1.0))


def test_push_corners_agrees_with_push_to_uv():
    smap, _ = planar_map(n=9)
    rng = np.random.default_rng(5)
    f = rng.normal(size=(len(smap.V), 3))
    g = push_corners(smap, f)
    m = len(smap.F)
    ref = smap.push_to_uv(np.repeat(np.arange(m), 3), f[smap.F.reshape(-1)]).reshape(m, 3, 2)
    np.testing.assert_allclose(g, ref, atol=1e-12)


def _cylinder_field(size=64):
    mesh = from_arrays(*cylinder_patch(radius=10.0, axis="x", n_around=31, n_along=41))
    curv = principal_curvature(mesh.V, mesh.F, mesh.vertex_normals)
    feed = optimal_feed(curv, tool=ToolConfig())
    flat = harmonic(mesh.V, mesh.F, mesh.boundary_loops[0], boundary="square")
    smap = SurfaceMap(mesh.V, mesh.F, flat.uv, mesh.vertex_normals, loops=mesh.boundary_loops)
    return mesh, smap, rasterise(smap, feed, size=size)


def test_cylinder_field_is_coherent_and_saves(tmp_path):
    mesh, smap, of = _cylinder_field()
    # Around a convex bar the feed is one family: strongly coherent away from the rim.
    z = of.doubled()[of.mask & (of.weight > 0)]
    assert abs(z.mean()) > 0.9
    # Pulled back to 3D, the cell orientation runs around the bar (perpendicular to X).
    H, W = of.vx.shape
    ii, jj = np.nonzero(of.mask)
    keep = (ii % 7 == 3) & (jj % 7 == 3)
    ii, jj = ii[keep], jj[keep]
    face, bary = smap.locate(of.cell_to_uv(np.column_stack([jj, ii]).astype(float)))
    d3 = smap.pull_to_3d(face, np.column_stack([of.vx[ii, jj], of.vy[ii, jj]]))
    d3 /= np.linalg.norm(d3, axis=1, keepdims=True)
    assert np.median(np.abs(d3[:, 0])) < 0.1
    p = save(of, tmp_path / "f.npz")
    vx, vy, mask = load_field(p)
    np.testing.assert_array_equal(mask, of.mask)
    np.testing.assert_allclose(vx, of.vx)
    extra = np.load(p)
    np.testing.assert_allclose(extra["extent"], of.extent)
    np.testing.assert_allclose(extra["weight"], of.weight)


@pytest.mark.slow
def test_field_command(tmp_path):
    stl = tmp_path / "bar.stl"
    write_stl(from_arrays(*cylinder_patch(radius=10.0, axis="x", n_around=21, n_along=31)), stl)
    out = tmp_path / "field.npz"
    rc = main(["field", str(stl), "-o", str(out), "--size", "48", "--out", str(tmp_path / "png"),
               "--quiet"])
    assert rc == 0 and out.exists()
    assert {p.name for p in (tmp_path / "png").iterdir() if p.name[0] != "."} == {
        "ofd_3d.png", "field_uv.png", "strip_width.png"}
    assert max(np.load(out)["vx"].shape) == 48
    assert main(["field", str(stl), "-o", str(tmp_path / "x.txt")]) == 2
    assert main(["field", str(tmp_path / "missing.stl"), "-o", str(out)]) == 2


def test_zero_confidence_gives_zero_weight_but_an_orientation():
    smap, A = planar_map(n=9)
    n = len(smap.V)
    f = np.tile([0.0, 1.0, 0.0], (n, 1))
    conf = np.zeros(n)
    of = rasterise(smap, Feed(f, conf), size=32)
    assert np.all(of.weight == 0)
    g = A @ [0.0, 1.0]
    np.testing.assert_allclose(of.doubled()[of.mask], np.exp(2j * np.arctan2(g[1], g[0])),
                               atol=1e-9)


def _npy_header(shape, descr="<f8", version=1) -> bytes:
    """A ``.npy`` header (format ``version``.0) claiming ``shape``, written by hand (no data)."""
    head = f"{{'descr': '{descr}', 'fortran_order': False, 'shape': {tuple(shape)!r}, }}"
    n = 2 if version == 1 else 4
    head += " " * (-(8 + n + len(head) + 1) % 64) + "\n"
    return (b"\x93NUMPY" + bytes([version, 0]) + len(head).to_bytes(n, "little")
            + head.encode("latin1"))


def test_a_field_file_claiming_a_huge_array_is_refused_before_loading(tmp_path, capsys):
    """A few hundred bytes whose headers claim 100000 x 100000 float64 (74.5 GiB): refused
    from the headers, in one line naming the file, before any allocation."""
    import zipfile

    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("vx.npy", _npy_header((100000, 100000)))
        zf.writestr("vy.npy", _npy_header((100000, 100000)))
    assert bomb.stat().st_size < 1000
    with pytest.raises(FieldError, match=r"bomb\.npz: 'vx' is a 100000 x 100000 array"):
        load_field(bomb)
    assert main(["detect", str(bomb)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bomb.npz" in err[0] and "larger than a field of 1024" in err[0]
    # Long and thin, or not 2-D, or the 4096 side --field-size once allowed: the side and the
    # byte count are both bounded by the largest --field-size.
    for shape, version in (((5000, 16), 1), ((10**9,), 2), ((100000, 100000), 3),
                           ((4096, 4096), 1), ((MAX_FIELD_SIZE + 1, 16), 1)):
        with zipfile.ZipFile(bomb, "w") as zf:
            zf.writestr("vx.npy", _npy_header(shape, version=version))
            zf.writestr("vy.npy", _npy_header((16, 16)))
        with pytest.raises(FieldError, match="larger than a field"):
            load_field(bomb)
    # Arrays of the largest size pass the size check (these are then refused as truncated).
    with zipfile.ZipFile(bomb, "w") as zf:
        zf.writestr("vx.npy", _npy_header((MAX_FIELD_SIZE, MAX_FIELD_SIZE)))
        zf.writestr("vy.npy", _npy_header((MAX_FIELD_SIZE, MAX_FIELD_SIZE)))
    with pytest.raises(FieldError, match="unreadable"):
        load_field(bomb)
    # A real field one cell longer than the largest --field-size: refused by `detect` in one
    # line, and never written; one of the largest size loads.
    wide = tmp_path / "wide.npz"
    np.savez(wide, vx=np.ones((8, MAX_FIELD_SIZE + 1)), vy=np.zeros((8, MAX_FIELD_SIZE + 1)))
    assert main(["detect", str(wide)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "wide.npz" in err[0] and f"larger than a field of {MAX_FIELD_SIZE}" in err[0]
    with pytest.raises(FieldError, match=f"larger than {MAX_FIELD_SIZE} cells"):
        save_field(tmp_path / "w2.npz", np.ones((8, MAX_FIELD_SIZE + 1)), np.ones((8, MAX_FIELD_SIZE + 1)))
    assert not (tmp_path / "w2.npz").exists()
    np.savez(wide, vx=np.ones((8, MAX_FIELD_SIZE)), vy=np.zeros((8, MAX_FIELD_SIZE)))
    assert load_field(wide)[0].shape == (8, MAX_FIELD_SIZE)
    # A real field still loads.
    good = tmp_path / "good.npz"
    np.savez(good, vx=np.ones((16, 16)), vy=np.zeros((16, 16)))
    vx, vy, mask = load_field(good)
    assert vx.shape == (16, 16) and mask.all()
