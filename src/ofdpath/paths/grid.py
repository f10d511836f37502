"""Transfinite interpolation (TFI) grids in the parameter plane: the paper's §2.3, eq 2.6 and 2.7.

A grid is a map ``F(ξ, η) -> (u, v)`` from the unit square onto a region of the UV plane,

    F(ξ, η) = Σ_p T_p(η) ψ_p(ξ) + Σ_k R_k(ξ) φ_k(η) − Σ_k Σ_p T_p(η_k) ψ_p(ξ) φ_k(η)      (2.6)

with blending functions ``ψ_p(ξ_i) = δ_pi`` and ``φ_k(η_j) = δ_kj`` (2.7), so that the grid
passes through every given coordinate curve: ``F(ξ, η_k) = R_k(ξ)``, ``F(ξ_p, η) = T_p(η)``.

Three structures are built on it:

* :func:`o_grid` — ``T_0`` degenerated to the centre ``O_R``, ``T_1`` the outer boundary,
  ``R_0 = R_1`` the cut from ``O_R`` to the boundary. Lines ``ξ = const`` are closed rings
  (contour), lines ``η = const`` are rays (radial).
* :func:`h_grid` — the boundary rotated by ``−α`` about its centroid, its bounding box as the four
  boundaries (the paper's Figure 4). Lines ``η = const`` run along the direction ``α``.
* :func:`c_grid` — an O-grid opened along an angular sector: the outer curve is the part of
  the boundary between two polar angles, the inner curve the centre, the cuts are the rays.

Every grid is a :class:`Grid`: a callable map (vectorised over arrays of ``ξ, η``) plus its
values on an ``n_xi x n_eta`` lattice.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ofdpath._types import FloatArray
from ofdpath.errors import ConfigError

__all__ = [
    "Grid",
    "linear_blending",
    "lagrange_blending",
    "tfi",
    "boundary_curve",
    "o_grid",
    "h_grid",
    "c_grid",
    "jacobian",
    "polygon_centroid",
]

Curve = Callable[[FloatArray], FloatArray]
"""A coordinate curve: parameter array ``(...)`` -> points ``(..., 2)``."""


def linear_blending(nodes: Sequence[float]) -> Callable[[FloatArray], FloatArray]:
    """Piecewise linear (hat) blending functions on increasing ``nodes``.

    Returns
    -------
    blend : callable ``x (...) -> (len(nodes), ...)``; ``blend(x)[p]`` is 1 at ``nodes[p]``,
        0 at every other node, linear in between and constant beyond the end nodes. With two
        nodes 0 and 1 these are the paper's ``1 − ξ`` and ``ξ``.
    """
    nd = np.asarray(nodes, dtype=np.float64)
    _check_nodes(nd, "nodes")
    eye = np.eye(len(nd))

    def blend(x):
        x = np.asarray(x, dtype=np.float64)
        return np.stack([np.interp(x, nd, eye[p]) for p in range(len(nd))])

    return blend


def lagrange_blending(nodes: Sequence[float]) -> Callable[[FloatArray], FloatArray]:
    """Lagrange polynomial blending functions on ``nodes`` (eq 2.7 holds exactly).

    Returns
    -------
    blend : callable ``x (...) -> (len(nodes), ...)``.
    """
    nd = np.asarray(nodes, dtype=np.float64)
    _check_nodes(nd, "nodes")

    def blend(x):
        x = np.asarray(x, dtype=np.float64)
        out = []
        for p in range(len(nd)):
            b = np.ones_like(x)
            for q in range(len(nd)):
                if q != p:
                    b = b * (x - nd[q]) / (nd[p] - nd[q])
            out.append(b)
        return np.stack(out)

    return blend


def _check_nodes(nd: FloatArray, name: str) -> None:
    if nd.ndim != 1 or len(nd) < 2 or not np.all(np.diff(nd) > 0):
        raise ConfigError(f"{name}: need at least two strictly increasing node values, got {nd}")


def tfi(xi: FloatArray, eta: FloatArray, T: Sequence[Curve], R: Sequence[Curve], *,
        xi_nodes: Sequence[float] | None = None, eta_nodes: Sequence[float] | None = None,
        blending: str = "linear") -> FloatArray:
    """Evaluate the transfinite interpolation of eq 2.6.

    Parameters
    ----------
    xi, eta : (...) float
        Computational coordinates (broadcast against each other), normally in ``[0, 1]``.
    T : sequence of ``N_ξ + 1`` curves ``T_p(η) -> (..., 2)``, the lines ``ξ = ξ_p``.
    R : sequence of ``N_η + 1`` curves ``R_k(ξ) -> (..., 2)``, the lines ``η = η_k``.
    xi_nodes, eta_nodes : node values ``ξ_p``, ``η_k`` (default evenly spaced on ``[0, 1]``).
    blending : ``"linear"`` (hat functions) or ``"lagrange"`` (polynomials).

    Returns
    -------
    uv : (..., 2) float. The curves must agree where they meet (``T_p(η_k) = R_k(ξ_p)``);
        then ``uv`` reproduces every one of them exactly (eq 2.7).
    """
    if len(T) < 2 or len(R) < 2:
        raise ConfigError("tfi: need at least two T curves and two R curves")
    xn = np.linspace(0.0, 1.0, len(T)) if xi_nodes is None else np.asarray(xi_nodes, float)
    en = np.linspace(0.0, 1.0, len(R)) if eta_nodes is None else np.asarray(eta_nodes, float)
    if len(xn) != len(T) or len(en) != len(R):
        raise ConfigError("tfi: one node value per curve is needed (xi_nodes ~ T, eta_nodes ~ R)")
    make = {"linear": linear_blending, "lagrange": lagrange_blending}.get(blending)
    if make is None:
        raise ConfigError(f"tfi: blending must be 'linear' or 'lagrange', got {blending!r}")
    xi, eta = np.broadcast_arrays(np.asarray(xi, float), np.asarray(eta, float))
    psi = make(xn)(xi)      # (P, ...)
    phi = make(en)(eta)     # (K, ...)
    out = np.zeros(xi.shape + (2,))
    for p, Tp in enumerate(T):
        out += psi[p][..., None] * np.asarray(Tp(eta), float)
        for k in range(len(R)):
            corner = np.asarray(Tp(np.asarray(en[k])), float).reshape(2)
            out -= (psi[p] * phi[k])[..., None] * corner
    for k, Rk in enumerate(R):
        out += phi[k][..., None] * np.asarray(Rk(xi), float)
    return out


@dataclass(frozen=True)
class Grid:
    """A TFI grid: the continuous map and its lattice.

    Attributes
    ----------
    kind : ``"o"``, ``"h"`` or ``"c"``.
    fn : callable ``(xi (...), eta (...)) -> uv (..., 2)``; the continuous map (broadcasting).
    xi : (n_xi,) float, eta : (n_eta,) float — the lattice coordinates in ``[0, 1]``.
    uv : (n_xi, n_eta, 2) float — ``fn`` on the lattice (``uv[i, j] = F(xi[i], eta[j])``).
    periodic_eta : True when ``η = 0`` and ``η = 1`` are the same line (O-grid).
    centre_uv : (2,) the centre ``O_R`` (O- and C-grid) or the rotation centre (H-grid).
    alpha_deg : direction of the lines ``η = const`` for the H-grid (degrees from +u).
    """

    kind: str
    fn: Callable[[FloatArray, FloatArray], FloatArray] = field(repr=False)
    xi: FloatArray = field(repr=False)
    eta: FloatArray = field(repr=False)
    uv: FloatArray = field(repr=False)
    periodic_eta: bool = False
    centre_uv: FloatArray | None = None
    alpha_deg: float = 0.0

    def __call__(self, xi, eta) -> FloatArray:
        return self.fn(xi, eta)


def _lattice(kind, fn, n_xi, n_eta, **kw) -> Grid:
    for name, n in (("n_xi", n_xi), ("n_eta", n_eta)):
        if int(n) != n or n < 2:
            raise ConfigError(f"{kind}-grid: {name} must be an integer >= 2, got {n!r}")
    xi = np.linspace(0.0, 1.0, int(n_xi))
    eta = np.linspace(0.0, 1.0, int(n_eta))
    uv = fn(xi[:, None], eta[None, :])
    return Grid(kind=kind, fn=fn, xi=xi, eta=eta, uv=uv, **kw)


def _closed_loop(boundary_uv, name: str = "boundary_uv") -> FloatArray:
    B = np.asarray(boundary_uv, dtype=np.float64)
    if B.ndim != 2 or B.shape[1] != 2 or len(B) < 3 or not np.all(np.isfinite(B)):
        raise ConfigError(f"{name}: expected a (k, 2) finite loop with k >= 3, got shape {B.shape}")
    if np.allclose(B[0], B[-1]):
        B = B[:-1]
    # Counter-clockwise, so that η grows counter-clockwise.
    area = 0.5 * np.sum(B[:, 0] * np.roll(B[:, 1], -1) - np.roll(B[:, 0], -1) * B[:, 1])
    if area == 0:
        raise ConfigError(f"{name}: the loop encloses no area")
    return B if area > 0 else B[::-1].copy()


def _ray_hits(B: FloatArray, c: FloatArray, phi: FloatArray) -> FloatArray:
    """Farthest intersection distance of rays from ``c`` at angles ``phi`` with the loop ``B``."""
    a = B - c
    b = np.roll(B, -1, axis=0) - c
    d = np.stack([np.cos(phi), np.sin(phi)], -1)              # (m, 2)
    e = b - a                                                 # (k, 2)
    # Solve t d = a + s e for (t, s), every ray against every edge (blocked to bound memory).
    out = np.zeros(len(phi))
    for lo in range(0, len(phi), 4096):
        dd = d[lo:lo + 4096, None, :]
        den = dd[..., 0] * (-e[None, :, 1]) - dd[..., 1] * (-e[None, :, 0])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (a[None, :, 0] * (-e[None, :, 1]) - a[None, :, 1] * (-e[None, :, 0])) / den
            s = (dd[..., 0] * a[None, :, 1] - dd[..., 1] * a[None, :, 0]) / den
        ok = (np.abs(den) > 1e-300) & (s >= -1e-12) & (s <= 1 + 1e-12) & (t > 0)
        out[lo:lo + 4096] = np.where(ok, t, 0.0).max(axis=1)
    return out


def boundary_curve(centre_uv, boundary_uv, *, param: str = "auto") -> Curve:
    """The outer boundary as a curve ``B(η)``, ``η in [0, 1]``, ``B(0) = B(1)`` on the ray at angle 0.

    Parameters
    ----------
    centre_uv : (2,) the centre the angle is measured about.
    boundary_uv : (k, 2) closed loop (either orientation; the last point may repeat the first).
    param : ``"angle"`` — ``B(η)`` is where the ray at polar angle ``2π η`` leaves the loop
        (the domain must be star-shaped about the centre); ``"arclength"`` — proportional to arc
        length from the loop's crossing of the ray at angle 0, counter-clockwise; ``"auto"`` —
        angle when the loop is star-shaped about the centre, else arc length.
    """
    B = _closed_loop(boundary_uv)
    c = np.asarray(centre_uv, dtype=np.float64).reshape(2)
    rel = B - c
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    dang = np.diff(np.concatenate([ang, ang[:1]]))
    dang = (dang + np.pi) % (2 * np.pi) - np.pi
    star = bool(np.all(dang > 0)) and abs(dang.sum() - 2 * np.pi) < 1e-6
    if param == "auto":
        param = "angle" if star else "arclength"
    if param == "angle":
        if not star:
            raise ConfigError("boundary_uv: not star-shaped about centre_uv; use param='arclength'")
        # Polar form r(φ): the ray at φ leaves through the edge whose end angles bracket φ.
        unwrapped = ang[0] + np.concatenate([[0.0], np.cumsum(dang)])   # (k+1,), increasing
        P0 = np.vstack([B, B[:1]]) - c

        def curve(eta):
            eta = np.asarray(eta, dtype=np.float64)
            phi = 2 * np.pi * eta.ravel()
            x = ang[0] + np.mod(phi - ang[0], 2 * np.pi)
            i = np.clip(np.searchsorted(unwrapped, x, side="right") - 1, 0, len(B) - 1)
            a, e = P0[i], P0[i + 1] - P0[i]
            d = np.stack([np.cos(phi), np.sin(phi)], -1)
            den = d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0]
            r = (a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0]) / np.where(den != 0, den, 1e-300)
            return (c + r[:, None] * d).reshape(eta.shape + (2,))
        return curve
    if param != "arclength":
        raise ConfigError(f"param: expected 'auto', 'angle' or 'arclength', got {param!r}")
    # Start where the ray at angle 0 leaves the loop, then go counter-clockwise.
    r0 = _ray_hits(B, c, np.zeros(1))[0]
    p0 = c + np.array([r0, 0.0])
    nxt = np.roll(B, -1, axis=0)
    e = nxt - B
    L2 = np.einsum("ij,ij->i", e, e)
    s = np.clip(np.einsum("ij,ij->i", p0 - B, e) / np.maximum(L2, 1e-300), 0, 1)
    i0 = int(np.argmin(np.linalg.norm(B + s[:, None] * e - p0, axis=1)))
    pts = np.vstack([p0, np.roll(B, -(i0 + 1), axis=0), p0])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()

    def curve(eta):
        eta = np.asarray(eta, dtype=np.float64)
        x = np.mod(eta.ravel(), 1.0)
        x = np.where((eta.ravel() >= 1.0) & (x == 0.0), 1.0, x)
        return np.stack([np.interp(x, cum, pts[:, 0]), np.interp(x, cum, pts[:, 1])],
                        -1).reshape(eta.shape + (2,))
    return curve


def o_grid(centre_uv, boundary_uv, n_xi: int = 33, n_eta: int = 129, *,
           param: str = "auto") -> Grid:
    """O-grid: ``T_0 = O_R`` (the centre), ``T_1 = B(η)`` (the boundary), ``R_0 = R_1`` the cut.

    ``ξ`` runs from the centre (0) to the boundary (1), ``η`` once around, counter-clockwise,
    starting on the cut (the ray from the centre at polar angle 0).

    Parameters
    ----------
    centre_uv : (2,) float, inside the domain.
    boundary_uv : (k, 2) float, the outer UV loop.
    n_xi, n_eta : lattice size of :attr:`Grid.uv`.
    param : boundary parametrisation, see :func:`boundary_curve`.
    """
    c = np.asarray(centre_uv, dtype=np.float64).reshape(2)
    if not np.all(np.isfinite(c)):
        raise ConfigError(f"centre_uv: must be finite, got {centre_uv!r}")
    Bc = boundary_curve(c, boundary_uv, param=param)
    b0 = Bc(np.array([0.0]))[0]

    def T0(eta):
        return np.broadcast_to(c, np.shape(eta) + (2,))

    def cut(xi):
        xi = np.asarray(xi, float)[..., None]
        return (1 - xi) * c + xi * b0

    def fn(xi, eta):
        return tfi(xi, eta, [T0, Bc], [cut, cut])

    return _lattice("o", fn, n_xi, n_eta, periodic_eta=True, centre_uv=c)


def _rot(a: float) -> FloatArray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def polygon_centroid(loop: FloatArray) -> FloatArray:
    """Area centroid of a closed polygon ``(k, 2)``."""
    B = _closed_loop(loop)
    x, y = B[:, 0], B[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    A = cr.sum() / 2
    return np.array([((x + xn) * cr).sum(), ((y + yn) * cr).sum()]) / (6 * A)


def h_grid(boundary_uv, alpha_deg: float = 0.0, n_xi: int = 65, n_eta: int = 65, *,
           centre_uv=None, margin: float = 0.0) -> Grid:
    """H-grid: the bounding box of the boundary rotated by ``−α`` about its centroid (Figure 4).

    Lines ``η = const`` run along direction ``α`` (degrees from +u, counter-clockwise) and cover
    the whole domain; ``ξ`` runs along them. The four sides of the box are the TFI boundaries
    (``T_0, T_1`` the ends, ``R_0, R_1`` the first and last line), rotated back by ``+α``.

    Parameters
    ----------
    boundary_uv : (k, 2) loop (or any point set) to cover.
    alpha_deg : line direction in degrees.
    centre_uv : rotation centre; default the polygon centroid.
    margin : grows the box on every side by this many UV units.
    """
    B = np.asarray(boundary_uv, dtype=np.float64)
    if B.ndim != 2 or B.shape[1] != 2 or len(B) < 3 or not np.all(np.isfinite(B)):
        raise ConfigError(f"boundary_uv: expected a (k, 2) finite loop, got shape {B.shape}")
    if not np.isfinite(alpha_deg):
        raise ConfigError(f"--angle: must be finite, got {alpha_deg!r}")
    c = polygon_centroid(B) if centre_uv is None else np.asarray(centre_uv, float).reshape(2)
    a = np.radians(float(alpha_deg))
    local = (B - c) @ _rot(-a).T
    lo = local.min(axis=0) - margin
    hi = local.max(axis=0) + margin
    Rm = _rot(a)
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [lo[0], hi[1]], [hi[0], hi[1]]]) @ Rm.T + c

    def seg(p, q):
        def curve(s):
            s = np.asarray(s, float)[..., None]
            return (1 - s) * p + s * q
        return curve

    # ξ along the line direction, η across it.
    T = [seg(corners[0], corners[2]), seg(corners[1], corners[3])]
    R = [seg(corners[0], corners[1]), seg(corners[2], corners[3])]

    def fn(xi, eta):
        return tfi(xi, eta, T, R)

    return _lattice("h", fn, n_xi, n_eta, centre_uv=c, alpha_deg=float(alpha_deg))


def c_grid(centre_uv, boundary_uv, n_xi: int = 33, n_eta: int = 65, *,
           start_deg: float = 0.0, end_deg: float = 180.0, param: str = "auto") -> Grid:
    """C-grid: an O-grid opened on an angular sector.

    ``T_0`` is the centre, ``T_1`` the boundary between the polar angles ``start_deg`` and
    ``end_deg`` (counter-clockwise), ``R_0`` and ``R_1`` the two cuts from the centre to the
    boundary. Lines ``ξ = const`` are open arcs (a C-type zigzag), ``η = const`` rays.
    """
    c = np.asarray(centre_uv, dtype=np.float64).reshape(2)
    span = (float(end_deg) - float(start_deg)) % 360.0 or 360.0
    Bc = boundary_curve(c, boundary_uv, param="angle" if param == "auto" else param) \
        if param != "arclength" else boundary_curve(c, boundary_uv, param="arclength")
    e0, e1 = float(start_deg) / 360.0, float(start_deg) / 360.0 + span / 360.0

    def T1(eta):
        return Bc(e0 + (e1 - e0) * np.asarray(eta, float))

    b0, b1 = T1(np.array([0.0]))[0], T1(np.array([1.0]))[0]

    def T0(eta):
        return np.broadcast_to(c, np.shape(eta) + (2,))

    def R0(xi):
        xi = np.asarray(xi, float)[..., None]
        return (1 - xi) * c + xi * b0

    def R1(xi):
        xi = np.asarray(xi, float)[..., None]
        return (1 - xi) * c + xi * b1

    def fn(xi, eta):
        return tfi(xi, eta, [T0, T1], [R0, R1])

    return _lattice("c", fn, n_xi, n_eta, centre_uv=c)


def jacobian(grid: Grid) -> FloatArray:
    """Signed area of every lattice cell, ``(n_xi − 1, n_eta − 1)``, by the cross product of its
    diagonals (twice the area of the cell quadrilateral). Positive everywhere = no fold."""
    P = grid.uv
    d1 = P[1:, 1:] - P[:-1, :-1]
    d2 = P[:-1, 1:] - P[1:, :-1]
    return d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
