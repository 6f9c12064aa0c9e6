"""``log_*`` functions: a Scene, its LiDAR, ground truth, BEV tensors and predictions in Rerun.

Entity layout (all 3D entities in the world frame, z up, metres):

- ``world``: view coordinates (static).
- ``world/map/<layer>``: each shapely layer of ``MAP_LAYERS`` as LineStrips3D (polygon outlines,
  or the lines themselves); ``world/map/<layer>/mesh`` a Mesh3D of the filled layers
  (``FILLED_LAYERS``); ``world/map/structures`` Boxes3D coloured by material. All static.
- ``world/ego``: Transform3D of the SDV box per frame; ``world/ego/box`` its box (static, in
  the ego frame, so it follows the transform).
- ``world/lidar``: Points3D of the sweep, transformed from the ego frame into the world, coloured
  by height or intensity.
- ``world/actors/gt``: one batched Boxes3D per frame (valid actors other than the SDV), labelled
  with class and id; ``world/actors/gt_future``: one batched LineStrips3D of their future centres.
- ``world/predictions/<name>/{boxes,trajectories,orfp}``, ``world/predictions/gt/{boxes,future}``.
- ``bev/{map,drivable,lidar}``: the BEV tensors as images (x forward = up, y left = left);
  ``bev/gt``, ``bev/predictions`` box outlines in pixel coordinates.
- ``metrics/scene/*``, ``metrics/<name>/*``: per-frame scalars.

Timelines: ``frame`` (sequence) and ``time`` (duration, ``frame * dt`` seconds).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Iterable, Sequence
from typing import Any

import numba
import numpy as np
import pyarrow as pa
import rerun as rr
import shapely

from scenegym.geometry import box_corners, boxes_world_to_frame
from scenegym.presets import Preset, get_preset
from scenegym.scene import ACTOR_CLASSES, MAP_LAYERS, MATERIALS, MapLayers, Scene
from scenegym.viz.recording import set_frame

__all__ = [
    "CLASS_COLORS",
    "DEFAULT_LIDAR_VOXEL",
    "FILLED_LAYERS",
    "LAYER_COLORS",
    "SweepProjector",
    "colormap",
    "lidar_to_world",
    "log_bev",
    "log_frame",
    "log_map",
    "log_predictions",
    "log_scene",
    "log_scene_static",
    "voxel_downsample",
    "voxel_downsample_reference",
]

#: Default voxel [m] for thinning the LiDAR before logging: near rings are oversampled (a few cm
#: between returns), and thinning them keeps a 20 s cpu-preset replay within its 50 MB budget.
DEFAULT_LIDAR_VOXEL = 0.2  # [m]

#: RGB per actor class (``ACTOR_CLASSES`` order).
CLASS_COLORS: tuple[tuple[int, int, int], ...] = (
    (70, 140, 255),  # car
    (0, 200, 200),  # suv
    (255, 165, 0),  # truck
    (200, 90, 255),  # bus
)
EGO_COLOR = (40, 230, 80)
PARKED_COLOR = (150, 150, 150)
GT_FUTURE_COLOR = (255, 255, 255)
ORFP_COLOR = (255, 30, 30)
PREDICTION_COLORS: tuple[tuple[int, int, int], ...] = (
    (255, 220, 0),
    (255, 80, 200),
    (0, 255, 200),
    (255, 120, 40),
)

#: RGB per map layer, in 3D and in the BEV composite.
LAYER_COLORS: dict[str, tuple[int, int, int]] = {
    "drivable": (85, 85, 90),
    "lane_surfaces": (110, 110, 120),
    "lane_boundaries": (230, 230, 230),
    "markings": (250, 220, 60),
    "centerlines": (90, 160, 255),
    "junctions": (200, 120, 60),
    "parking": (60, 120, 200),
    "sidewalks": (170, 150, 120),
}
#: Polygon layers drawn as filled meshes as well as outlines.
FILLED_LAYERS: tuple[str, ...] = ("drivable", "parking", "sidewalks")
# Small offsets [m] so that coplanar layers do not z-fight.
_LAYER_Z: dict[str, float] = {name: 0.01 * i for i, name in enumerate(MAP_LAYERS)}

MATERIAL_COLORS: dict[str, tuple[int, int, int]] = {
    "asphalt": (80, 80, 80),
    "lane_paint": (240, 240, 240),
    "concrete": (180, 180, 170),
    "grass": (60, 170, 60),
    "vehicle_body": (70, 140, 255),
    "building": (190, 120, 90),
    "pole": (200, 200, 200),
    "vegetation": (40, 130, 40),
}

_CMAP_ANCHORS = np.array(
    [[48, 18, 59], [40, 120, 240], [30, 220, 170], [160, 250, 50], [250, 180, 40], [200, 30, 10]],
    dtype=np.float64,
)
_CMAP_LUT: np.ndarray = np.stack(
    [
        np.interp(
            np.linspace(0, 1, 256), np.linspace(0, 1, len(_CMAP_ANCHORS)), _CMAP_ANCHORS[:, c]
        )
        for c in range(3)
    ],
    axis=-1,
).astype(np.uint8)


_CMAP_PACKED: np.ndarray = (
    (_CMAP_LUT[:, 0].astype(np.uint32) << 24)
    | (_CMAP_LUT[:, 1].astype(np.uint32) << 16)
    | (_CMAP_LUT[:, 2].astype(np.uint32) << 8)
    | np.uint32(255)
)


def colormap(values: np.ndarray, lo: float, hi: float, *, packed: bool = False) -> np.ndarray:
    """Map values to colours with a blue-green-red ramp.

    Args:
        values: float array ``[N]``.
        lo, hi: the values mapped to the two ends of the ramp.
        packed: return Rerun's packed ``0xRRGGBBAA`` uint32 (much faster to log).

    Returns:
        uint8 ``[N, 3]`` RGB, or uint32 ``[N]`` if ``packed``.
    """
    if not hi > lo:
        raise ValueError(f"colormap needs hi > lo, got lo={lo}, hi={hi}")
    t = (np.asarray(values, dtype=np.float32) - lo) * (255.0 / (hi - lo))
    idx = np.clip(np.nan_to_num(t, nan=0.0), 0, 255).astype(np.uint8)
    return _CMAP_PACKED[idx] if packed else _CMAP_LUT[idx]


def _np(x: Any, dtype: Any = np.float64) -> np.ndarray:
    """numpy view of an array or a torch tensor."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _yaw_quaternions(theta: np.ndarray) -> np.ndarray:
    """xyzw quaternions ``[N, 4]`` of rotations by ``theta [N]`` [rad] about +z."""
    half = 0.5 * np.asarray(theta, dtype=np.float64)
    q = np.zeros(half.shape + (4,), dtype=np.float32)
    q[..., 2] = np.sin(half)
    q[..., 3] = np.cos(half)
    return q


def _boxes3d(
    boxes: np.ndarray,
    z: np.ndarray,
    *,
    colors: Any = None,
    labels: Sequence[str] | None = None,
    class_ids: np.ndarray | None = None,
    fill_mode: Any = None,
) -> rr.Boxes3D:
    """Boxes3D from 2D boxes ``[N, 5]`` and ``z [N, 2]`` as ``(z_bottom, h)``."""
    centers = np.empty((boxes.shape[0], 3), dtype=np.float32)
    centers[:, :2] = boxes[:, :2]
    centers[:, 2] = z[:, 0] + 0.5 * z[:, 1]
    half = np.empty_like(centers)
    half[:, 0] = 0.5 * boxes[:, 2]
    half[:, 1] = 0.5 * boxes[:, 3]
    half[:, 2] = 0.5 * z[:, 1]
    return rr.Boxes3D(
        centers=centers,
        half_sizes=half,
        quaternions=_yaw_quaternions(boxes[:, 4]),
        colors=colors,
        labels=labels,
        class_ids=class_ids,
        fill_mode=fill_mode,
    )


# --------------------------------------------------------------------------------------------
# Map


def _flatten(geometry: Any) -> np.ndarray:
    """Simple parts (points, lines, rings, polygons) of a geometry, collections unnested."""
    parts = shapely.get_parts(np.asarray([geometry], dtype=object))
    while parts.size and np.any(shapely.get_type_id(parts) >= 4):
        parts = shapely.get_parts(parts)
    return parts[~shapely.is_empty(parts)]


def _strips_of(geometry: Any, z: float) -> list[np.ndarray]:
    """Line strips ``[n_i, 3]`` of a shapely geometry: polygon rings, or the lines themselves."""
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
    """Triangulation of the polygons of a geometry: ``(vertices [3T, 3], triangles [T, 3])``."""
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


def log_map(rec: rr.RecordingStream, map_layers: MapLayers, *, meshes: bool = True) -> None:
    """Log the vector map once, as static data.

    Args:
        rec: the recording.
        map_layers: the scene's map (world frame).
        meshes: also log the filled layers (``FILLED_LAYERS``) as triangle meshes.
    """
    for name in MAP_LAYERS:
        geom = map_layers.layers[name]
        z = _LAYER_Z[name]
        strips = _strips_of(geom, z + 0.005)
        color = LAYER_COLORS[name]
        rec.log(f"world/map/{name}", rr.LineStrips3D(strips, colors=[color]), static=True)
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
                static=True,
            )
    st = map_layers.structures
    if len(st):
        mat = np.asarray(st.material, dtype=np.int64)
        colors = np.array([MATERIAL_COLORS[MATERIALS[m]] for m in mat], dtype=np.uint8)
        rec.log(
            "world/map/structures",
            _boxes3d(
                np.asarray(st.boxes, dtype=np.float64),
                np.asarray(st.z, dtype=np.float64),
                colors=colors,
                class_ids=mat.astype(np.uint16),
                fill_mode="Solid",
            ),
            static=True,
        )


def log_scene_static(rec: rr.RecordingStream, scene: Scene, *, meshes: bool = True) -> None:
    """Everything about a scene that does not change: axes, class legend, map, SDV box, series.

    Args:
        rec: the recording.
        scene: the scene.
        meshes: log the filled map layers as meshes too.
    """
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    legend = rr.AnnotationContext(
        [(i, name, CLASS_COLORS[i]) for i, name in enumerate(ACTOR_CLASSES)]
    )
    rec.log("world/actors", legend, static=True)
    rec.log("world/predictions", legend, static=True)
    rec.log(
        "world/map/structures",
        rr.AnnotationContext([(i, m, MATERIAL_COLORS[m]) for i, m in enumerate(MATERIALS)]),
        static=True,
    )
    log_map(rec, scene.map, meshes=meshes)
    ego = scene.ego_index
    size = scene.boxes[:, ego, 2:4]
    size = size[np.all(np.isfinite(size), axis=-1)]
    length, width = size[0] if size.size else (4.5, 1.9)
    ego_box = np.array([[0.0, 0.0, length, width, 0.0]])
    rec.log(
        "world/ego/box",
        _boxes3d(ego_box, np.asarray(scene.z[ego : ego + 1]), colors=[EGO_COLOR], labels=["SDV"]),
        static=True,
    )
    for key, color in (("ego_speed", EGO_COLOR), ("actors", (200, 200, 200))):
        rec.log(f"metrics/scene/{key}", rr.SeriesLines(colors=[color], names=[key]), static=True)
    rec.log("metrics/scene/lidar_points", rr.SeriesLines(names=["lidar_points"]), static=True)


# --------------------------------------------------------------------------------------------
# LiDAR


@numba.njit(cache=True)
def _voxel_first(points: np.ndarray, voxel: float) -> np.ndarray:  # pragma: no cover - compiled
    """Indices (increasing) of the first point of each voxel; open-addressing hash of voxel keys."""
    n = points.shape[0]
    lo = np.full(3, np.iinfo(np.int64).max, dtype=np.int64)
    hi = np.full(3, np.iinfo(np.int64).min, dtype=np.int64)
    cells = np.empty((n, 3), dtype=np.int64)
    for i in range(n):
        for c in range(3):
            v = np.int64(np.floor(np.float64(points[i, c]) / voxel))
            cells[i, c] = v
            lo[c] = min(lo[c], v)
            hi[c] = max(hi[c], v)
    span_y = hi[1] - lo[1] + 1
    span_z = hi[2] - lo[2] + 1
    bits = 1
    while (1 << bits) < 2 * n:
        bits += 1
    mask = (1 << bits) - 1
    shift = np.uint64(64 - bits)
    table = np.full(1 << bits, -1, dtype=np.int64)
    keys = np.empty(n, dtype=np.int64)
    keep = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        k = ((cells[i, 0] - lo[0]) * span_y + (cells[i, 1] - lo[1])) * span_z + (
            cells[i, 2] - lo[2]
        )
        keys[i] = k
        # Fibonacci hashing: the high bits of k * 2^64 / phi spread neighbouring voxels apart.
        h = np.int64((np.uint64(k) * np.uint64(11400714819323198485)) >> shift)
        while True:
            j = table[h]
            if j < 0:
                table[h] = i
                keep[m] = i
                m += 1
                break
            if keys[j] == k:
                break
            h = (h + 1) & mask
    return keep[:m]


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of the first point (in input order) of each occupied voxel.

    Args:
        points: float ``[P, >=3]`` (only x, y, z are used) [m], finite.
        voxel: voxel edge [m], positive.

    Returns:
        int64 ``[Q]`` increasing indices into ``points``.
    """
    if not voxel > 0:
        raise ValueError(f"voxel must be positive, got {voxel!r}")
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points must have shape [P, >=3], got {p.shape}")
    if p.shape[0] == 0:
        return np.zeros((0,), dtype=np.int64)
    xyz = np.ascontiguousarray(p[:, :3], dtype=np.float64)
    ext = (xyz.max(axis=0) - xyz.min(axis=0)) / voxel + 2
    if not np.all(np.isfinite(ext)) or float(np.prod(ext)) >= 2.0**62:
        raise ValueError(f"points must be finite and span < 2^62 voxels of {voxel} m")
    return _voxel_first(xyz, float(voxel))


def voxel_downsample_reference(points: np.ndarray, voxel: float) -> np.ndarray:
    """Plain-loop reference of ``voxel_downsample`` (for tests)."""
    if not voxel > 0:
        raise ValueError(f"voxel must be positive, got {voxel!r}")
    seen: set[tuple[int, int, int]] = set()
    keep = []
    for i, row in enumerate(np.asarray(points, dtype=np.float64)):
        key = (
            math.floor(row[0] / voxel),
            math.floor(row[1] / voxel),
            math.floor(row[2] / voxel),
        )
        if key not in seen:
            seen.add(key)
            keep.append(i)
    return np.asarray(keep, dtype=np.int64)


class SweepProjector:
    """Range images to ego-frame points with the sensor's trigonometry tabulated once.

    The fast path of ``Scene.lidar`` (same points, same order, float32 arithmetic).

    Args:
        beam_angles: float ``[B]`` vertical beam angles [rad].
        azimuths: float ``[Az]`` column azimuths [rad], ego frame.
        sensor_offset: float ``[3]`` sensor position in the ego frame [m].
    """

    def __init__(
        self, beam_angles: np.ndarray, azimuths: np.ndarray, sensor_offset: np.ndarray
    ) -> None:
        el = np.asarray(beam_angles, dtype=np.float64)[:, None]
        az = np.asarray(azimuths, dtype=np.float64)[None, :]
        self.offset = np.asarray(sensor_offset, dtype=np.float32).reshape(3)
        shape = (el.shape[0], az.shape[1])
        self.dirs = np.stack(
            [
                np.cos(el) * np.cos(az),
                np.cos(el) * np.sin(az),
                np.broadcast_to(np.sin(el), shape),
            ]
        ).astype(np.float32)  # [3, B, Az]

    @classmethod
    def for_scene(cls, scene: Scene) -> SweepProjector:
        """The projector of a scene's sensor (cached per scene)."""
        proj = _PROJECTORS.get(scene)
        if proj is None:
            if scene.beam_angles is None or scene.azimuths is None or scene.sensor_offset is None:
                raise ValueError(
                    "scene has no sensor tables (beam_angles, azimuths, sensor_offset)"
                )
            proj = cls(scene.beam_angles, scene.azimuths, scene.sensor_offset)
            _PROJECTORS[scene] = proj
        return proj

    def __call__(self, rng: np.ndarray, intensity: np.ndarray) -> np.ndarray:
        """``(range [B, Az] m, intensity uint8 [B, Az])`` -> float32 ``[P, 4]`` (x, y, z, i in [0, 1])."""
        if rng.shape != self.dirs.shape[1:] or intensity.shape != rng.shape:
            raise ValueError(
                f"range and intensity must be {list(self.dirs.shape[1:])}, "
                f"got {list(rng.shape)} and {list(intensity.shape)}"
            )
        hit = rng > 0
        r = rng[hit].astype(np.float32)
        pts = np.empty((r.shape[0], 4), dtype=np.float32)
        for c in range(3):
            pts[:, c] = self.offset[c] + r * self.dirs[c][hit]
        pts[:, 3] = intensity[hit].astype(np.float32) * np.float32(1 / 255)
        return pts


_PROJECTORS: weakref.WeakKeyDictionary[Scene, SweepProjector] = weakref.WeakKeyDictionary()


def lidar_to_world(points: np.ndarray, ego_pose: np.ndarray) -> np.ndarray:
    """Move ego-frame points ``[P, >=3]`` into the world by ``ego_pose = (x, y, theta)``.

    The ego frame sits on the ground (z = 0), so z is unchanged.

    Returns:
        float32 ``[P, 3]`` world-frame ``(x, y, z)`` [m].
    """
    p = np.asarray(points)
    c, s = math.cos(float(ego_pose[2])), math.sin(float(ego_pose[2]))
    out = np.empty((p.shape[0], 3), dtype=np.float32)
    x, y = p[:, 0], p[:, 1]
    out[:, 0] = float(ego_pose[0]) + c * x - s * y
    out[:, 1] = float(ego_pose[1]) + s * x + c * y
    out[:, 2] = p[:, 2]
    return out


_COLOR_BY = ("height", "intensity")


def _log_lidar(
    rec: rr.RecordingStream,
    points_ego: np.ndarray,
    ego_pose: np.ndarray,
    *,
    color_by: str,
    lidar_voxel: float | None,
) -> int:
    if lidar_voxel:
        points_ego = points_ego[voxel_downsample(points_ego, lidar_voxel)]
    world = lidar_to_world(points_ego, ego_pose)
    if color_by == "height":
        colors = colormap(points_ego[:, 2], -0.3, 4.0, packed=True)
    else:
        colors = colormap(points_ego[:, 3], 0.0, 1.0, packed=True)
    rec.log("world/lidar", rr.Points3D(world, colors=colors))
    return int(world.shape[0])


# --------------------------------------------------------------------------------------------
# Frames


def _t_future(scene: Scene, t_future: int | None) -> int:
    if t_future is not None:
        if int(t_future) != t_future or t_future < 1:
            raise ValueError(f"t_future must be a positive integer, got {t_future!r}")
        return int(t_future)
    try:
        return get_preset(scene.preset).t_future
    except ValueError:
        return 30


def _actor_labels(scene: Scene, idx: np.ndarray) -> list[str]:
    return [
        f"{ACTOR_CLASSES[int(scene.classes[a])]} #{int(scene.actor_ids[a])}"
        + (" (parked)" if scene.parked[a] else "")
        for a in idx
    ]


def _strip_batch(points: np.ndarray, lengths: np.ndarray) -> pa.Array:
    """A Rerun ``LineStrip3D`` arrow batch from concatenated ``points [M, 3]`` and ``lengths [N]``.

    Building the arrow array directly skips Rerun's per-strip Python conversion (the batch of a
    frame holds one strip per actor).
    """
    dtype = rr.components.LineStrip3DBatch._ARROW_DATATYPE
    assert dtype is not None
    flat = pa.array(np.ascontiguousarray(points, dtype=np.float32).reshape(-1))
    values = pa.FixedSizeListArray.from_arrays(flat, type=dtype.value_type)
    offsets = np.zeros(lengths.shape[0] + 1, dtype=np.int32)
    np.cumsum(lengths, out=offsets[1:])
    return pa.ListArray.from_arrays(pa.array(offsets), values, type=dtype)


def _future_strips(centres: np.ndarray, valid: np.ndarray, z: float) -> pa.Array:
    """Strips from ``centres [T+1, N, 2]``; each actor's strip stops at its first invalid step.

    Actors with fewer than two valid steps (from step 0) get no strip.
    """
    run = np.cumprod(valid, axis=0).sum(axis=0)  # [N] valid prefix length
    keep = run >= 2
    c = np.swapaxes(centres, 0, 1)[keep]  # [n, T+1, 2]
    lengths = run[keep]
    take = np.arange(c.shape[1])[None, :] < lengths[:, None]  # [n, T+1]
    pts = np.empty((int(lengths.sum()), 3), dtype=np.float32)
    pts[:, :2] = c[take]
    pts[:, 2] = z
    return _strip_batch(pts, lengths)


def _future_strips_reference(centres: np.ndarray, valid: np.ndarray, z: float) -> list[np.ndarray]:
    """Plain-loop reference of ``_future_strips`` (for tests): a list of ``[n_i, 3]`` strips."""
    strips = []
    for i in range(centres.shape[1]):
        n = 0
        while n < centres.shape[0] and valid[n, i]:
            n += 1
        if n >= 2:
            strips.append(np.c_[centres[:n, i], np.full(n, z)].astype(np.float32))
    return strips


def log_frame(
    rec: rr.RecordingStream,
    scene: Scene,
    frame: int,
    *,
    with_lidar: bool = True,
    color_by: str = "height",
    lidar_voxel: float | None = DEFAULT_LIDAR_VOXEL,
    t_future: int | None = None,
    lidar_points: np.ndarray | None = None,
) -> dict[str, int]:
    """Log one frame: SDV pose, LiDAR, ground-truth boxes and futures, per-frame scalars.

    Sets the ``frame`` and ``time`` timelines to this frame.

    Args:
        rec: the recording.
        scene: the scene.
        frame: frame index in ``[0, F)``.
        with_lidar: log the sweep (needs ``scene.lidar_source`` unless ``lidar_points`` given).
        color_by: ``"height"`` or ``"intensity"``.
        lidar_voxel: thin the sweep to one point per voxel of this edge [m]; None or 0 keeps all.
        t_future: ground-truth future waypoints drawn per actor; the preset's ``T_f`` if None.
        lidar_points: float32 ``[P, 4]`` ego-frame sweep to log instead of the scene's own
            (``scene.lidar(frame)``, computed by ``SweepProjector``).

    Returns:
        Counts logged: ``{"actors": ..., "lidar_points": ...}``.
    """
    if color_by not in _COLOR_BY:
        raise ValueError(f"color_by must be one of {list(_COLOR_BY)}, got {color_by!r}")
    if lidar_voxel is not None and lidar_voxel < 0:
        raise ValueError(f"lidar_voxel must be None or >= 0, got {lidar_voxel!r}")
    if isinstance(frame, bool) or int(frame) != frame or not 0 <= frame < scene.n_frames:
        raise ValueError(f"frame must be an integer in [0, {scene.n_frames}), got {frame!r}")
    frame = int(frame)
    tf = _t_future(scene, t_future)
    set_frame(rec, frame, scene.dt)
    pose = scene.ego_pose(frame)
    rec.log(
        "world/ego",
        rr.Transform3D(
            translation=[pose[0], pose[1], 0.0],
            quaternion=rr.Quaternion(xyzw=_yaw_quaternions(pose[2])),
        ),
    )
    n_points = 0
    if with_lidar:
        if lidar_points is None:
            pts = SweepProjector.for_scene(scene)(*scene.range_image(frame))
        else:
            pts = np.asarray(lidar_points)
        n_points = _log_lidar(rec, pts, pose, color_by=color_by, lidar_voxel=lidar_voxel)

    sel = scene.valid[frame].copy()
    sel[scene.ego_index] = False
    idx = np.flatnonzero(sel)
    boxes = scene.boxes[frame, idx]
    colors = np.array([CLASS_COLORS[c] for c in scene.classes[idx]], dtype=np.uint8).reshape(-1, 3)
    colors[scene.parked[idx]] = PARKED_COLOR
    rec.log(
        "world/actors/gt",
        _boxes3d(
            boxes,
            scene.z[idx],
            colors=colors,
            labels=_actor_labels(scene, idx),
            class_ids=scene.classes[idx].astype(np.uint16),
        ),
    )
    stop = min(frame + tf + 1, scene.n_frames)
    strips = _future_strips(scene.boxes[frame:stop, idx, :2], scene.valid[frame:stop, idx], 0.1)
    rec.log("world/actors/gt_future", rr.LineStrips3D(strips, colors=[GT_FUTURE_COLOR]))

    speed = scene.speeds[frame, scene.ego_index]
    rec.log("metrics/scene/ego_speed", rr.Scalars(float(speed) if np.isfinite(speed) else 0.0))
    rec.log("metrics/scene/actors", rr.Scalars(float(idx.size)))
    if with_lidar:
        rec.log("metrics/scene/lidar_points", rr.Scalars(float(n_points)))
    return {"actors": int(idx.size), "lidar_points": n_points}


def log_scene(
    rec: rr.RecordingStream,
    scene: Scene,
    frames: Iterable[int] | None = None,
    with_lidar: bool = True,
    *,
    color_by: str = "height",
    lidar_voxel: float | None = DEFAULT_LIDAR_VOXEL,
    with_bev: bool = False,
    preset: str | Preset | None = None,
    meshes: bool = True,
    progress: bool = False,
) -> int:
    """Log a whole scene: the static part once, then every frame (or ``frames``).

    Args:
        rec: the recording.
        scene: the scene.
        frames: frame indices to log; all frames if None.
        with_lidar: log the LiDAR sweeps.
        color_by: LiDAR colouring, ``"height"`` or ``"intensity"``.
        lidar_voxel: LiDAR thinning voxel [m]; None or 0 keeps every return.
        with_bev: also featurize each frame (``scenegym.bev.featurize``) and log the BEV images.
        preset: preset of the BEV tensors; the scene's preset if None.
        meshes: log the filled map layers as meshes.
        progress: show a tqdm progress bar.

    Returns:
        The number of frames logged.
    """
    frame_list = list(range(scene.n_frames)) if frames is None else [int(f) for f in frames]
    for f in frame_list:
        if not 0 <= f < scene.n_frames:
            raise ValueError(f"frames must lie in [0, {scene.n_frames}), got {f}")
    featurize: Any = None
    pre: Preset | None = None
    if with_bev:
        from scenegym.bev import featurize

        pre = get_preset(preset if preset is not None else scene.preset)

    log_scene_static(rec, scene, meshes=meshes)
    it: Iterable[int] = frame_list
    if progress:
        from tqdm import tqdm

        it = tqdm(frame_list, desc=f"rerun {scene.scenario}/{scene.seed}", unit="frame")
    sweeps: dict[int, np.ndarray] = {}  # ego-frame sweeps of the BEV history, reused
    for f in it:
        points = None
        if with_lidar or featurize is not None:
            points = SweepProjector.for_scene(scene)(*scene.range_image(f))
        log_frame(
            rec,
            scene,
            f,
            with_lidar=with_lidar,
            color_by=color_by,
            lidar_voxel=lidar_voxel,
            lidar_points=points,
        )
        if featurize is not None:
            assert pre is not None and points is not None
            history = range(f - pre.t_history + 1, f + 1)
            sweeps = {k: v for k, v in sweeps.items() if k in history}
            sweeps[f] = points
            for k in history:
                if k >= 0 and k not in sweeps:
                    sweeps[k] = scene.lidar(k)
            sample = featurize(scene, f, pre, sweeps=sweeps)
            pose = scene.ego_pose(f)
            sel = scene.valid[f].copy()
            sel[scene.ego_index] = False
            gt = boxes_world_to_frame(scene.boxes[f, sel], pose)
            log_bev(rec, sample, preset=pre, gt_boxes=gt)
    return len(frame_list)


# --------------------------------------------------------------------------------------------
# BEV


def _bev_pixels(boxes: np.ndarray, preset: Preset) -> list[np.ndarray]:
    """Closed outlines ``[5, 2]`` of ego-frame boxes in BEV image pixels ``(u = col, v = row)``."""
    g = preset.grid
    corners = box_corners(np.asarray(boxes, dtype=np.float64).reshape(-1, 5))  # [N, 4, 2]
    u = (g.y_max - corners[..., 1]) / g.cell
    v = (g.x_max - corners[..., 0]) / g.cell
    px = np.stack([u, v], axis=-1).astype(np.float32)
    px = np.concatenate([px, px[:, :1]], axis=1)
    return [p for p in px if np.all(np.isfinite(p))]


def _to_image(raster: np.ndarray) -> np.ndarray:
    """``[..., n_x, n_y]`` raster to image rows/cols: x forward = up, y left = left."""
    return np.ascontiguousarray(raster[..., ::-1, ::-1])


def log_bev(
    rec: rr.RecordingStream,
    bev_sample: Any,
    *,
    preset: str | Preset = "cpu",
    map_layer_names: Sequence[str] | None = None,
    gt_boxes: np.ndarray | None = None,
    pred_boxes: np.ndarray | None = None,
    frame: int | None = None,
    dt: float = 0.1,
) -> None:
    """Log the BEV tensors of one sample as 2D images.

    ``bev/map``: RGB composite of the map channels over the drivable mask; ``bev/drivable``: the
    mask (L8, 255 = drivable); ``bev/lidar``: L8 occupancy of the ``T_h`` sweeps, brighter = more
    recent, drawn over the map. Images have the ego's x axis up and y axis left.

    Args:
        rec: the recording.
        bev_sample: a ``scenegym.bev.BevSample`` or anything with ``lidar [V*T_h, n_x, n_y]``,
            ``map [M, n_x, n_y]`` and ``drivable [n_x, n_y]`` (numpy or torch).
        preset: gives ``V`` (height bins) and the grid.
        map_layer_names: names of the ``M`` map channels; ``scenegym.bev.BEV_MAP_LAYERS`` if
            None (or ``MAP_LAYERS[1:]`` if that is not available and the count fits).
        gt_boxes: optional ego-frame boxes ``[N, 5]`` outlined in white on ``bev/gt``.
        pred_boxes: optional ego-frame boxes ``[K, 5]`` outlined in yellow on ``bev/predictions``.
        frame: if given, set the timelines to this frame first.
        dt: time step [s] for the ``time`` timeline.
    """
    pre = get_preset(preset)
    if frame is not None:
        set_frame(rec, frame, dt)
    lidar = _np(bev_sample.lidar, np.float32)
    bev_map = _np(bev_sample.map, np.float32)
    drivable = _np(bev_sample.drivable, np.float32)
    shape = pre.grid.shape
    if drivable.shape != shape:
        raise ValueError(f"bev_sample.drivable must be {list(shape)}, got {list(drivable.shape)}")
    if lidar.ndim != 3 or lidar.shape[1:] != shape or lidar.shape[0] % pre.n_z:
        raise ValueError(
            f"bev_sample.lidar must be [V*T_h, {shape[0]}, {shape[1]}] with V = {pre.n_z}, "
            f"got {list(lidar.shape)}"
        )
    if bev_map.ndim != 3 or bev_map.shape[1:] != shape:
        raise ValueError(f"bev_sample.map must be [M, {shape[0]}, {shape[1]}], got {bev_map.shape}")
    names = _bev_layer_names(map_layer_names, bev_map.shape[0])

    rgb = np.empty(shape + (3,), dtype=np.float32)
    rgb[:] = 25.0
    rgb[drivable > 0] = LAYER_COLORS["drivable"]
    for name, channel in zip(names, bev_map):
        color = LAYER_COLORS.get(name, (200, 200, 200))
        m = channel > 0
        rgb[m] = 0.45 * rgb[m] + 0.55 * np.asarray(color, dtype=np.float32)
    rec.log("bev/map", rr.Image(_to_image(rgb.astype(np.uint8)), color_model="RGB", draw_order=0.0))
    rec.log(
        "bev/drivable",
        rr.Image(
            _to_image((drivable > 0).astype(np.uint8) * 255), color_model="L", draw_order=-1.0
        ),
    )
    t_h = lidar.shape[0] // pre.n_z
    occ = lidar.reshape(t_h, pre.n_z, *shape).max(axis=1) > 0  # [T_h, n_x, n_y]
    weights = np.linspace(255.0, 255.0 / t_h, t_h, dtype=np.float32)
    img = (occ * weights[:, None, None]).max(axis=0).astype(np.uint8)
    rec.log("bev/lidar", rr.Image(_to_image(img), color_model="L", opacity=0.8, draw_order=1.0))
    if gt_boxes is not None:
        rec.log(
            "bev/gt",
            rr.LineStrips2D(
                _bev_pixels(_np(gt_boxes), pre), colors=[GT_FUTURE_COLOR], draw_order=2
            ),
        )
    if pred_boxes is not None:
        rec.log(
            "bev/predictions",
            rr.LineStrips2D(
                _bev_pixels(_np(pred_boxes), pre), colors=[PREDICTION_COLORS[0]], draw_order=3
            ),
        )


def _bev_layer_names(names: Sequence[str] | None, m: int) -> list[str]:
    if names is None:
        try:
            from scenegym.bev import BEV_MAP_LAYERS

            names = list(BEV_MAP_LAYERS)
        except ImportError:
            names = [n for n in MAP_LAYERS if n != "drivable"]
    names = list(names)
    if len(names) != m:
        raise ValueError(f"map_layer_names must name the {m} map channels, got {names}")
    return names


# --------------------------------------------------------------------------------------------
# Predictions


def _ego_to_world_boxes(boxes: np.ndarray, pose: np.ndarray) -> np.ndarray:
    out = np.array(boxes, dtype=np.float64, copy=True)
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    x, y = boxes[..., 0], boxes[..., 1]
    out[..., 0] = float(pose[0]) + c * x - s * y
    out[..., 1] = float(pose[1]) + s * x + c * y
    out[..., 4] = boxes[..., 4] + float(pose[2])
    return out


def log_predictions(
    rec: rr.RecordingStream,
    frame: int,
    ego_pose: np.ndarray,
    pred_boxes: Any,
    pred_traj: Any,
    scores: Any,
    gt_boxes: Any = None,
    gt_future: Any = None,
    orfp_flags: Any = None,
    *,
    name: str = "model",
    dt: float = 0.1,
    box_height: float = 1.6,
    score_threshold: float | None = None,
) -> dict[str, float]:
    """Log one frame of detections and predicted trajectories against the ground truth.

    Everything comes in the ego frame of ``frame`` and is logged in the world frame. Off-road
    false-positive waypoints (``orfp_flags``) are drawn as red footprints.

    Args:
        rec: the recording.
        frame: frame index (sets the ``frame`` and ``time`` timelines).
        ego_pose: ``(x, y, theta)`` of the SDV, world frame [m, rad].
        pred_boxes: ``[K, 5]`` detected boxes, ego frame.
        pred_traj: ``[K, T_f, 5]`` predicted waypoints (t = 1..T_f), ego frame.
        scores: ``[K]`` detection scores in [0, 1].
        gt_boxes: ``[N, 5]`` ground-truth current boxes, ego frame; NaN rows are skipped.
        gt_future: ``[N, T_f, 5]`` ground-truth future boxes, ego frame; NaN waypoints end a strip.
        orfp_flags: bool ``[K, T_f]``, True where the waypoint is an off-road false positive.
        name: model name; entities go under ``world/predictions/<name>``.
        dt: time step [s].
        box_height: height of the drawn boxes [m].
        score_threshold: if given, only detections with ``score >= score_threshold`` are drawn.

    Returns:
        ``{"detections": K_drawn, "orfp_rate": mean flag (NaN without waypoints)}``.
    """
    if not isinstance(name, str) or not name or "/" in name or name == "gt":
        raise ValueError(
            f"name must be a non-empty string without '/' other than 'gt', got {name!r}"
        )
    pose = _np(ego_pose).reshape(-1)
    if pose.shape != (3,):
        raise ValueError(f"ego_pose must be (x, y, theta), got shape {list(pose.shape)}")
    boxes = _np(pred_boxes)
    traj = _np(pred_traj)
    sc = _np(scores).reshape(-1)
    k = sc.shape[0]
    if boxes.shape != (k, 5):
        raise ValueError(f"pred_boxes must be [K={k}, 5], got {list(boxes.shape)}")
    if traj.ndim != 3 or traj.shape[0] != k or traj.shape[2] != 5:
        raise ValueError(f"pred_traj must be [K={k}, T_f, 5], got {list(traj.shape)}")
    t_f = traj.shape[1]
    flags = np.zeros((k, t_f), bool) if orfp_flags is None else _np(orfp_flags, bool)
    if flags.shape != (k, t_f):
        raise ValueError(f"orfp_flags must be [K={k}, T_f={t_f}], got {list(flags.shape)}")
    if score_threshold is not None:
        keep = sc >= score_threshold
        boxes, traj, sc, flags = boxes[keep], traj[keep], sc[keep], flags[keep]
    set_frame(rec, frame, dt)
    base = f"world/predictions/{name}"
    color = PREDICTION_COLORS[sum(map(ord, name)) % len(PREDICTION_COLORS)]
    wb = _ego_to_world_boxes(boxes, pose)
    z = np.tile([[0.0, box_height]], (wb.shape[0], 1))
    rec.log(
        f"{base}/boxes",
        _boxes3d(wb, z, colors=[color], labels=[f"{s:.2f}" for s in sc]),
    )
    wt = _ego_to_world_boxes(traj, pose)  # [K, T_f, 5]
    centres = np.concatenate([wb[:, None, :2], wt[:, :, :2]], axis=1).transpose(1, 0, 2)
    ok = np.all(np.isfinite(centres), axis=-1)
    rec.log(
        f"{base}/trajectories",
        rr.LineStrips3D(_future_strips(centres, ok, 0.15), colors=[color]),
    )
    off = wt[flags]
    rec.log(
        f"{base}/orfp",
        _boxes3d(
            off,
            np.tile([[0.0, 0.2]], (off.shape[0], 1)),
            colors=[ORFP_COLOR],
            fill_mode="Solid",
        ),
    )
    if gt_boxes is not None:
        gb = _np(gt_boxes).reshape(-1, 5)
        gb = gb[np.all(np.isfinite(gb), axis=-1)]
        gw = _ego_to_world_boxes(gb, pose)
        rec.log(
            "world/predictions/gt/boxes",
            _boxes3d(gw, np.tile([[0.0, box_height]], (gw.shape[0], 1)), colors=[GT_FUTURE_COLOR]),
        )
    if gt_future is not None:
        gf = _np(gt_future)
        if gf.ndim != 3 or gf.shape[2] != 5:
            raise ValueError(f"gt_future must be [N, T_f, 5], got {list(gf.shape)}")
        gfw = _ego_to_world_boxes(gf, pose)[..., :2].transpose(1, 0, 2)
        ok = np.all(np.isfinite(gfw), axis=-1)
        rec.log(
            "world/predictions/gt/future",
            rr.LineStrips3D(_future_strips(gfw, ok, 0.12), colors=[GT_FUTURE_COLOR]),
        )
    rate = float(flags.mean()) if flags.size else float("nan")
    rec.log(f"metrics/{name}/detections", rr.Scalars(float(boxes.shape[0])))
    if flags.size:
        rec.log(f"metrics/{name}/orfp_rate", rr.Scalars(rate))
    return {"detections": float(boxes.shape[0]), "orfp_rate": rate}
