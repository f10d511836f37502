"""Level-set contouring of the baselines (marching triangles, baselines.level_contours)."""

import numpy as np

from ofdpath.paths.baselines import level_contours
from ofdpath.surface.locate import SurfaceMap
from ofdpath import _jit
from ofdpath.surface.builtin import grid_faces


def _Map(n=41, jitter=0.0, seed=0):
    """A flat grid in UV (optionally jittered) as a SurfaceMap."""
    x = np.linspace(-1.0, 1.0, n)
    X, Y = np.meshgrid(x, x, indexing="xy")
    UV = np.column_stack([X.ravel(), Y.ravel()])
    if jitter:
        rng = np.random.default_rng(seed)
        inner = (np.abs(UV) < 1.0 - 1e-9).all(axis=1)
        UV[inner] += rng.uniform(-jitter, jitter, (int(inner.sum()), 2)) * (x[1] - x[0])
    return SurfaceMap(np.column_stack([UV, np.zeros(len(UV))]), grid_faces(n, n), UV)


def test_circles_are_closed_loops_on_the_level_with_the_higher_value_on_the_left():
    m = _Map(61, jitter=0.3)
    phi = -np.linalg.norm(m.UV, axis=1)          # higher inside: loops run counter-clockwise
    levels = np.array([-0.8, -0.5, -0.2])
    out = level_contours(m, phi, levels)
    for lev, polys in zip(levels, out):
        assert len(polys) == 1
        p = polys[0]
        assert np.allclose(p[0], p[-1])                              # closed
        r = np.linalg.norm(p, axis=1)
        assert np.abs(r + lev).max() < 0.02                          # on the circle
        area = 0.5 * np.sum(p[:-1, 0] * p[1:, 1] - p[1:, 0] * p[:-1, 1])
        assert area > 0 and abs(area - np.pi * lev * lev) < 0.02     # counter-clockwise


def test_lines_end_on_the_boundary_and_are_exact_on_a_linear_field():
    m = _Map(21, jitter=0.3, seed=3)
    phi = 0.7 * m.UV[:, 0] + 0.3 * m.UV[:, 1]
    levels = np.array([-0.5, 0.0, 0.25, 0.9])
    out = level_contours(m, phi, levels)
    for lev, polys in zip(levels, out):
        assert len(polys) == 1
        p = polys[0]
        assert np.allclose(0.7 * p[:, 0] + 0.3 * p[:, 1], lev, atol=1e-12)   # exact (linear)
        assert np.abs(p[[0, -1]]).max(axis=1).min() > 1.0 - 1e-9             # ends on the edge
        d = np.diff(p, axis=0)
        assert np.all(d @ np.array([0.3, -0.7]) > 0)          # the higher side on the left
    # Levels outside the range give nothing; the order of the levels is kept.
    out = level_contours(m, phi, np.array([0.25, 5.0, -0.5]))
    assert len(out[1]) == 0 and len(out[0]) == 1 and len(out[2]) == 1
    assert np.allclose(0.7 * out[2][0][:, 0] + 0.3 * out[2][0][:, 1], -0.5)


def test_a_saddle_splits_a_level_into_separate_pieces():
    m = _Map(40)
    phi = m.UV[:, 0] ** 2 - m.UV[:, 1] ** 2
    out = level_contours(m, phi, np.array([0.3, -0.3]))
    assert [len(p) for p in out] == [2, 2]      # two hyperbola branches each
    for polys, lev in zip(out, (0.3, -0.3)):
        for p in polys:
            assert not np.allclose(p[0], p[-1])
            assert np.abs(p[:, 0] ** 2 - p[:, 1] ** 2 - lev).max() < 0.01


def test_the_compiled_chaining_gives_what_the_python_one_does(monkeypatch):
    m = _Map(201, jitter=0.3, seed=5)
    phi = np.sin(3 * m.UV[:, 0]) * np.cos(2 * m.UV[:, 1]) + 0.2 * m.UV[:, 0]
    levels = np.linspace(-1.0, 1.0, 41)
    big = level_contours(m, phi, levels)            # > NUMBA_MIN nodes: compiled
    assert sum(len(p) for ps in big for p in ps) > _jit.NUMBA_MIN
    monkeypatch.setattr(_jit, "NUMBA_MIN", 10**12)
    ref = level_contours(m, phi, levels)
    assert [len(ps) for ps in big] == [len(ps) for ps in ref]
    for a, b in zip(big, ref):
        for p, q in zip(a, b):
            assert np.array_equal(p, q)
