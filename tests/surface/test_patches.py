"""Setups and patches of a part: reach by the tilt range, every face to finish in a patch or
reported, patches one manifold piece each, seams overlapped."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from ofdpath.surface.intake import from_arrays, place_on_table
from ofdpath.surface.patches import (PLACEMENTS, face_components, reach_mask, split_setups)
from ofdpath.surface.select import submesh


def _sphere(radius=15.0):
    s = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return place_on_table(from_arrays(s.vertices, s.faces, name="sphere", closed=True))


def test_reach_mask_is_the_tilt_cone():
    n = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, np.sin(np.radians(110)),
                                                      np.cos(np.radians(110))]], float)
    assert reach_mask(n, np.eye(3), 120.0).tolist() == [True, False, True, True]
    assert reach_mask(n, np.eye(3), 90.0).tolist() == [True, False, False, False]
    flipped = PLACEMENTS[1].rotation
    assert reach_mask(n, flipped, 120.0).tolist() == [False, True, True, True]
    assert reach_mask(n, flipped, 60.0).tolist() == [False, True, False, False]


def test_components_of_a_face_mask():
    part = _sphere()
    up = part.face_normals[:, 2] > 0.5
    down = part.face_normals[:, 2] < -0.5
    n, lab = face_components(part.F, up | down)
    assert n == 2 and (lab[~(up | down)] == -1).all()
    assert len(np.unique(lab[up])) == 1 and len(np.unique(lab[down])) == 1


def test_closed_part_two_setups_cover_every_face_with_overlapping_seams():
    part = _sphere()
    fin = np.ones(len(part.F), bool)
    setups, unreached = split_setups(part.V, part.F, part.face_normals, part.face_areas, fin,
                                     tilt_max_deg=120.0, overlap_mm=4.0)
    assert len(setups) == 2 and len(unreached) == 0
    covered = np.zeros(len(part.F), int)
    for s in setups:
        assert len(s.patches) == 1
        faces = s.patches[0]
        covered[faces] += 1
        # Each patch: reachable in its placement, one manifold open surface.
        assert reach_mask(part.face_normals[faces], s.placement.rotation, 120.0).all()
        sub = submesh(part, faces)
        assert len(sub.F) == len(faces) and len(sub.boundary_loops) >= 1
    assert (covered >= 1).all()
    # The seam is overlapped: a band of faces in both patches, each within the overlap (and
    # the face or so the clean-up may add) of setup 1's own faces.
    both = np.flatnonzero(covered == 2)
    assert len(both) > 0
    own0 = setups[0].own
    c = part.V[part.F].mean(axis=1)
    d = np.linalg.norm(c[both][:, None] - c[own0][None], axis=2).min(axis=1)
    edge = np.linalg.norm(part.V[part.F] - part.V[np.roll(part.F, 1, axis=1)], axis=2).max()
    assert d.max() <= 4.0 + edge
    assert np.median(d) > 0.5


def test_a_cap_seen_from_above_is_one_setup_one_patch():
    part = _sphere()
    cap = part.face_normals[:, 2] > 0.2
    setups, unreached = split_setups(part.V, part.F, part.face_normals, part.face_areas, cap,
                                     tilt_max_deg=120.0, overlap_mm=4.0)
    assert len(setups) == 1 and len(unreached) == 0
    assert np.array_equal(np.sort(setups[0].patches[0]), np.flatnonzero(cap))


def test_one_placement_leaves_the_underside_unreached():
    part = _sphere()
    fin = np.ones(len(part.F), bool)
    setups, unreached = split_setups(part.V, part.F, part.face_normals, part.face_areas, fin,
                                     tilt_max_deg=120.0, overlap_mm=4.0,
                                     placements=PLACEMENTS[:1])
    assert len(setups) == 1
    nz = part.face_normals[unreached, 2]
    assert len(unreached) and (nz < np.cos(np.radians(115.0)) + 0.05).all()
    assert not np.isin(unreached, setups[0].patches[0]).any()
