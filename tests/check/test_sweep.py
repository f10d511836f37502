"""The swept cutter's residuals: the runs of consecutive positions skip only cutters that
cannot lower a residual (the same heights as the search over every position, on passes with
gouges, jumps and a turning axis), every cutter of a run lies inside the run's sphere and
half-space, and the plain Python kernels equal the compiled ones."""

import math

import numpy as np
import pytest

from ofdpath.check.sweep import chunks, sweep_residuals
from ofdpath.config import ToolConfig
from ofdpath.machine import shape as S

TOOLS = [ToolConfig(radius_mm=5, corner_radius_mm=1, shape="bullnose"),
         ToolConfig(radius_mm=3, shape="flat"), ToolConfig(radius_mm=2)]


def _surface(x, y):
    return 3.0 * np.sin(x / 8.0) * np.cos(y / 11.0)


def _normal(x, y):
    gx = 3.0 / 8.0 * np.cos(x / 8.0) * np.cos(y / 11.0)
    gy = -3.0 / 11.0 * np.sin(x / 8.0) * np.sin(y / 11.0)
    n = np.c_[-gx, -gy, np.ones_like(x)]
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _passes(tool, *, spacing, step=0.1, lead_deg=4.0, seed=0):
    """Zigzag passes along x over the surface, the axis leaned forward by the lead, every
    tenth position pushed 0.05 mm into the surface (gouges), a jump between passes and, at
    the end, a stretch where the axis swings by 80 degrees."""
    rng = np.random.default_rng(seed)
    tips, axes = [], []
    for k, y in enumerate(np.arange(4.0, 26.0, spacing)):
        x = np.arange(4.0, 36.0, step)
        if k % 2:
            x = x[::-1]
        yy = np.full_like(x, y)
        cc = np.c_[x, yy, _surface(x, yy)]
        n = _normal(x, yy)
        feed = np.c_[np.full_like(x, 1.0 if k % 2 == 0 else -1.0), np.zeros_like(x), np.zeros_like(x)]
        feed -= np.sum(feed * n, axis=1, keepdims=True) * n
        feed /= np.linalg.norm(feed, axis=1, keepdims=True)
        lam = math.radians(lead_deg)
        u = math.cos(lam) * n + math.sin(lam) * feed
        t = S.tip_from_contact(tool, cc, n, u)
        t[::10] -= 0.05 * u[::10]
        tips.append(t)
        axes.append(u)
    # The cutter turning about y by 180 degrees over 16 positions about a point 4 mm above
    # the surface, its centre moving 0.2 mm.
    th = np.radians(np.linspace(0.0, 180.0, 16))
    u = np.c_[np.sin(th), np.zeros_like(th), np.cos(th)] + 1e-3 * rng.normal(size=(16, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    x = np.linspace(15.0, 15.2, 16)
    centre = np.c_[x, np.full_like(x, 15.0), _surface(x, np.full_like(x, 15.0)) + 4.0]
    tips.append(centre - 0.5 * (tool.corner_radius_mm + tool.radius_mm) * u)
    axes.append(u)
    return np.concatenate(tips), np.concatenate(axes)


def _samples(m, seed=1):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(6.0, 34.0, m), rng.uniform(6.0, 24.0, m)
    # In the order of a stratified sampling (neighbours one after the other).
    o = np.lexsort((x, np.floor(y)))
    x, y = x[o], y[o]
    return np.c_[x, y, _surface(x, y)], _normal(x, y)


@pytest.mark.parametrize("tool", TOOLS, ids=lambda t: t.shape)
def test_runs_give_the_residuals_of_every_position(tool):
    tips, axes = _passes(tool, spacing=1.5 * tool.radius_mm)
    P, N = _samples(20000)
    R, rc, h = tool.radius_mm, tool.corner_radius_mm, 0.1
    for lo, hi in ((-0.5 * R, 2 * h), (2 * h, R)):
        kw = dict(radius_mm=R, corner_mm=rc, t_min_mm=lo, t_max_mm=hi)
        ref = sweep_residuals(P, N, tips, axes, search="positions", **kw)
        got = sweep_residuals(P, N, tips, axes, **kw)
        fin = np.isfinite(ref)
        assert np.array_equal(fin, np.isfinite(got))
        assert np.max(np.abs(got[fin] - ref[fin]), initial=0.0) <= 1e-9
        # The passes leave scallops, gouges and samples no cutter reaches in the window.
        if lo < 0:
            assert (ref[fin] < 0).any() and (ref[fin] > 0.01).any() and fin.mean() > 0.5
    # A window for each sample (the second search of the verification).
    lo = np.random.default_rng(2).uniform(-1.0, 0.1, len(P))
    ref = sweep_residuals(P, N, tips, axes, radius_mm=R, corner_mm=rc, t_min_mm=lo,
                          t_max_mm=0.5, search="positions")
    got = sweep_residuals(P, N, tips, axes, radius_mm=R, corner_mm=rc, t_min_mm=lo,
                          t_max_mm=0.5)
    fin = np.isfinite(ref)
    assert np.array_equal(fin, np.isfinite(got))
    assert np.max(np.abs(got[fin] - ref[fin]), initial=0.0) <= 1e-9


def test_every_cutter_of_a_run_lies_in_its_sphere_and_half_space():
    tool = TOOLS[0]
    tips, axes = _passes(tool, spacing=7.0, step=0.3)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    R, rc = tool.radius_mm, tool.corner_radius_mm
    a, top = R - rc, rc + R
    M = tips + 0.5 * top * axes
    rb = math.hypot(0.5 * top, R)
    C, CR, CU, CD, first = chunks(tips, axes, M, rb=rb, a=a, rc=rc)
    run = np.repeat(np.arange(len(C)), np.diff(first))
    assert first[0] == 0 and first[-1] == len(tips) and np.all(np.diff(first) >= 1)
    # A run never spans a jump between passes; the swinging axis leaves some run unbounded.
    assert np.all(np.linalg.norm(np.diff(M, axis=0), axis=1)[np.diff(run) == 0] <= 0.5)
    assert np.isinf(CD).any() and np.isfinite(CD).mean() > 0.9
    # Points of every cutter's surface: the bottom disc, the corner and the flank.
    rng = np.random.default_rng(3)
    q = 400
    phi = rng.uniform(0, 2 * np.pi, q)
    psi = rng.uniform(0, 0.5 * np.pi, q)
    rho = np.where(np.arange(q) % 3 == 0, a * np.sqrt(rng.uniform(0, 1, q)), a + rc * np.sin(psi))
    z = np.where(np.arange(q) % 3 == 0, 0.0, rc - rc * np.cos(psi))
    flank = np.arange(q) % 3 == 2
    rho[flank], z[flank] = R, rng.uniform(rc, top, flank.sum())
    ref = np.where(np.abs(axes[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(axes, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(axes, e1)
    X = (tips[:, None, :] + (rho * np.cos(phi))[None, :, None] * e1[:, None, :]
         + (rho * np.sin(phi))[None, :, None] * e2[:, None, :] + z[None, :, None] * axes[:, None, :])
    d = S.sdf(tool, X[len(X) // 2], tips[len(X) // 2], axes[len(X) // 2], top_mm=top)
    assert np.max(np.abs(d)) < 1e-9                  # the points are on the cutter
    assert np.all(np.linalg.norm(X - C[run][:, None, :], axis=2) <= CR[run][:, None])
    height = np.einsum("kqd,kd->kq", X, CU[run])
    assert np.all(height >= CD[run][:, None])
    # ...and the bound is tight: some cutter of a bounded run comes within 0.01 mm of it.
    lowest = np.full(len(C), np.inf)
    np.minimum.at(lowest, run, height.min(axis=1))
    ok = np.isfinite(CD)
    assert np.median(lowest[ok] - CD[ok]) < 0.01


def test_plain_python_kernel_equals_the_compiled_one():
    tool = TOOLS[0]
    tips, axes = _passes(tool, spacing=7.0, step=0.25)
    P, N = _samples(150)
    kw = dict(radius_mm=tool.radius_mm, corner_mm=tool.corner_radius_mm, t_min_mm=-2.5,
              t_max_mm=0.2)
    got = sweep_residuals(P, N, tips, axes, compiled=False, **kw)
    ref = sweep_residuals(P, N, tips, axes, **kw)
    fin = np.isfinite(ref)
    assert fin.sum() > 100 and np.array_equal(fin, np.isfinite(got))
    assert np.max(np.abs(got[fin] - ref[fin])) <= 1e-12


def test_an_unknown_search_is_refused():
    with pytest.raises(ValueError, match="search"):
        sweep_residuals(np.zeros((1, 3)), np.array([[0, 0, 1.0]]), np.zeros((1, 3)),
                        np.array([[0, 0, 1.0]]), radius_mm=1, corner_mm=0.5, t_min_mm=0,
                        t_max_mm=1, search="all")
