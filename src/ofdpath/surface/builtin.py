"""Analytic surfaces as triangle meshes: the built-in demo part, test fixtures and benchmarks.

Every builder returns ``V (n, 3) float64, F (m, 3) int64`` with the normals (right-hand
winding) pointing toward +Z where the surface faces +Z, so the arrays can go straight into
``mesh.from_arrays``.
"""

from __future__ import annotations

import numpy as np

from ofdpath._types import FloatArray, IntArray
from ofdpath.geom import face_cross


def grid_faces(nu: int, nv: int) -> IntArray:
    """Faces of an ``nu x nv`` vertex grid (row-major, u fastest), two triangles per cell.

    Returns
    -------
    F : (2 (nu-1) (nv-1), 3) int64, counter-clockwise seen from +Z when u ~ x and v ~ y.
    """
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="xy")
    a = (j * nu + i).ravel()
    b, c, d = a + 1, a + nu + 1, a + nu
    # Alternate the diagonal so that the mesh has no preferred direction.
    flip = ((i + j) % 2 == 1).ravel()
    t1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    t2 = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    return np.concatenate([t1, t2]).astype(np.int64)


def height_field(fn, x_range: tuple[float, float], y_range: tuple[float, float],
                 nx: int, ny: int) -> tuple[FloatArray, IntArray]:
    """Triangulated height field z = fn(x, y) on a regular ``nx x ny`` vertex grid."""
    x = np.linspace(*x_range, nx)
    y = np.linspace(*y_range, ny)
    X, Y = np.meshgrid(x, y, indexing="xy")
    Z = np.asarray(fn(X, Y), dtype=float) * np.ones_like(X)
    V = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    return V, grid_faces(nx, ny)


def plane(size: float = 50.0, n: int = 41) -> tuple[FloatArray, IntArray]:
    """Flat square of side ``size`` centred at the origin in z = 0."""
    h = size / 2
    return height_field(lambda x, y: 0.0 * x, (-h, h), (-h, h), n, n)


def sphere_cap(radius: float = 50.0, half_angle_deg: float = 40.0, n_rings: int = 40,
               *, concave: bool = False) -> tuple[FloatArray, IntArray]:
    """Spherical cap around the pole, seen from +Z.

    ``concave=False``: the outside of a sphere of ``radius`` (convex, curvature -1/radius with
    the paper's sign). ``concave=True``: the inside of a bowl (curvature +1/radius).
    Vertices lie exactly on the sphere; the mesh is a disk with one boundary loop.
    """
    th_max = np.radians(half_angle_deg)
    pts = [np.array([[0.0, 0.0]])]
    for k in range(1, n_rings + 1):
        m = 6 * k
        phi = np.arange(m) * 2 * np.pi / m
        th = th_max * k / n_rings
        pts.append(np.column_stack([np.full(m, th), phi]))
    tp = np.concatenate(pts)
    th, phi = tp[:, 0], tp[:, 1]
    # Triangulate in the projected disk (Delaunay of the azimuthal layout). scipy.spatial costs
    # 1.1 s of import (python -X importtime, after numpy and scipy.sparse) and only the cap
    # needs it (the demo surface does not).
    from scipy.spatial import Delaunay

    r2d = th / th_max
    xy = np.column_stack([r2d * np.cos(phi), r2d * np.sin(phi)])
    F = Delaunay(xy).simplices.astype(np.int64)
    z = radius * np.cos(th)
    V = np.column_stack([radius * np.sin(th) * np.cos(phi), radius * np.sin(th) * np.sin(phi), z])
    if concave:
        V[:, 2] = radius - z  # bowl: lowest at the pole, opening toward +Z
    return V, _wind_up(V, F)


def cylinder_patch(radius: float = 10.0, length: float = 40.0, half_angle_deg: float = 60.0,
                   n_around: int = 61, n_along: int = 81, *, concave: bool = False,
                   axis: str = "x") -> tuple[FloatArray, IntArray]:
    """Part of a cylinder of ``radius`` whose axis is along ``axis`` ('x' or 'y'), seen from +Z.

    Convex: the top of a round bar (curvature -1/radius across, 0 along the axis).
    Concave: the inside of a half-pipe (curvature +1/radius across).
    """
    a = np.radians(np.linspace(-half_angle_deg, half_angle_deg, n_around))
    s = np.linspace(-length / 2, length / 2, n_along)
    A, S = np.meshgrid(a, s, indexing="xy")
    c = radius * np.sin(A)
    z = radius * np.cos(A) if not concave else radius - radius * np.cos(A)
    if axis == "x":
        V = np.column_stack([S.ravel(), c.ravel(), z.ravel()])
    elif axis == "y":
        V = np.column_stack([c.ravel(), S.ravel(), z.ravel()])
    else:
        raise ValueError("axis must be 'x' or 'y'")
    return V, _wind_up(V, grid_faces(n_around, n_along))


def demo_surface(n: int = 121) -> tuple[FloatArray, IntArray]:
    """The built-in demo part: a 100 x 100 mm freeform patch like the paper's Example 1."""
    # A trough whose axis runs at 30 deg, with a gentle wave along it: the minimum-curvature
    # directions form one coherent family (the detector sees shear).
    a = np.radians(30.0)

    def z(x, y):
        u = (x - 50) * np.cos(a) + (y - 50) * np.sin(a)       # along the trough axis
        v = -(x - 50) * np.sin(a) + (y - 50) * np.cos(a)      # across it
        return 0.004 * v**2 + 2.0 * np.sin(u / 18.0)

    return height_field(z, (0.0, 100.0), (0.0, 100.0), n, n)


def _wind_up(V: FloatArray, F: IntArray) -> IntArray:
    """Flip faces whose normal points down so the surface faces +Z."""
    n = face_cross(V, F)
    down = n[:, 2] < 0
    F = F.copy()
    F[down] = F[down][:, ::-1]
    return F
