"""The vector map in a replay: ``world/map/<layer>`` outlines and meshes, ``world/map/structures``.

Each shapely layer of ``MAP_LAYERS`` becomes static LineStrips3D (polygon rings, or the lines
themselves) a few millimetres above its own small z offset, so that coplanar layers do not
z-fight; the layers of ``FILLED_LAYERS`` also become a Mesh3D (a constrained Delaunay
triangulation); structures become solid Boxes3D coloured by material. World frame, metres.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr
import shapely

from scenegym.scene import MAP_LAYERS, MATERIALS, MapLayers
from scenegym.viz.palette import LAYER_COLORS, MATERIAL_COLORS
from scenegym.viz.shapes import boxes3d

__all__ = ["FILLED_LAYERS", "log_map"]

#: Polygon layers drawn as filled meshes as well as outlines.
FILLED_LAYERS: tuple[str, ...] = ("drivable", "parking", "sidewalks")

_LAYER_Z: dict[str, float] = {name: 0.01 * i for i, name in enumerate(MAP_LAYERS)}  # [m]
_OUTLINE_LIFT = 0.005  # [m] outlines above their layer's mesh


def _flatten(geometry: Any) -> np.ndarray:
    """Simple parts (points, lines, rings, polygons) of a geometry, collections unnested."""
    parts = shapely.get_parts(np.asarray([geometry], dtype=object))
    while parts.size and np.any(shapely.get_type_id(parts) >= 4):
        parts = shapely.get_parts(parts)
    result: np.ndarray = parts[~shapely.is_empty(parts)]
    return result


def _strips_of(geometry: Any, z: float) -> list[np.ndarray]:
    """Line strips float32 ``[n_i, 3]`` of a geometry: polygon rings, or the lines themselves."""
    parts = _flatten(geometry)
    kinds = shapely.get_type_id(parts)
    pieces = list(parts[(kinds == 1) | (kinds == 2)])
    polys = parts[kinds == 3]
    if polys.size:
        pieces += list(shapely.get_rings(polys))
    if not pieces:
        return []
    coords, index = shapely.get_coordinates(np.asarray(pieces, dtype=object), return_index=True)
    strips: list[np.ndarray] = []
    for c in np.split(coords, np.flatnonzero(np.diff(index)) + 1):
        if c.shape[0] >= 2:
            s = np.empty((c.shape[0], 3), dtype=np.float32)
            s[:, :2] = c
            s[:, 2] = z
            strips.append(s)
    return strips


def _mesh_of(geometry: Any, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated polygons of a geometry: ``(vertices f32 [3T, 3], triangles u32 [T, 3])``."""
    parts = _flatten(geometry)
    polys = parts[shapely.get_type_id(parts) == 3]
    empty = (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32))
    if polys.size == 0:
        return empty
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(polys))
    tris = tris[~shapely.is_empty(tris)]
    if tris.size == 0:
        return empty
    ring = shapely.get_coordinates(shapely.get_exterior_ring(tris)).reshape(-1, 4, 2)[:, :3]
    verts = np.empty((ring.shape[0] * 3, 3), dtype=np.float32)
    verts[:, :2] = ring.reshape(-1, 2)
    verts[:, 2] = z
    triangles = np.arange(verts.shape[0], dtype=np.uint32).reshape(-1, 3)
    return verts, triangles


def log_map(
    rec: rr.RecordingStream, map_layers: MapLayers, *, meshes: bool = True, static: bool = True
) -> None:
    """Log the vector map once, as static data (or at the current time).

    Args:
        rec: the recording.
        map_layers: the scene's map (world frame).
        meshes: also log the filled layers (``FILLED_LAYERS``) as triangle meshes.
        static: log static data; False logs at the current time, so that the next scene of a
            recording of several can replace the map (every entity is logged, empty if need be).
    """
    for name in MAP_LAYERS:
        geom = map_layers.layers[name]
        z = _LAYER_Z[name]
        color = LAYER_COLORS[name]
        strips = _strips_of(geom, z + _OUTLINE_LIFT)
        rec.log(f"world/map/{name}", rr.LineStrips3D(strips, colors=[color]), static=static)
        if meshes and name in FILLED_LAYERS:
            verts, tris = _mesh_of(geom, z)
            rec.log(
                f"world/map/{name}/mesh",
                rr.Mesh3D(
                    vertex_positions=verts,
                    triangle_indices=tris,
                    albedo_factor=[*color, 255],
                    face_rendering="DoubleSided",
                ),
                static=static,
            )
    st = map_layers.structures
    if len(st):
        mat = np.asarray(st.material, dtype=np.int64)
        colors = np.array([MATERIAL_COLORS[MATERIALS[m]] for m in mat], dtype=np.uint8)
        rec.log(
            "world/map/structures",
            boxes3d(
                np.asarray(st.boxes, dtype=np.float64),
                np.asarray(st.z, dtype=np.float64),
                colors=colors,
                class_ids=mat.astype(np.uint16),
                fill_mode="Solid",
            ),
            static=static,
        )
    elif not static:
        rec.log("world/map/structures", rr.Boxes3D(half_sizes=np.zeros((0, 3))))
