"""Drop-cutter along the tool axis for every cutter shape: how far a cutter must move up its
axis to touch the mesh without cutting into it.

For each tool position (tip ``T``, unit axis ``u``) every triangle near the cutter is tested in
the cutter's frame (``z`` along ``u`` from the tip, ``ρ`` the distance from the axis), as
drop-cutter does it for a vertical axis (OpenCAMLib's vertex, facet and edge tests), here
along any axis and for the profile ``z(ρ) = 0`` for ``ρ <= a`` and
``rc - sqrt(rc² - (ρ - a)²)`` for ``a < ρ <= R`` (:mod:`ofdpath.machine.shape`):

* vertex: a vertex at ``(ρ, z)`` with ``ρ <= R`` needs the lift ``z - z(ρ)``;
* facet: the cutter touches the triangle's plane (unit normal ``m``, ``m_z > 0``) at its
  support point in ``-m``, ``(-a m_h/|m_h| - rc m_h, rc - rc m_z)``; if that point, lifted onto
  the plane, lies inside the triangle, the lift is exact;
* edge: the part of the edge over the flat bottom (``ρ <= a``, clipped exactly) needs its
  highest point's height; over the corner (``a < ρ <= R``) the edge is sampled every
  ``step_mm`` (the missed lift between samples is below ``step² / (8 rc)``), unless the
  stretch's higher end less the profile at its point nearest the axis cannot raise the lift
  found so far (:func:`_edge_bound`; the lifts are the same, the samples fewer).

The lift of a position is the largest over its triangles (0 when clear). Triangles are found
by a descent of the face hierarchy (:func:`drop_tree`: the Morton-ordered tree of
:func:`ofdpath.surface.proximity.face_bvh`, each node bounded by a sphere and a slab along its
mean normal) that skips every node that cannot lift the cutter above the lift found so far
(its top along the axis less the profile at its nearest point to the axis), or lies beyond the
footprint or the reach: the cost grows with the triangles near the contact, not with all
those under the disc (the plain search through a hash grid of their bounding spheres, tested
equal, visits all of these); positions run in parallel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ofdpath import _jit
from ofdpath._grid import cell_run, hash_grid
from ofdpath._types import BoolArray, FloatArray, IntArray
from ofdpath.config import ToolConfig
from ofdpath.surface.proximity import face_bvh, mesh_cached

prange = range


def _prof_py(rho, a, rc):
    if rho <= a:
        return 0.0
    d = rho - a
    if d >= rc:
        return rc
    return rc - math.sqrt(rc * rc - d * d)


def _tri_frame(V, F, f, tx, ty, tz, ax_, ay_, az_, bx_, by_, bz_, ux, uy, uz, px, py, pz):
    """Triangle ``f`` in the cutter frame of the position: ``px, py, pz`` (3,) filled."""
    for k in range(3):
        v = F[f, k]
        wx, wy, wz = V[v, 0] - tx, V[v, 1] - ty, V[v, 2] - tz
        px[k] = wx * ax_ + wy * ay_ + wz * az_
        py[k] = wx * bx_ + wy * by_ + wz * bz_
        pz[k] = wx * ux + wy * uy + wz * uz


def _tri_vertices(px, py, pz, a, rc, R, best):
    """The vertex test of a triangle in the cutter frame: the lift so far, raised."""
    for k in range(3):
        rho = math.sqrt(px[k] * px[k] + py[k] * py[k])
        if rho <= R:
            val = pz[k] - _prof_jit(rho, a, rc)
            if val > best:
                best = val
    return best


def _edge_bound(x0, y0, z0, dxe, dye, dze, aa, bb, s0, s1, a, rc):
    """The most the stretch ``s0 <= s <= s1`` of the edge ``p(s) = (x0, y0, z0) + s (dxe,
    dye, dze)`` (cutter frame; ``aa = dxe² + dye²``, ``bb = 2 (x0 dxe + y0 dye)``) can lift
    the cutter: its higher end less the profile at its point nearest the axis (the profile
    rises with ρ), with a margin for rounding."""
    sn = min(max(-bb / (2 * aa), s0), s1)
    xn, yn = x0 + sn * dxe, y0 + sn * dye
    rn = math.sqrt(xn * xn + yn * yn) * (1.0 - 1e-12) - 1e-12
    top = max(z0 + s0 * dze, z0 + s1 * dze)
    low = 0.0 if rn <= a else _prof_jit(rn, a, rc)
    return top - low + 1e-12 * (1.0 + abs(top))


def _tri_facet_edges(px, py, pz, a, rc, R, step, best):
    """The facet and edge tests of a triangle in the cutter frame: the lift so far, raised."""
    # Facet.
    e1x, e1y, e1z = px[1] - px[0], py[1] - py[0], pz[1] - pz[0]
    e2x, e2y, e2z = px[2] - px[0], py[2] - py[0], pz[2] - pz[0]
    mx = e1y * e2z - e1z * e2y
    my = e1z * e2x - e1x * e2z
    mz = e1x * e2y - e1y * e2x
    lm = math.sqrt(mx * mx + my * my + mz * mz)
    if lm > 1e-300:
        mx, my, mz = mx / lm, my / lm, mz / lm
        if mz < 0:
            mx, my, mz = -mx, -my, -mz
        if mz > 1e-9:
            sh = math.sqrt(mx * mx + my * my)
            if sh > 1e-12:
                qx = -a * mx / sh - rc * mx
                qy = -a * my / sh - rc * my
            else:
                qx = 0.0
                qy = 0.0
            qz0 = rc - rc * mz
            t = (mx * (px[0] - qx) + my * (py[0] - qy) + mz * (pz[0] - qz0)) / mz
            # Inside test in the xy projection (mz > 0: not degenerate).
            d0 = (px[1] - px[0]) * (qy - py[0]) - (py[1] - py[0]) * (qx - px[0])
            d1 = (px[2] - px[1]) * (qy - py[1]) - (py[2] - py[1]) * (qx - px[1])
            d2 = (px[0] - px[2]) * (qy - py[2]) - (py[0] - py[2]) * (qx - px[2])
            if (d0 >= 0 and d1 >= 0 and d2 >= 0) or (d0 <= 0 and d1 <= 0 and d2 <= 0):
                if t > best:
                    best = t
    # Edges.
    for k in range(3):
        k2 = (k + 1) % 3
        x0, y0, z0 = px[k], py[k], pz[k]
        dxe, dye, dze = px[k2] - x0, py[k2] - y0, pz[k2] - z0
        aa = dxe * dxe + dye * dye
        if aa < 1e-24:
            continue
        bb = 2.0 * (x0 * dxe + y0 * dye)
        c0 = x0 * x0 + y0 * y0
        # Over the flat bottom: |p(s)|² <= a².
        sa0, sa1 = 1.0, 0.0
        if a > 0:
            disc = bb * bb - 4 * aa * (c0 - a * a)
            if disc >= 0:
                sq = math.sqrt(disc)
                sa0 = max(0.0, (-bb - sq) / (2 * aa))
                sa1 = min(1.0, (-bb + sq) / (2 * aa))
                if sa0 <= sa1:
                    zz = max(z0 + sa0 * dze, z0 + sa1 * dze)
                    if zz > best:
                        best = zz
        # Over the corner: |p(s)| in (a, R], sampled.
        disc = bb * bb - 4 * aa * (c0 - R * R)
        if disc > 0 and rc > 0:
            sq = math.sqrt(disc)
            s0 = max(0.0, (-bb - sq) / (2 * aa))
            s1 = min(1.0, (-bb + sq) / (2 * aa))
            # A stretch wholly over the flat bottom has no sample over the
            # corner (the disc is convex).
            # A stretch that cannot raise the lift is not sampled (:func:`_edge_bound`).
            if s0 < s1 and not (sa0 <= s0 and s1 <= sa1) and \
                    _edge_bound_jit(x0, y0, z0, dxe, dye, dze, aa, bb, s0, s1, a, rc) > best:
                ln_e = (s1 - s0) * math.sqrt(aa)
                m = int(ln_e / step) + 2
                a2, R2 = a * a, R * R
                for j in range(m + 1):
                    s = s0 + (s1 - s0) * j / m
                    xx, yy = x0 + s * dxe, y0 + s * dye
                    r2 = xx * xx + yy * yy
                    if r2 > a2 and r2 <= R2:
                        val = z0 + s * dze - _prof_jit(math.sqrt(r2), a, rc)
                        if val > best:
                            best = val
    return best


def _tri_kept(cen, rad, f, cx, cy, cz, qr, tx, ty, tz, ux, uy, uz, floor, R):
    """``(kept, zc)``: whether triangle ``f`` is one the position tests (its bounding sphere
    meets the query sphere, reaches above the floor and within R of the axis), and the height
    of its centre along the axis."""
    dx = cen[f, 0] - cx
    dy = cen[f, 1] - cy
    dz = cen[f, 2] - cz
    if dx * dx + dy * dy + dz * dz > (qr + rad[f]) ** 2:
        return False, 0.0
    # Only triangles over the cutter's disc, above the floor.
    wx, wy, wz = cen[f, 0] - tx, cen[f, 1] - ty, cen[f, 2] - tz
    zc = wx * ux + wy * uy + wz * uz
    if zc + rad[f] < -floor:
        return False, zc
    rx, ry, rz = wx - zc * ux, wy - zc * uy, wz - zc * uz
    if rx * rx + ry * ry + rz * rz > (R + rad[f]) ** 2:
        return False, zc
    return True, zc


def _lift_py(T, U, E1, E2, V, F, cen, rad, order, ukeys, starts, origin, cs, a, rc, R, reach,
             step, floor, radmax, least, out):
    """The lift of every position over the triangles of the hash grid's cells round its axis
    (the plain search that :func:`_lift_bvh_py` is tested equal to)."""
    n = T.shape[0]
    for i in prange(n):
        tx, ty, tz = T[i, 0], T[i, 1], T[i, 2]
        ux, uy, uz = U[i, 0], U[i, 1], U[i, 2]
        ax_, ay_, az_ = E1[i, 0], E1[i, 1], E1[i, 2]
        bx_, by_, bz_ = E2[i, 0], E2[i, 1], E2[i, 2]
        # Query sphere: around the point 0.5 reach up the axis.
        cx, cy, cz = tx + 0.5 * reach * ux, ty + 0.5 * reach * uy, tz + 0.5 * reach * uz
        qr = math.sqrt((0.5 * reach) ** 2 + R * R)
        # Cells hold bounding-sphere centres: reach out by the largest radius too.
        qc = qr + radmax
        best = least
        px = np.empty(3)
        py = np.empty(3)
        pz = np.empty(3)
        # The centre of a triangle the tests below keep lies within R + radmax of the axis,
        # between zlo and zhi along it (the floor and the query sphere bound it): only the
        # cells within half a cell's diagonal of that capsule are visited.
        zlo = max(-(floor + radmax), 0.5 * reach - qr - radmax)
        zhi = 0.5 * reach + qr + radmax
        sx, sy, sz = tx + zlo * ux, ty + zlo * uy, tz + zlo * uz
        ln = zhi - zlo
        ex, ey, ez = sx + ln * ux, sy + ln * uy, sz + ln * uz
        cr = R + radmax + 0.8660254037844386 * cs
        i0 = int(math.floor((max(cx - qc, min(sx, ex) - cr) - origin[0]) / cs))
        i1 = int(math.floor((min(cx + qc, max(sx, ex) + cr) - origin[0]) / cs))
        j0 = int(math.floor((max(cy - qc, min(sy, ey) - cr) - origin[1]) / cs))
        j1 = int(math.floor((min(cy + qc, max(sy, ey) + cr) - origin[1]) / cs))
        k0 = int(math.floor((max(cz - qc, min(sz, ez) - cr) - origin[2]) / cs))
        k1 = int(math.floor((min(cz + qc, max(sz, ez) + cr) - origin[2]) / cs))
        # Two passes over the same triangles: the vertices first (cheap, and they bring the
        # lift near its value), then the facets and edges of the triangles that can exceed it.
        for pss in range(2):
            for ci in range(i0, i1 + 1):
                for cj in range(j0, j1 + 1):
                    for ck in range(k0, k1 + 1):
                        wx = origin[0] + (ci + 0.5) * cs - sx
                        wy = origin[1] + (cj + 0.5) * cs - sy
                        wz = origin[2] + (ck + 0.5) * cs - sz
                        zt = min(max(wx * ux + wy * uy + wz * uz, 0.0), ln)
                        wx, wy, wz = wx - zt * ux, wy - zt * uy, wz - zt * uz
                        if wx * wx + wy * wy + wz * wz > cr * cr:
                            continue
                        a0, a1 = _cell_run_jit(ukeys, starts, ci, cj, ck)
                        for s in range(a0, a1):
                            f = order[s]
                            kept, zc = _tri_kept_jit(cen, rad, f, cx, cy, cz, qr, tx, ty, tz,
                                                     ux, uy, uz, floor, R)
                            if not kept:
                                continue
                            # No point of the triangle lies higher than zc + rad, nor than
                            # its highest vertex, and the profile is never below 0: a
                            # triangle that cannot raise the lift is skipped.
                            if pss == 1 and zc + rad[f] <= best:
                                continue
                            _tri_frame_jit(V, F, f, tx, ty, tz, ax_, ay_, az_, bx_, by_, bz_,
                                           ux, uy, uz, px, py, pz)
                            if pss == 0:
                                best = _tri_vertices_jit(px, py, pz, a, rc, R, best)
                                continue
                            if max(pz[0], pz[1], pz[2]) <= best:
                                continue
                            best = _tri_facet_edges_jit(px, py, pz, a, rc, R, step, best)
        out[i] = best


def _node_bound(ND, k, tx, ty, tz, ux, uy, uz, cx, cy, cz, qc, a, rc, R):
    """The most any triangle of hierarchy node ``k`` can lift the cutter, or ``-inf`` where
    no triangle of it can be tested: an empty node, one beyond the query sphere grown by the
    largest bounding radius (``qc``), or one with no point within R of the axis.

    A node's row of ``ND`` is ``(centre c (3), radius r, unit normal n (3), lo, hi)``: its
    points lie in the sphere ``(c, r)`` and in the slab ``lo <= (p - c) . n <= hi``; along the
    axis ``u`` that puts them below ``zc + max(un lo, un hi) + r sqrt(1 - un²)`` (``un = u .
    n``); no point is nearer the axis than ``ρc - r``, and the profile rises with ρ: a lift
    ``z - z(ρ)`` is at most the top less the profile there."""
    r = ND[k, 3]
    if r < 0.0:
        return -np.inf
    dx, dy, dz = ND[k, 0] - cx, ND[k, 1] - cy, ND[k, 2] - cz
    qq = qc + r
    if dx * dx + dy * dy + dz * dz > qq * qq:
        return -np.inf
    wx, wy, wz = ND[k, 0] - tx, ND[k, 1] - ty, ND[k, 2] - tz
    zc = wx * ux + wy * uy + wz * uz
    rx, ry, rz = wx - zc * ux, wy - zc * uy, wz - zc * uz
    rho = math.sqrt(rx * rx + ry * ry + rz * rz) - r
    if rho > R + 1e-9 * (1.0 + r + R):
        return -np.inf
    un = ux * ND[k, 4] + uy * ND[k, 5] + uz * ND[k, 6]
    up = math.sqrt(max(0.0, 1.0 - un * un))
    top = zc + min(r, max(un * ND[k, 7], un * ND[k, 8]) + r * up)
    low = 0.0 if rho <= a else _prof_jit(rho, a, rc)
    return top - low + 1e-9 * (1.0 + abs(zc) + r)


def _tri_bound(px, py, pz, a, rc):
    """The most a triangle in the cutter frame can lift the cutter: its highest vertex less
    the profile at its point nearest the axis (0 where a vertex lies over the flat bottom)."""
    top = max(pz[0], pz[1], pz[2])
    r2 = min(px[0] * px[0] + py[0] * py[0], px[1] * px[1] + py[1] * py[1],
             px[2] * px[2] + py[2] * py[2])
    if r2 <= a * a:
        return top
    # The distance from the axis to the triangle's projection: 0 inside it, else to the
    # nearest edge.
    d0 = (px[1] - px[0]) * (0.0 - py[0]) - (py[1] - py[0]) * (0.0 - px[0])
    d1 = (px[2] - px[1]) * (0.0 - py[1]) - (py[2] - py[1]) * (0.0 - px[1])
    d2 = (px[0] - px[2]) * (0.0 - py[2]) - (py[0] - py[2]) * (0.0 - px[2])
    if (d0 >= 0 and d1 >= 0 and d2 >= 0) or (d0 <= 0 and d1 <= 0 and d2 <= 0):
        return top
    for k in range(3):
        k2 = (k + 1) % 3
        ex, ey = px[k2] - px[k], py[k2] - py[k]
        ee = ex * ex + ey * ey
        s = 0.0 if ee < 1e-300 else min(max(-(px[k] * ex + py[k] * ey) / ee, 0.0), 1.0)
        qx, qy = px[k] + s * ex, py[k] + s * ey
        r2 = min(r2, qx * qx + qy * qy)
    rho = math.sqrt(r2) * (1.0 - 1e-12) - 1e-12
    if rho <= a:
        return top
    return top - _prof_jit(rho, a, rc) + 1e-12 * (1.0 + abs(top))


def _lift_bvh_py(T, U, E1, E2, V, F, cen, rad, order, ND, first_leaf, leaf,
                 a, rc, R, reach, step, floor, radmax, least, out):
    """:func:`_lift_py` through the face hierarchy (:func:`drop_tree`): a depth-first descent,
    the most promising node first, that skips every node whose triangles cannot lift the
    cutter above the lift found so far (:func:`_node_bound`), lie beyond the query sphere or
    farther than R from the axis, and tests the triangles of the leaves as :func:`_lift_py`
    does, but for those whose bound (:func:`_tri_bound`) is no higher than the lift so far.
    The lift is a maximum, so it does not depend on the order in which the triangles raise
    it. The positions go in blocks of consecutive ones, each starting from the triangle that
    gave the position before it its lift (along a track, near)."""
    n = T.shape[0]
    m = F.shape[0]
    block = 32
    qr = math.sqrt((0.5 * reach) ** 2 + R * R)
    qc = qr + radmax
    for b in prange((n + block - 1) // block):
        stack = np.empty(256, np.int64)
        sb = np.empty(256)
        px = np.empty(3)
        py = np.empty(3)
        pz = np.empty(3)
        prev = -1
        for i in range(b * block, min(n, (b + 1) * block)):
            tx, ty, tz = T[i, 0], T[i, 1], T[i, 2]
            ux, uy, uz = U[i, 0], U[i, 1], U[i, 2]
            ax_, ay_, az_ = E1[i, 0], E1[i, 1], E1[i, 2]
            bx_, by_, bz_ = E2[i, 0], E2[i, 1], E2[i, 2]
            cx, cy, cz = tx + 0.5 * reach * ux, ty + 0.5 * reach * uy, tz + 0.5 * reach * uz
            best = least
            bf = -1
            if prev >= 0:
                kept, zc = _tri_kept_jit(cen, rad, prev, cx, cy, cz, qr, tx, ty, tz,
                                         ux, uy, uz, floor, R)
                if kept:
                    _tri_frame_jit(V, F, prev, tx, ty, tz, ax_, ay_, az_, bx_, by_, bz_,
                                   ux, uy, uz, px, py, pz)
                    best = _tri_vertices_jit(px, py, pz, a, rc, R, best)
                    best = _tri_facet_edges_jit(px, py, pz, a, rc, R, step, best)
                    bf = prev
            stack[0] = 0
            sb[0] = _node_bound_jit(ND, 0, tx, ty, tz, ux, uy, uz, cx, cy, cz, qc, a, rc, R)
            sp = 1
            while sp > 0:
                sp -= 1
                if sb[sp] <= best:
                    continue
                k = stack[sp]
                if k >= first_leaf:
                    j0 = (k - first_leaf) * leaf
                    for j in range(j0, min(j0 + leaf, m)):
                        f = order[j]
                        kept, zc = _tri_kept_jit(cen, rad, f, cx, cy, cz, qr, tx, ty, tz,
                                                 ux, uy, uz, floor, R)
                        if not kept:
                            continue
                        _tri_frame_jit(V, F, f, tx, ty, tz, ax_, ay_, az_, bx_, by_, bz_,
                                       ux, uy, uz, px, py, pz)
                        if _tri_bound_jit(px, py, pz, a, rc) <= best:
                            continue
                        b0 = best
                        best = _tri_vertices_jit(px, py, pz, a, rc, R, best)
                        best = _tri_facet_edges_jit(px, py, pz, a, rc, R, step, best)
                        if best > b0:
                            bf = f
                else:
                    l, r = 2 * k + 1, 2 * k + 2
                    zl = _node_bound_jit(ND, l, tx, ty, tz, ux, uy, uz, cx, cy, cz, qc, a, rc, R)
                    zr = _node_bound_jit(ND, r, tx, ty, tz, ux, uy, uz, cx, cy, cz, qc, a, rc, R)
                    if zl > zr:
                        l, r, zl, zr = r, l, zr, zl
                    # The more promising node on top of the stack: searched first.
                    if zl > best:
                        stack[sp] = l
                        sb[sp] = zl
                        sp += 1
                    if zr > best:
                        stack[sp] = r
                        sb[sp] = zr
                        sp += 1
            out[i] = best
            prev = bf


def _tree_nodes_py(V, F, order, lo, hi, first_leaf, leaf, ND):
    """Every node's sphere (its box's centre, the farthest vertex of its faces), the mean
    of its faces' normals (area-weighted) and the slab of its vertices along it; radius -1
    for an empty node."""
    m = F.shape[0]
    nodes = ND.shape[0]
    for k in prange(nodes):
        d = 0
        while (1 << (d + 1)) - 1 <= k:
            d += 1
        span = (first_leaf + 1) >> d
        l0 = (k - ((1 << d) - 1)) * span
        f0 = l0 * leaf
        f1 = min((l0 + span) * leaf, m)
        if f0 >= m:
            ND[k, 3] = -1.0
            continue
        cx = 0.5 * (lo[k, 0] + hi[k, 0])
        cy = 0.5 * (lo[k, 1] + hi[k, 1])
        cz = 0.5 * (lo[k, 2] + hi[k, 2])
        sx, sy, sz = 0.0, 0.0, 0.0
        r2 = 0.0
        for j in range(f0, f1):
            f = order[j]
            a, b, c = F[f, 0], F[f, 1], F[f, 2]
            e1x, e1y, e1z = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], V[b, 2] - V[a, 2]
            e2x, e2y, e2z = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], V[c, 2] - V[a, 2]
            sx += e1y * e2z - e1z * e2y
            sy += e1z * e2x - e1x * e2z
            sz += e1x * e2y - e1y * e2x
            for q in range(3):
                v = F[f, q]
                dx, dy, dz = V[v, 0] - cx, V[v, 1] - cy, V[v, 2] - cz
                r2 = max(r2, dx * dx + dy * dy + dz * dz)
        ln = math.sqrt(sx * sx + sy * sy + sz * sz)
        if ln > 1e-300:
            sx, sy, sz = sx / ln, sy / ln, sz / ln
        else:
            sx, sy, sz = 0.0, 0.0, 1.0
        dlo, dhi = np.inf, -np.inf
        for j in range(f0, f1):
            f = order[j]
            for q in range(3):
                v = F[f, q]
                t = (V[v, 0] - cx) * sx + (V[v, 1] - cy) * sy + (V[v, 2] - cz) * sz
                dlo = min(dlo, t)
                dhi = max(dhi, t)
        ND[k, 0], ND[k, 1], ND[k, 2] = cx, cy, cz
        ND[k, 3] = math.sqrt(r2) * (1.0 + 1e-12) + 1e-12
        ND[k, 4], ND[k, 5], ND[k, 6] = sx, sy, sz
        ND[k, 7] = dlo - 1e-12 * (1.0 + abs(dlo))
        ND[k, 8] = dhi + 1e-12 * (1.0 + abs(dhi))


@dataclass(frozen=True)
class DropTree:
    """The drop-cutter's face hierarchy: the topology and face order of
    :class:`ofdpath.surface.proximity.FaceBVH`, and per node a sphere ``(centre, radius)``
    (radius -1: empty), the unit mean normal and the slab ``[lo, hi]`` of its vertices along
    it, relative to the centre (the rows of ``nodes``)."""

    order: IntArray
    first_leaf: int
    leaf: int
    #: (nodes, 9): centre (3), radius, normal (3), lo, hi; one row per node, read together.
    nodes: FloatArray

    @property
    def centre(self) -> FloatArray:
        return self.nodes[:, 0:3]

    @property
    def radius(self) -> FloatArray:
        return self.nodes[:, 3]

    @property
    def normal(self) -> FloatArray:
        return self.nodes[:, 4:7]

    @property
    def lo(self) -> FloatArray:
        return self.nodes[:, 7]

    @property
    def hi(self) -> FloatArray:
        return self.nodes[:, 8]


def drop_tree(V: FloatArray, F: IntArray, *, compiled: bool = True) -> DropTree:
    """The :class:`DropTree` of the mesh, once per mesh (``compiled=False``: built by the
    plain Python kernel, and not kept)."""
    V = np.ascontiguousarray(V, float)
    F = np.ascontiguousarray(F, np.int64)

    def build():
        bvh = mesh_cached("bvh", V, F, lambda: face_bvh(V, F))
        ND = np.zeros((len(bvh.lo), 9))
        kern = _jit.compiled(globals(), ("_tree_nodes_py",), parallel=("_tree_nodes_py",))
        kern = kern[0] if (kern is not None and compiled) else _tree_nodes_py
        kern(V, F, bvh.order, bvh.lo, bvh.hi, bvh.first_leaf, bvh.leaf, ND)
        return DropTree(order=bvh.order, first_leaf=bvh.first_leaf, leaf=bvh.leaf, nodes=ND)

    return mesh_cached("drop-tree", V, F, build) if compiled else build()


_HELPERS = {"_prof_jit": "_prof_py", "_cell_run_jit": "cell_run", "_tri_frame_jit": "_tri_frame",
            "_tri_vertices_jit": "_tri_vertices", "_tri_facet_edges_jit": "_tri_facet_edges",
            "_tri_kept_jit": "_tri_kept", "_node_bound_jit": "_node_bound",
            "_tri_bound_jit": "_tri_bound", "_edge_bound_jit": "_edge_bound"}


def _kernel():
    return _jit.compiled(globals(), ("_lift_py",), parallel=("_lift_py",), helpers=_HELPERS)[0]


def _bvh_kernel():
    return _jit.compiled(globals(), ("_lift_bvh_py",), parallel=("_lift_bvh_py",),
                         helpers=_HELPERS)[0]


_prof_jit = _prof_py
_cell_run_jit = cell_run
_tri_frame_jit = _tri_frame
_tri_vertices_jit = _tri_vertices
_tri_facet_edges_jit = _tri_facet_edges
_tri_kept_jit = _tri_kept
_node_bound_jit = _node_bound
_tri_bound_jit = _tri_bound
_edge_bound_jit = _edge_bound


def _frames(U: FloatArray) -> tuple[FloatArray, FloatArray]:
    ref = np.where(np.abs(U[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    e1 = np.cross(U, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(U, e1)
    return e1, e2


def _spheres(V: FloatArray, F: IntArray) -> tuple[FloatArray, FloatArray]:
    """The triangles' bounding spheres ``(centre (m, 3), radius (m,))`` (centroid, farthest
    vertex), once per mesh."""
    def build():
        tri = V[F]
        cen = tri.mean(axis=1)
        rad = np.linalg.norm(tri - cen[:, None, :], axis=2).max(axis=1)
        return np.ascontiguousarray(cen), np.ascontiguousarray(rad + 0.0)

    return mesh_cached("dropcutter-spheres", V, F, build)


def axial_lift(tool: ToolConfig, V: FloatArray, F: IntArray, tip: FloatArray, axis: FloatArray,
               *, reach_mm: float | None = None, step_mm: float = 0.05,
               floor_mm: float = 1.0, least_mm: float | None = None, search: str = "tree",
               compiled: bool = True) -> FloatArray:
    """Signed lift (mm) along each axis that makes the cutter at ``tip`` touch the mesh
    without cutting into it (positive: it cuts in now; ``-1e300`` where no triangle is within
    ``reach_mm`` above the tip, default 4 R, or higher than ``floor_mm`` below it).

    ``least_mm``: for a caller that acts only on lifts above it, ``max(lift, least_mm)``
    (the same lifts above it, ``least_mm`` for the others): the search then skips every
    triangle that cannot lift the cutter more than that (most, where the cutter is clear).

    ``search``: ``"tree"`` descends the face hierarchy (:func:`_lift_bvh_py`), ``"grid"``
    visits every triangle round the axis (:func:`_lift_py`); both test the same triangles the
    same way and give the same lifts. ``compiled=False`` runs the plain Python kernel."""
    V = np.ascontiguousarray(V, float)
    F = np.ascontiguousarray(F, np.int64)
    T = np.ascontiguousarray(tip, float).reshape(-1, 3)
    U = np.asarray(axis, float).reshape(-1, 3)
    U = np.ascontiguousarray(U / np.linalg.norm(U, axis=1, keepdims=True))
    n = len(T)
    out = np.full(n, -np.inf)
    if n == 0 or len(F) == 0:
        return out
    if search not in ("tree", "grid"):
        raise ValueError(f"axial_lift: search must be 'tree' or 'grid', not {search!r}")
    R, rc, a = tool.radius_mm, tool.corner_radius_mm, tool.core_radius_mm
    reach = 4.0 * R if reach_mm is None else float(reach_mm)
    cen, rad = _spheres(V, F)
    E1, E2 = _frames(U)
    E1, E2 = np.ascontiguousarray(E1), np.ascontiguousarray(E2)
    least = -1e300 if least_mm is None else float(least_mm)
    tail = (float(a), float(rc), float(R), float(reach), float(step_mm), float(floor_mm),
            float(rad.max()), least, out)
    if search == "tree":
        t = drop_tree(V, F, compiled=compiled)
        kern = _bvh_kernel() if compiled else None
        (kern or _lift_bvh_py)(T, U, E1, E2, V, F, cen, rad, t.order, t.nodes, t.first_leaf,
                               t.leaf, *tail)
        return out
    cs = max(R, float(np.median(rad)) * 4.0)
    origin = cen.min(axis=0) - 4 * cs
    g = hash_grid(cen, cs, origin, float((cen.max(axis=0) - origin).max()))
    # Bounding radii enter the cell range: grow the query by the largest.
    kern = _kernel() if compiled else None
    (kern or _lift_py)(T, U, E1, E2, V, F, cen, rad, g.order, g.ukeys, g.starts, g.origin,
                       g.cs, *tail)
    return out


def drop_clear(tool: ToolConfig, V: FloatArray, F: IntArray, tip: FloatArray, axis: FloatArray,
               *, tol_mm: float = 0.001, max_lift_mm: float | None = None,
               reach_mm: float | None = None) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Tips lifted along their axes until the cutter no longer cuts into the mesh.

    Returns ``(tip, lift_mm, ok)``: the new tips, the lift (0 where clear within ``tol_mm``)
    and False where the lift would exceed ``max_lift_mm`` (default 3 R): not machinable there.
    ``reach_mm``: how far above the tip the footprint is searched (:func:`axial_lift`).
    """
    tip = np.asarray(tip, float)
    axis = np.asarray(axis, float)
    lift = axial_lift(tool, V, F, tip, axis, reach_mm=reach_mm, least_mm=tol_mm)
    lift = np.where(lift > tol_mm, lift, 0.0)
    max_lift = 3.0 * tool.radius_mm if max_lift_mm is None else float(max_lift_mm)
    ok = lift <= max_lift
    u = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    return tip + lift[:, None] * u, lift, ok


def refine_drop(tool: ToolConfig, V: FloatArray, F: IntArray, tip: FloatArray, axis: FloatArray,
                link, *, tol_mm: float = 0.002, rounds: int = 6, probes: int = 7,
                reach_mm: float | None = None):
    """Insert points where the cutter, moving between two tool positions (tip on the chord,
    axis turning with it), would cut into the mesh: the chord over a dome, or the corner
    swinging down while the axis turns. Each round probes every fed segment (``link`` of its
    end != 2) at ``probes`` interior fractions with :func:`axial_lift` and inserts the
    deepest probe, lifted, where it cuts in by more than ``tol_mm``; the two new segments are
    probed again in the next round.

    Returns ``(pos, tip, axis, lift_mm)``: ``pos (M,)`` the position of each point in the
    original indexing (fractions for inserted points), the tips, axes and lifts of the
    inserted points (0 for the original ones).
    """
    tip = np.asarray(tip, float)
    axis = np.asarray(axis, float)
    link = np.asarray(link)
    pos = np.arange(len(tip), dtype=float)
    lift = np.zeros(len(tip))
    fed = np.concatenate([[False], link[1:] != 2])
    fr = np.arange(1, probes + 1) / (probes + 1)
    for _ in range(rounds):
        seg = np.flatnonzero(fed[1:])
        if not len(seg):
            break
        f = np.tile(fr, len(seg))
        k = np.repeat(seg, probes)
        mt = (1 - f)[:, None] * tip[k] + f[:, None] * tip[k + 1]
        ma = (1 - f)[:, None] * axis[k] + f[:, None] * axis[k + 1]
        ma /= np.linalg.norm(ma, axis=1, keepdims=True)
        # Only probes deeper than tol_mm are acted on (the deepest of each segment).
        lf = axial_lift(tool, V, F, mt, ma, reach_mm=reach_mm,
                        least_mm=tol_mm).reshape(len(seg), probes)
        lf = np.where(np.isfinite(lf), lf, -np.inf)
        j = np.argmax(lf, axis=1)
        worst = lf[np.arange(len(seg)), j]
        bad = worst > tol_mm
        if not bad.any():
            break
        sb = seg[bad]
        row = np.flatnonzero(bad) * probes + j[bad]
        new_tip = mt[row] + worst[bad, None] * ma[row]
        new_pos = pos[sb] + fr[j[bad]] * (pos[sb + 1] - pos[sb])
        order = np.argsort(np.concatenate([pos, new_pos]), kind="stable")
        tip = np.concatenate([tip, new_tip])[order]
        axis = np.concatenate([axis, ma[row]])[order]
        lift = np.concatenate([lift, worst[bad]])[order]
        pos = np.concatenate([pos, new_pos])[order]
        # Only the two halves of a split segment are probed again.
        idx = np.flatnonzero(np.isin(pos, new_pos))
        again = np.zeros(len(pos), bool)
        again[idx] = True
        again[np.clip(idx + 1, 0, len(pos) - 1)] = True
        fed = again & _fed_of(pos, link)
        fed[0] = False
    return pos, tip, axis, lift


def _fed_of(pos: FloatArray, link) -> BoolArray:
    """Fed flags of the refined points: a point inherits the link of the original point at
    or after it (inserted points lie inside fed segments)."""
    nxt = np.ceil(pos - 1e-12).astype(np.int64)
    return np.asarray(link)[nxt] != 2
