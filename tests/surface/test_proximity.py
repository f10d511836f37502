"""The compiled closest-point hierarchy (proximity.face_bvh / bvh_closest) against libigl's
AABB tree: the same squared distances, to the bit, on points on, near, under and far from a
curved mesh; its plain Python kernel equal to the compiled one; MeshDistance switching to it
from BVH_MIN_FACES faces."""

import igl
import numpy as np
import pytest

from ofdpath.geom import vertex_normals
from ofdpath.surface import proximity as px
from ofdpath.surface.builtin import grid_faces


def _mesh(n=31):
    x = np.linspace(0.0, 30.0, n)
    X, Y = np.meshgrid(x, x, indexing="xy")
    Z = 4.0 * np.sin(X / 5.0) * np.cos(Y / 7.0)
    V = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    F = grid_faces(n, n).astype(np.int64)
    # A zero-area face (two corners the same) and a needle: both handled like libigl does.
    V = np.vstack([V, [[12.0, 12.0, 9.0], [12.0, 12.0, 9.0], [15.0, 12.0, 9.0],
                       [12.0, 12.0, 8.0], [20.0, 12.0, 8.0], [16.0, 12.0, 8.0 + 1e-9]]])
    k = len(V)
    F = np.vstack([F, [[k - 6, k - 5, k - 4], [k - 3, k - 2, k - 1]]])
    return V, F


def _queries(V, F, rng, k=400):
    N = vertex_normals(V, F)
    i = rng.integers(0, len(V) - 6, k)
    f = rng.integers(0, len(F), k)
    w = rng.dirichlet([1.0, 1.0, 1.0], k)
    return {
        "vertices": V[i],
        "inside faces": np.einsum("kj,kjd->kd", w, V[F[f]]),
        "a ball radius above": V[i] + 3.0 * N[i] + rng.normal(scale=0.05, size=(k, 3)),
        "under": V[i] - 2.0 * N[i] + rng.normal(scale=0.05, size=(k, 3)),
        "far": rng.uniform(-500.0, 500.0, (k, 3)),
    }


def _igl(V, F, Q):
    tree = igl.AABB()
    tree.init(V, F)
    d2, face, C = tree.squared_distance(V, F, Q)
    return d2, np.ravel(face), C


@pytest.mark.parametrize("leaf", [1, 4])
def test_hierarchy_gives_libigls_distances(leaf):
    V, F = _mesh()
    bvh = px.face_bvh(V, F, leaf=leaf)
    rng = np.random.default_rng(3)
    for name, Q in _queries(V, F, rng).items():
        d2, face, C = px.bvh_closest(bvh, V, F, Q)
        e2, g, D = _igl(V, F, Q)
        assert np.array_equal(d2, e2), name
        # Where several faces are equally near (a vertex, under a ridge) either may be
        # named: the named face's own closest point is the one returned, at that distance.
        T = V[F[face]]
        own = np.array([px._tri_closest(*q, *t.ravel()) for q, t in zip(Q, T)])
        assert np.abs(own - C).max() <= 1e-12, name
        assert np.abs(np.sum((Q - C) ** 2, axis=1) - d2).max() <= 1e-9, name
        if name in ("inside faces", "a ball radius above", "far"):
            # A unique nearest point (noise breaks the ties): the same point.
            assert np.abs(C - D).max() <= 1e-12, name


def test_plain_python_kernel_equals_the_compiled_one():
    V, F = _mesh(11)
    bvh = px.face_bvh(V, F)
    Q = np.concatenate(list(_queries(V, F, np.random.default_rng(5), k=40).values()))
    a = px.bvh_closest(bvh, V, F, Q)
    b = px.bvh_closest(bvh, V, F, Q, compiled=False)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def test_mesh_distance_uses_the_hierarchy_from_the_threshold(monkeypatch):
    V, F = _mesh()
    Q = _queries(V, F, np.random.default_rng(7), k=100)["a ball radius above"]
    small = px.MeshDistance(V, F)
    assert small.bvh is None and small.tree is not None
    monkeypatch.setattr(px, "BVH_MIN_FACES", len(F))
    big = px.MeshDistance(V.copy(), F.copy())
    assert big.bvh is not None and big.tree is None
    assert np.array_equal(big.distance(Q), small.distance(Q))
    assert big.closest(np.zeros((0, 3)))[0].shape == (0,)


def test_oriented_boxes_hold_their_faces_and_change_no_answer(monkeypatch):
    """Every oriented box bounds the corners of its node's faces (a level's node i holds the
    faces [i run, (i + 1) run) of leaf order), its rotation is orthonormal with the last row
    along the faces' mean normal; and the queries answer to the bit what the axis-aligned
    boxes alone answer (OBB_LEVELS 0), on points above, on, under and far from the mesh."""
    V, F = _mesh(41)
    bvh = px.face_bvh(V, F)
    width = bvh.first_leaf + 1
    m = len(F)
    corners = bvh.tri.reshape(m, 3, 3)
    assert np.array_equal(corners, V[F[bvh.order]])
    checked = 0
    for level in range(px.OBB_LEVELS):
        run = bvh.leaf << level
        for i in range(-(-m // run)):
            row = (width >> level) - 1 + i - bvh.frame_from
            R = bvh.frame[row, :9].reshape(3, 3)
            assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12
            pts = corners[i * run:(i + 1) * run].reshape(-1, 3)
            n = np.cross(pts[1::3] - pts[0::3], pts[2::3] - pts[0::3]).sum(axis=0)
            if np.linalg.norm(n) > 0:
                assert np.dot(R[2], n / np.linalg.norm(n)) > 1 - 1e-12
            proj = pts @ R.T
            assert (proj >= bvh.frame[row, 9:12]).all() and (proj <= bvh.frame[row, 12:15]).all()
            checked += 1
    assert checked > m // bvh.leaf
    Q = np.concatenate(list(_queries(V, F, np.random.default_rng(3), k=300).values()))
    with_frames = px.bvh_closest(bvh, V, F, Q)
    monkeypatch.setattr(px, "OBB_LEVELS", 0)
    plain = px.face_bvh(V, F)
    assert plain.frame_from == len(plain.lo) and len(plain.frame) == 0
    for x, y in zip(with_frames, px.bvh_closest(plain, V, F, Q)):
        assert np.array_equal(x, y)


def test_support_points_give_the_part_top_in_every_pose():
    """The hull's vertices hold the highest point of the part in any pose of the table (the
    retract heights read them instead of every vertex): the same top_z to the bit on a
    curved part in 200 random poses; a flat part (no 3-D hull) keeps all its vertices."""
    from ofdpath.machine.ik import top_z
    from ofdpath.machine.machines import load_machine
    from ofdpath.surface.builtin import plane

    V, F = _mesh(41)
    S = px.support_points(V, F)
    assert 4 <= len(S) < len(V) // 4
    assert px.support_points(V, F) is S                     # once per mesh
    machine = load_machine("haas-vf2tr")
    rng = np.random.default_rng(2)
    J = np.zeros((200, 5))
    J[:, 3] = rng.uniform(*machine.tilt_limits_deg, 200)
    J[:, 4] = rng.uniform(-360.0, 360.0, 200)
    assert np.array_equal(top_z(machine, S, J), top_z(machine, V, J))
    Vp, Fp = plane(10.0, 5)
    assert len(px.support_points(Vp, Fp)) == len(Vp)
