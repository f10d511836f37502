"""The analysis stage: curvature -> flattening -> feed directions -> orientation field ->
pattern detection -> regions, for a mesh on the table. Returns the frozen :class:`Analysis`."""

from __future__ import annotations

from ofdpath.config import PlanConfig
from ofdpath.errors import MeshError
from ofdpath.field.moments import detect
from ofdpath.field.ofd import optimal_feed
from ofdpath.field.raster import rasterise
from ofdpath.field.regions import segment
from ofdpath.geom import sharp_corners
from ofdpath.machine.machines import Machine
from ofdpath.machine.timing import time_floor
from ofdpath.plan.products import Analysis
from ofdpath.plan.stages import StageTimer
from ofdpath.surface.curvature import principal_curvature
from ofdpath.surface.harmonic import harmonic
from ofdpath.surface.intake import Mesh
from ofdpath.surface.locate import SurfaceMap
from ofdpath.surface.proximity import MeshDistance

__all__ = ["analyse", "choose_flatten"]


def choose_flatten(mesh: Mesh) -> str:
    """``harmonic-square`` for a four-cornered outline (a patch), else ``harmonic-circle``."""
    loop = mesh.boundary_loops[0]
    return "harmonic-square" if len(sharp_corners(mesh.V[loop])) == 4 else "harmonic-circle"


def analyse(mesh: Mesh, config: PlanConfig, machine: Machine, *, square: bool = False,
            stage: StageTimer | None = None, part: Mesh | None = None) -> Analysis:
    """Curvature, flattening, feed directions, orientation field, detection and regions.

    Parameters
    ----------
    mesh : intake-validated and placed on the table (part coordinates, +Z toward the tool).
    config : the run's options (tool, ``flatten``, ``ofd``, ``field_size``).
    machine : the machine (the kinematic feed-direction mode reads its limits).
    square : also make the harmonic square map (iso-u / iso-v tracks run on it).
    stage : timer for the stages (curvature, flatten, feed_directions, field, detect, regions).
    part : the whole part when ``mesh`` is a selection of its faces (same coordinates): the
        obstacle of the collision and gouge checks.
    """
    stage = stage or StageTimer()
    V, F, N = mesh.V, mesh.F, mesh.vertex_normals
    with stage("curvature"):
        try:
            curvature = principal_curvature(V, F, N)
        except MeshError as exc:    # its messages name the arrays, not the file
            raise MeshError(f"{mesh.name}: {exc}") from None
    with stage("flatten"):
        method = config.flatten if config.flatten != "auto" else choose_flatten(mesh)
        boundary = "square" if method == "harmonic-square" else "circle"
        flattening = harmonic(V, F, mesh.boundary_loops[0], boundary=boundary)
        smap = SurfaceMap(V, F, flattening.uv, N, loops=mesh.boundary_loops)
        square_smap = None
        if boundary == "square":
            square_smap = smap
        elif square:
            sq = harmonic(V, F, mesh.boundary_loops[0], boundary="square")
            square_smap = SurfaceMap(V, F, sq.uv, N, loops=mesh.boundary_loops)
    # A flat or bull-nose cutter on a fixed axis: the widths are the axis's (+Z, the table's).
    tool_axis = (0.0, 0.0, 1.0) if not config.tool.is_ball and config.axis == "fixed" else None
    with stage("feed_directions"):
        feed = optimal_feed(curvature, tool=config.tool, mode=config.ofd, points=V, machine=machine,
                            axis=tool_axis)
    with stage("field"):
        field = rasterise(smap, feed, size=config.field_size)
    with stage("detect"):
        detection = detect(field.vx, field.vy, field.mask, with_map=True)
    with stage("regions"):
        regions = tuple(segment(field, detection))
    with stage("distance"):
        distance = MeshDistance(V, F)
        part_distance = MeshDistance(part.V, part.F) if part is not None else None
    return Analysis(mesh=mesh, config=config, machine=machine, curvature=curvature,
                    flattening=flattening, smap=smap, square_smap=square_smap, feed=feed,
                    field=field, detection=detection, regions=regions, distance=distance,
                    time_floor_s=time_floor(V, F, feed.mrr), part=part,
                    part_distance=part_distance, tool_axis=tool_axis)
