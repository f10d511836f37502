"""Nested dissection and the multifrontal Cholesky factorisation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ofdpath.geom import boundary_loops
from ofdpath.surface import cholesky
from ofdpath.surface.builtin import grid_faces, sphere_cap
from ofdpath.surface.harmonic import boundary_positions, harmonic
from ofdpath.surface.intake import load_mesh
from ofdpath.surface.laplacian import cotan_laplacian, dirichlet_system

from helpers import shared_mesh


def _system(V, F):
    """Interior block of the cotangent Laplacian (SPD) and two boundary right-hand sides."""
    loop = max(boundary_loops(F, len(V)), key=len)
    uv = boundary_positions(V, loop)
    free = np.setdiff1d(np.arange(len(V)), loop)
    A, b = dirichlet_system(cotan_laplacian(V, F), loop, uv, free)
    return A.tocsr(), b, V[free]


def _grid(n, seed=0):
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 40.0, n)
    X, Y = np.meshgrid(x, x)
    V = np.column_stack([X.ravel(), Y.ravel(), 3.0 * np.sin(X.ravel() / 6.0)])
    V[:, :2] += rng.uniform(-0.2, 0.2, (len(V), 2)) * (x[1] - x[0])
    F = grid_faces(n, n).astype(np.int64)
    perm = rng.permutation(len(V))   # vertex order unrelated to the geometry
    return V[perm], np.argsort(perm)[F]


def _check_tree(A, perm, nodes):
    n = A.shape[0]
    assert np.array_equal(np.sort(perm), np.arange(n))
    lo, hi, par, depth = nodes[:, 1], nodes[:, 2], nodes[:, 3], nodes[:, 4]
    assert (depth[par[par >= 0]] + 1 == depth[par >= 0]).all()
    # Own ranges tile 0..n-1 (empty ones where a cut's halves do not touch).
    order = np.lexsort((hi, lo))
    assert lo[order][0] == 0 and hi[order][-1] == n
    assert np.array_equal(lo[order][1:], hi[order][:-1])
    owner = np.repeat(np.arange(len(nodes))[order], (hi - lo)[order])
    # Every edge joins a pivot to an ancestor's (or its own node's) pivot: no fill crosses
    # between the two halves of any cut.
    pos = np.empty(n, dtype=np.int64)
    pos[perm] = np.arange(n)
    C = sp.triu(A, k=1).tocoo()
    p, q = np.minimum(pos[C.row], pos[C.col]), np.maximum(pos[C.row], pos[C.col])
    anc = owner[p]
    target = owner[q]
    for _ in range(64):   # walk up until each edge's lower node reaches the upper one
        up = anc != target
        if not up.any():
            break
        anc = np.where(up, par[anc], anc)
        assert (anc >= 0).all()
    assert (anc == target).all()


@pytest.mark.parametrize("make", [lambda: _grid(60), lambda: sphere_cap(30.0, 70.0, 40)])
def test_factor_solves_like_superlu(make):
    V, F = make()
    A, b, P = _system(V, F)
    fac = cholesky.factor(A, P, leaf=8)
    X = fac.solve(b)
    X0 = spla.spsolve(A.tocsc(), b)
    assert np.abs(X - X0).max() < 1e-10 * max(1.0, np.abs(X0).max())
    assert np.allclose(fac.solve(b[:, 0]), X[:, 0], atol=1e-13)
    perm, nodes = cholesky.dissect(A, P, leaf=8)
    _check_tree(A, perm, nodes)
    assert len(nodes) > 50   # it was cut, not factored as one dense block
    # The fill stays far below a dense factor's.
    assert fac.nnz < 0.1 * A.shape[0] ** 2 / 2


def test_disconnected_parts_and_tiny_systems():
    V, F = _grid(20)
    A, b, P = _system(V, F)
    A2 = sp.block_diag([A, A]).tocsr()          # two parts with no edge between them
    P2 = np.vstack([P, P + [100.0, 0.0, 0.0]])
    b2 = np.vstack([b, 2 * b])
    X = cholesky.factor(A2, P2, leaf=4).solve(b2)
    assert np.abs(A2 @ X - b2).max() < 1e-10
    one = cholesky.factor(sp.csr_matrix([[4.0]]), np.zeros((1, 2)))
    assert np.allclose(one.solve(np.array([2.0])), [0.5])
    A3 = sp.csr_matrix(np.array([[2.0, -1, 0], [-1, 2, -1], [0, -1, 2]]))
    X3 = cholesky.factor(A3, np.arange(3.0)[:, None], leaf=1).solve(np.eye(3))
    assert np.allclose(X3, np.linalg.inv(A3.toarray()))


def test_not_positive_definite_raises():
    V, F = _grid(12)
    A, _, P = _system(V, F)
    with pytest.raises(np.linalg.LinAlgError):
        cholesky.factor(-A, P, leaf=4)


def test_harmonic_with_multifrontal_equals_libigl():
    V, F = _grid(70, seed=2)
    loop = max(boundary_loops(F, len(V)), key=len)
    a = harmonic(V, F, loop, solver="multifrontal")
    b = harmonic(V, F, loop, solver="libigl")
    assert (a.solver, b.solver) == ("multifrontal", "libigl")
    assert np.abs(a.uv - b.uv).max() < 1e-10


@pytest.mark.parametrize("name", ["19.stl", "beetle.off", "camelhead.off", "inspired_mesh.obj",
                                  "nefertiti.off"])
def test_every_shared_disk_flattens_alike_with_both_solvers(name):
    """Holes (beetle), irregular scans (19.stl, nefertiti): the multifrontal map is libigl's."""
    path = shared_mesh(name)
    m = load_mesh(path, largest_component=True)
    a = harmonic(m.V, m.F, m.boundary_loops[0], solver="multifrontal")
    b = harmonic(m.V, m.F, m.boundary_loops[0], solver="libigl")
    assert a.solver == ("multifrontal" if a.method == "harmonic-cotan" else "scipy-splu")
    assert np.abs(a.uv - b.uv).max() < 1e-9


def test_u_shaped_strip_with_cuts_whose_halves_do_not_touch():
    """A U: the cut across its arms leaves the two arm ends unconnected, an empty separator
    directly before its parent's (the order of the two must still be child first)."""
    nx, ny = 90, 31
    x, y = np.meshgrid(np.linspace(0, 90, nx), np.linspace(0, 30, ny))
    V = np.column_stack([x.ravel(), y.ravel(), 0.02 * x.ravel() ** 1.5 / 10])
    F = grid_faces(nx, ny).astype(np.int64)
    c = V[F].mean(axis=1)
    F = F[~((c[:, 0] > 15) & (np.abs(c[:, 1] - 15) < 6))]          # the slot between the arms
    used = np.unique(F)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    V, F = V[used], remap[F]
    A, b, P = _system(V, F)
    perm, nodes = cholesky.dissect(A, P, leaf=8)
    _check_tree(A, perm, nodes)
    assert ((nodes[:, 2] == nodes[:, 1]) & (nodes[:, 3] >= 0)).any()   # an empty separator
    X = cholesky.factor(A, P, leaf=8).solve(b)
    assert np.abs(X - spla.spsolve(A.tocsc(), b)).max() < 1e-10
