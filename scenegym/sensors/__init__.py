"""Sensors: a spinning multi-beam LiDAR (range image + intensity per frame).

The Sensor -> world interface is :func:`make_lidar_source`; the casters are in
:mod:`scenegym.sensors.raycast` (numba, culled) with a brute-force numpy reference; the ground's
relief (curbs, camber, sloped terrain) in :mod:`scenegym.sensors.ground`; ``ground_lift`` puts
an actor on it in the ego frame, ``scene_terrain`` gives a scene's sloped terrain (the BEV
measures LiDAR heights from it).
"""

from __future__ import annotations

from scenegym.sensors.ground import GroundConfig, GroundRaster, Terrain, curb_lines
from scenegym.sensors.lidar import (
    ACTOR_PARTS,
    LidarSource,
    Sweep,
    actor_primitives,
    ground_lift,
    make_lidar_source,
    scene_terrain,
    structure_primitives,
    terrain_record,
)
from scenegym.sensors.materials import MaterialRaster, material_index
from scenegym.sensors.raycast import (
    GROUND,
    NO_HIT,
    Boxes3D,
    RayHits,
    cast_rays,
    cast_rays_reference,
)

__all__ = [
    "ACTOR_PARTS",
    "GROUND",
    "NO_HIT",
    "Boxes3D",
    "GroundConfig",
    "GroundRaster",
    "LidarSource",
    "MaterialRaster",
    "RayHits",
    "Sweep",
    "Terrain",
    "actor_primitives",
    "cast_rays",
    "cast_rays_reference",
    "curb_lines",
    "ground_lift",
    "make_lidar_source",
    "material_index",
    "scene_terrain",
    "terrain_record",
    "structure_primitives",
]
