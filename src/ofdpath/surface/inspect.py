"""The ``inspect`` report of a mesh after intake: its size, curvature and flattening.

It serves the ``inspect`` command (SPEC §3): what intake found, the principal curvatures of
the interior vertices (:mod:`ofdpath.surface.curvature`) and the harmonic map onto the circle
(:mod:`ofdpath.surface.harmonic`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ofdpath.surface.curvature import Curvature, principal_curvature
from ofdpath.surface.harmonic import Flattening, harmonic
from ofdpath.surface.intake import Mesh


def inspect_report(mesh: Mesh) -> dict[str, Any]:
    """What intake found, with the keys of ``inspect --json`` (SPEC §3).

    ``components`` counts the connected components of the file (after welding; more than one
    only survives intake with ``largest_component``); ``manifold`` is always True because
    intake refuses non-manifold input. ``curvature`` summarises the principal curvatures of
    the interior vertices, ``flatten`` the harmonic map onto the circle.
    """
    return inspect_mesh(mesh)[0]


def inspect_mesh(mesh: Mesh) -> tuple[dict[str, Any], Curvature, Flattening]:
    """``(report, curvature, flattening)``: :func:`inspect_report` and what it measured."""
    rep: dict[str, Any] = {
        "vertices": int(len(mesh.V)),
        "faces": int(len(mesh.F)),
        "boundary_loops": len(mesh.boundary_loops),
        "components": int(mesh.intake.get("components_in", 1)),
        "manifold": True,
        "bbox_mm": [round(float(x), 6) for x in mesh.bbox_mm],
        "area_mm2": round(mesh.area_mm2, 6),
    }
    curv = principal_curvature(mesh.V, mesh.F, mesh.vertex_normals)
    inner = ~mesh.boundary_vertex
    if not inner.any():
        inner = np.ones(len(mesh.V), dtype=bool)
    k1, k2 = np.asarray(curv.k1)[inner], np.asarray(curv.k2)[inner]
    rep["curvature"] = {
        "k1_p50": float(np.median(k1)),
        "k2_p50": float(np.median(k2)),
        "abs_max": float(max(np.abs(k1).max(), np.abs(k2).max())),
    }
    flat = harmonic(mesh.V, mesh.F, mesh.boundary_loops[0], boundary="circle")
    rep["flatten"] = {
        "method": str(flat.method),
        "flipped": int(flat.flipped),
        "angle_distortion_p95": float(flat.angle_distortion_p95),
    }
    return rep, curv, flat
