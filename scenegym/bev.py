"""BEV featurization: LiDAR occupancy voxels, map rasters and the drivable mask on one ``Grid``.

Everything is in the ego frame of the sample's frame (DESIGN.md section 3): x forward, y left,
z up, origin at the SDV's box centre on the ground. Poses are ``(x, y, theta)`` in the world;
the sensor does not pitch or roll, so moving a sweep between ego frames is a 2D rigid motion.
On a sloped map the ground rises and falls under a level ego frame (by up to 1.6 m at the cpu
grid's edge on a 4% grade), so the height bins measure a point's height above the map's terrain
(``Preset.heights == "ground"``, a ``GroundWave`` per sweep) rather than its ego-frame z.

- ``voxelize``: points -> occupancy ``uint8 [V, n_x, n_y]``, ``V = preset.n_z`` height bins of
  ``preset.z_cell`` from ``preset.z_min``; a point at ``(x, y, z)`` sets
  ``[floor((z - z_min) / z_cell), floor((x - x_min) / cell), floor((y - y_min) / cell)]``
  (with a ``ground``, ``z`` less the ground's height at the centre of that cell).
- ``voxelize_history``: the ``T_h`` most recent sweeps, each moved into the current ego frame,
  stacked as ``uint8 [V * T_h, n_x, n_y]`` with channel ``t * V + v`` (t = 0 the current sweep);
  ``voxelize_history_indices`` gives the same occupancy as flat indices (sparse).
- ``drivable_mask`` and ``map_raster``: exact rasters (``scenegym.raster``): a cell is 1 exactly
  where ``shapely.contains_xy`` holds at its centre. Line layers (lane boundaries, markings,
  centerlines) are buffered by ``half_width`` (default ``0.5 * grid.cell``: a 1-cell-wide
  stroke at every resolution) and the raster is exact for the buffered geometry.
- ``traffic_lights`` (the last map channel, ``DYNAMIC_LAYERS``): 1 on the lane strips that end at
  the stop line of a signalised approach whose light is red or yellow at that frame (its
  traffic must stop there, unless already too close to stop comfortably at a yellow), 0 at
  green, at unsignalised approaches and everywhere else. It is painted per frame from
  ``scene.metadata`` (``lights`` ``[F, S]`` and the stop-line strips ``light_boxes`` /
  ``light_box_arms``, see ``scenegym.world.generate_scene``); ``map_raster`` without a frame's
  state leaves it 0.
- ``featurize(scene, frame, preset) -> BevSample``: all three for one frame of a scene.
"""

from __future__ import annotations

import dataclasses
import math
import weakref
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numba
import numpy as np
import shapely

from scenegym.geometry import Grid, box_corners, wrap_angle
from scenegym.presets import Preset, get_preset
from scenegym.raster import RasterGeometry, prepare_geometry, rasterize
from scenegym.scene import MapLayers, Scene
from scenegym.sensors import scene_terrain
from scenegym.sensors.ground import curb_lines
from scenegym.traffic.signals import GREEN, RED

__all__ = [
    "BEV_MAP_LAYERS",
    "DERIVED_LAYERS",
    "DYNAMIC_LAYERS",
    "BevSample",
    "GroundWave",
    "default_half_width",
    "drivable_mask",
    "layer_geometry",
    "featurize",
    "map_raster",
    "prepared_layer",
    "relative_pose",
    "traffic_light_arrays",
    "traffic_light_geometry",
    "voxelize",
    "voxelize_history",
    "voxelize_history_indices",
    "voxelize_reference",
]

#: Map raster channels, in order (``BevSample.map[m]`` is layer ``BEV_MAP_LAYERS[m]``).
BEV_MAP_LAYERS: tuple[str, ...] = (
    "lane_surfaces",
    "lane_boundaries",
    "centerlines",
    "junctions",
    "parking",
    "markings",
    "sidewalks",
    "crosswalks",
    "curbs",
    "traffic_lights",
)

#: Map raster channels that change from frame to frame, painted from a frame's state rather than
#: from the static map: ``traffic_lights`` (``traffic_light_geometry``). On the static map alone
#: (``layer_geometry``, ``map_raster`` without ``dynamic``) they are empty.
DYNAMIC_LAYERS: tuple[str, ...] = ("traffic_lights",)

#: BEV layers derived from a map's layers rather than stored with it: the curbs (the sidewalk
#: edges along the road, where the LiDAR's ground steps up; ``scenegym.sensors.curb_lines``).
DERIVED_LAYERS: dict[str, Callable[[MapLayers], Any]] = {"curbs": curb_lines}


def layer_geometry(map_layers: MapLayers, name: str) -> Any:
    """The world-frame geometry of a BEV layer: a map layer, or a ``DERIVED_LAYERS`` one."""
    if name in map_layers.layers:
        return map_layers.layers[name]
    if name in DERIVED_LAYERS:
        return DERIVED_LAYERS[name](map_layers)
    if name in DYNAMIC_LAYERS:
        return shapely.Polygon()
    raise ValueError(f"layer must be one of {_layer_names(map_layers)}, got {name!r}")


def _layer_names(map_layers: MapLayers) -> list[str]:
    return sorted(map_layers.layers) + sorted(DERIVED_LAYERS) + sorted(DYNAMIC_LAYERS)


def traffic_light_arrays(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(lights int8 [F, S], boxes float64 [N, 5], arms int64 [N])`` of a scene's traffic
    lights (``scene.metadata``: ``lights``, ``light_boxes``, ``light_box_arms``), checked; None
    for a scene without any. Raises ValueError naming the bad entry."""
    meta = scene.metadata
    raw = meta.get("lights")
    if raw is None:
        return None
    lights = np.asarray(raw)
    if lights.size == 0:
        return None
    if (
        lights.ndim != 2
        or lights.shape[0] != scene.n_frames
        or not np.issubdtype(lights.dtype, np.integer)
        or lights.min() < GREEN
        or lights.max() > RED
    ):
        raise ValueError(
            f"scene.metadata['lights'] must be an integer [F={scene.n_frames}, S] array of light "
            f"states 0 (green), 1 (yellow) or 2 (red), got {lights.dtype} {list(lights.shape)}"
        )
    if meta.get("light_boxes") is None or meta.get("light_box_arms") is None:
        raise ValueError(
            "scene.metadata has 'lights' but no 'light_boxes' / 'light_box_arms' (the stop lines "
            "of the signalised arms); regenerate the scene (datasets need schema version 4)"
        )
    boxes = np.asarray(meta["light_boxes"], dtype=np.float64).reshape(-1, 5)
    arms = np.asarray(meta["light_box_arms"])
    s = lights.shape[1]
    if (
        arms.shape != (boxes.shape[0],)
        or (arms.size and not np.issubdtype(arms.dtype, np.integer))
        or (arms.size and (arms.min() < 0 or arms.max() >= s))
    ):
        raise ValueError(
            f"scene.metadata['light_box_arms'] must be {boxes.shape[0]} integers in [0, {s}) "
            f"(one column of 'lights' per box of 'light_boxes'), got {arms.dtype} {arms.shape}"
        )
    return lights.astype(np.int8), boxes, arms.astype(np.int64)


def traffic_light_geometry(scene: Scene, frame: int) -> Any:
    """World-frame geometry of the ``traffic_lights`` channel at ``frame``: the union of the
    stop-line strips (``scene.metadata['light_boxes']``) of the arms whose light is yellow or red
    (traffic must stop); an empty polygon for a scene without lights."""
    arrays = traffic_light_arrays(scene)
    if arrays is None:
        return shapely.Polygon()
    lights, boxes, arms = arrays
    stop = lights[int(frame), arms] != GREEN
    if not stop.any():
        return shapely.Polygon()
    return shapely.union_all(shapely.polygons(box_corners(boxes[stop])))


# Prepared traffic-light geometry per scene and set of stopping boxes.
_LIGHTS: weakref.WeakKeyDictionary[Scene, dict[tuple[bytes, float], RasterGeometry]] = (
    weakref.WeakKeyDictionary()
)


def _prepared_lights(scene: Scene, frame: int, half_width: float) -> RasterGeometry | None:
    arrays = traffic_light_arrays(scene)
    if arrays is None:
        return None
    lights, _, arms = arrays
    key = ((lights[int(frame), arms] != GREEN).tobytes(), float(half_width))
    cache = _LIGHTS.setdefault(scene, {})
    rg = cache.get(key)
    if rg is None:
        rg = prepare_geometry(traffic_light_geometry(scene, frame), half_width)
        cache[key] = rg
    return rg


def default_half_width(grid: Grid) -> float:
    """Buffer half-width [m] of line layers on ``grid``: half a cell (a 1-cell-wide stroke)."""
    return 0.5 * float(grid.cell)


# Prepared (buffered, ring-extracted) layers per map, dropped with the map.
_PREPARED: weakref.WeakKeyDictionary[MapLayers, dict[tuple[str, float], RasterGeometry]] = (
    weakref.WeakKeyDictionary()
)


def prepared_layer(map_layers: MapLayers, name: str, half_width: float) -> RasterGeometry:
    """The ``RasterGeometry`` of one layer of a map, cached per map object.

    Args:
        map_layers: the scene's map.
        name: a key of ``map_layers.layers`` (``"drivable"`` or one of ``BEV_MAP_LAYERS``) or
            of ``DERIVED_LAYERS``.
        half_width: buffer half-width [m] of line geometry.
    """
    if not isinstance(map_layers, MapLayers):
        raise ValueError(
            f"map_layers must be a scenegym.scene.MapLayers, got {type(map_layers).__name__}"
        )
    if name not in map_layers.layers and name not in DERIVED_LAYERS and name not in DYNAMIC_LAYERS:
        raise ValueError(f"layer must be one of {_layer_names(map_layers)}, got {name!r}")
    cache = _PREPARED.setdefault(map_layers, {})
    key = (name, float(half_width))
    rg = cache.get(key)
    if rg is None:
        rg = prepare_geometry(layer_geometry(map_layers, name), half_width)
        cache[key] = rg
    return rg


def drivable_mask(map_layers: MapLayers, pose: Any, grid: Grid) -> np.ndarray:
    """The drivable mask ``D`` in the frame of ``pose``.

    Args:
        map_layers: the scene's map (``map_layers.drivable``, world frame).
        pose: ``(x, y, theta)`` of the ego in the world [m, rad].
        grid: the BEV grid.

    Returns:
        uint8 ``[n_x, n_y]``: 1 where ``shapely.contains_xy(drivable, centre)``, else 0.
    """
    return rasterize(prepared_layer(map_layers, "drivable", default_half_width(grid)), pose, grid)


def map_raster(
    map_layers: MapLayers,
    pose: Any,
    grid: Grid,
    *,
    layers: Sequence[str] = BEV_MAP_LAYERS,
    half_width: float | None = None,
    dynamic: Mapping[str, Any] | None = None,
) -> np.ndarray:
    """Rasterize map layers in the frame of ``pose``.

    Args:
        map_layers: the scene's map (world frame).
        pose: ``(x, y, theta)`` of the ego in the world [m, rad].
        grid: the BEV grid.
        layers: layer names, one channel each (default ``BEV_MAP_LAYERS``).
        half_width: buffer half-width [m] of line geometry; default ``0.5 * grid.cell``.
        dynamic: world-frame geometry (shapely, or a prepared ``RasterGeometry``) of
            ``DYNAMIC_LAYERS`` at this frame, e.g. ``{"traffic_lights":
            traffic_light_geometry(scene, frame)}``; a dynamic layer not given is all 0.

    Returns:
        uint8 ``[len(layers), n_x, n_y]``.
    """
    hw = default_half_width(grid) if half_width is None else float(half_width)
    if not (math.isfinite(hw) and hw > 0):
        raise ValueError(f"half_width must be a positive number [m], got {half_width!r}")
    dyn = dict(dynamic or {})
    unknown = sorted(set(dyn) - set(DYNAMIC_LAYERS))
    if unknown:
        raise ValueError(f"dynamic keys must be among {list(DYNAMIC_LAYERS)}, got {unknown}")
    out = np.empty((len(layers), *grid.shape), dtype=np.uint8)
    for m, name in enumerate(layers):
        geom = dyn.get(name)
        rg = prepared_layer(map_layers, name, hw) if geom is None else prepare_geometry(geom, hw)
        rasterize(rg, pose, grid, out=out[m])
    return out


def _pose3(pose: Any, name: str) -> np.ndarray:
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"{name} must be a finite (x, y, theta) of shape (3,), got {pose!r}")
    return p


def relative_pose(pose_from: Any, pose_to: Any) -> np.ndarray:
    """The pose of frame ``pose_from`` in frame ``pose_to`` (both world poses).

    A point ``p`` in frame ``pose_from`` is ``R(theta) p + (x, y)`` in frame ``pose_to``.

    Returns:
        float64 ``[3]`` ``(x, y, theta)`` [m, rad].
    """
    a = _pose3(pose_from, "pose_from")
    b = _pose3(pose_to, "pose_to")
    c, s = math.cos(b[2]), math.sin(b[2])
    dx, dy = a[0] - b[0], a[1] - b[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(a[2] - b[2]))])


@dataclasses.dataclass(frozen=True)
class GroundWave:
    """The ground under a sweep's points, in the frame they are voxelized in: at ``(x, y)`` it
    lies ``amplitude * sin(ax * x + ay * y + b) - ref`` [m] above the sweep's ``z = 0`` (the
    ground under the SDV when the sweep was taken). :meth:`from_terrain` builds it from a map's
    :class:`~scenegym.sensors.ground.Terrain`; ``amplitude = 0`` is level ground. The voxelizers
    take it at the centre of each point's grid cell (:meth:`cell_tables`: the wave is separable
    there, so a point costs two products, not a sine; the ground moves by at most grade *
    cell / sqrt(2) within a cell, 1.1 cm on the cpu grid at a 4% grade).

    Attributes:
        amplitude: [m]; ax, ay: [rad/m]; b: [rad]; ref: [m].
    """

    amplitude: float = 0.0
    ax: float = 0.0
    ay: float = 0.0
    b: float = 0.0
    ref: float = 0.0

    @classmethod
    def from_terrain(cls, terrain: Any, pose: Any, sweep_pose: Any) -> GroundWave:
        """The wave of ``terrain`` (a ``Terrain``, or None: level) in the frame of the world
        pose ``pose`` ``(x, y, theta)``, for a sweep taken at ``sweep_pose`` (its ``z = 0`` is
        the terrain there)."""
        if terrain is None or terrain.amplitude == 0:
            return cls()
        x0, y0, th = _pose3(pose, "pose")
        sx, sy = _pose3(sweep_pose, "sweep_pose")[:2]
        k = terrain.wavenumber
        kx, ky = k * math.cos(terrain.direction), k * math.sin(terrain.direction)
        c, s = math.cos(th), math.sin(th)
        ref = float(terrain.height(sx, sy))
        return cls(
            float(terrain.amplitude),
            kx * c + ky * s,
            ky * c - kx * s,
            kx * x0 + ky * y0 + terrain.phase,
            ref,
        )

    def height(self, x: Any, y: Any) -> np.ndarray:
        """The ground [m] above the sweep's ``z = 0`` at points ``(x, y)`` (any shape)."""
        arg = self.ax * np.asarray(x, np.float64) + self.ay * np.asarray(y, np.float64) + self.b
        return self.amplitude * np.sin(arg) - self.ref

    def cell_tables(self, grid: Grid) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """float64 ``(sx [n_x], cx [n_x], sy [n_y], cy [n_y])``: the ground at the centre of
        cell ``[i, j]`` is ``sx[i] * cy[j] + cx[i] * sy[j] - ref`` (``sin(u + v) = sin u cos v
        + cos u sin v`` with ``u = ax * x_i + b``, ``v = ay * y_j``)."""
        xc = grid.x_min + (np.arange(grid.n_x) + 0.5) * grid.cell
        yc = grid.y_min + (np.arange(grid.n_y) + 0.5) * grid.cell
        u = self.ax * xc + self.b
        v = self.ay * yc
        a = self.amplitude
        return a * np.sin(u), a * np.cos(u), np.sin(v), np.cos(v)


_LEVEL = np.zeros(0, dtype=np.float64)


def _wave_table(ground: GroundWave | None, grid: Grid) -> np.ndarray:
    """The voxel kernels' ground argument: float64 ``[sx, cx, sy, cy, ref]`` concatenated
    (``2 n_x + 2 n_y + 1``; :meth:`GroundWave.cell_tables`), empty for level ground."""
    if ground is None:
        return _LEVEL
    if not isinstance(ground, GroundWave):
        raise ValueError(f"ground must be a GroundWave or None, got {type(ground).__name__}")
    if ground.amplitude == 0:
        return _LEVEL
    return np.concatenate([*ground.cell_tables(grid), [float(ground.ref)]])


# fmt: off
@numba.njit(cache=True)
def _voxelize_kernel(
    points, c, s, tx, ty, x_min, y_min, cell, n_x, n_y, z_min, z_cell, n_z, ground, out,
):  # pragma: no cover
    # fmt: on
    n = 0
    on = ground.shape[0] > 0
    for p in range(points.shape[0]):
        px = np.float64(points[p, 0])
        py = np.float64(points[p, 1])
        pz = np.float64(points[p, 2])
        x = c * px - s * py + tx
        y = s * px + c * py + ty
        fi = math.floor((x - x_min) / cell)
        fj = math.floor((y - y_min) / cell)
        if not (fi >= 0 and fi < n_x and fj >= 0 and fj < n_y):
            continue
        i, j = int(fi), int(fj)
        if on:
            sx, cx = ground[i], ground[n_x + i]
            sy, cy = ground[2 * n_x + j], ground[2 * n_x + n_y + j]
            pz -= sx * cy + cx * sy - ground[-1]
        fk = math.floor((pz - z_min) / z_cell)
        if fk >= 0 and fk < n_z:
            out[int(fk), i, j] = 1
            n += 1
    return n


def _check_points(points: Any) -> np.ndarray:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3 or not np.issubdtype(pts.dtype, np.floating):
        raise ValueError(
            f"points must be a float array of shape [P, 3+] (x, y, z, ...), got "
            f"{pts.dtype} {pts.shape}"
        )
    return pts


_OUT_DTYPES = (np.dtype(np.uint8), np.dtype(np.float32))


def _check_out(out: Any, shape: tuple[int, ...]) -> None:
    if (
        not isinstance(out, np.ndarray)
        or out.shape != shape
        or out.dtype not in _OUT_DTYPES
        or not out.flags.c_contiguous
        or not out.flags.writeable
    ):
        raise ValueError(
            f"out must be a writeable C-contiguous uint8 or float32 array of shape {shape}, got "
            f"{getattr(out, 'dtype', type(out).__name__)} {getattr(out, 'shape', '')}"
        )


def _transform_args(transform: Any) -> tuple[float, float, float, float]:
    if transform is None:
        return 1.0, 0.0, 0.0, 0.0
    t = _pose3(transform, "transform")
    return math.cos(t[2]), math.sin(t[2]), float(t[0]), float(t[1])


def voxelize(
    points: Any,
    preset: str | Preset,
    *,
    transform: Any = None,
    ground: GroundWave | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Occupancy voxels of a point cloud on the preset's grid and height bins.

    Args:
        points: float ``[P, 3+]`` ``(x, y, z, ...)`` [m] in the source frame; extra columns
            (intensity) are ignored. NaN points and points outside the grid or the height
            range are dropped.
        preset: preset name or ``Preset`` (grid, ``z_min``, ``z_cell``, ``n_z``).
        transform: ``(x, y, theta)``: the source frame's pose in the target frame
            (``relative_pose``); a point ``p`` goes to ``R(theta) p + (x, y)``, z kept.
            None for points already in the target frame.
        ground: the ground under the points in the target frame: a point's height bin is
            taken from its z less the ground at the centre of its grid cell
            (``GroundWave.cell_tables``); None keeps z.
        out: optional C-contiguous ``[V, n_x, n_y]`` array, uint8 or float32 (e.g. the numpy
            view of a torch tensor); occupied voxels are set to 1 in it (it is not cleared
            first, so sweeps can be OR-ed together).

    Returns:
        uint8 ``[V, n_x, n_y]`` with ``V = preset.n_z`` (``out`` when given).
    """
    pr = get_preset(preset)
    pts = _check_points(points)
    g = pr.grid
    shape = (pr.n_z, *g.shape)
    if out is None:
        out = np.zeros(shape, dtype=np.uint8)
    else:
        _check_out(out, shape)
    c, s, tx, ty = _transform_args(transform)
    wave = _wave_table(ground, g)
    if pts.shape[0]:
        _voxelize_kernel(
            pts, c, s, tx, ty, g.x_min, g.y_min, g.cell, g.n_x, g.n_y, pr.z_min, pr.z_cell,
            pr.n_z, wave, out,
        )  # fmt: skip
    return out


def voxelize_reference(
    points: Any, preset: str | Preset, *, transform: Any = None, ground: GroundWave | None = None
) -> np.ndarray:
    """Plain-loop reference of ``voxelize`` (same arguments, same result; slow)."""
    pr = get_preset(preset)
    pts = _check_points(points)
    g = pr.grid
    out = np.zeros((pr.n_z, *g.shape), dtype=np.uint8)
    c, s, tx, ty = _transform_args(transform)
    _wave_table(ground, g)
    for row in pts:
        px, py, pz = float(row[0]), float(row[1]), float(row[2])
        x = c * px - s * py + tx
        y = s * px + c * py + ty
        if ground is not None and math.isfinite(x) and math.isfinite(y):
            # The ground at the centre of the point's cell.
            xc = g.x_min + (math.floor((x - g.x_min) / g.cell) + 0.5) * g.cell
            yc = g.y_min + (math.floor((y - g.y_min) / g.cell) + 0.5) * g.cell
            pz -= float(ground.height(xc, yc))
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(pz)):
            continue
        i = math.floor((x - g.x_min) / g.cell)
        j = math.floor((y - g.y_min) / g.cell)
        k = math.floor((pz - pr.z_min) / pr.z_cell)
        if 0 <= i < g.n_x and 0 <= j < g.n_y and 0 <= k < pr.n_z:
            out[k, i, j] = 1
    return out


def voxelize_history(
    sweeps: Sequence[Any | None],
    poses: Any,
    preset: str | Preset,
    *,
    terrain: Any = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Stack the occupancy of ``T_h`` sweeps in the current ego frame.

    Args:
        sweeps: ``T_h`` point clouds, ``sweeps[t]`` float ``[P_t, 3+]`` in the ego frame of the
            frame ``t`` steps back (t = 0 current); None for a missing sweep (empty channels).
        poses: float ``[T_h, 3]`` world ego poses ``(x, y, theta)`` of those frames
            (rows of missing sweeps are ignored).
        preset: preset name or ``Preset``; ``len(sweeps)`` must equal ``preset.t_history``.
        terrain: the map's sloped ``Terrain`` (``scenegym.sensors.scene_terrain``): heights are
            then measured from it (``GroundWave.from_terrain`` per sweep); None keeps each
            sweep's z (the z of a past sweep is from the ground under the SDV back then).
        out: optional C-contiguous ``[V * T_h, n_x, n_y]`` uint8 or float32 array to reuse
            (cleared, then filled): avoids faulting in a fresh 94 MB array per paper sample.

    Returns:
        uint8 ``[V * T_h, n_x, n_y]``, channel ``t * V + v`` (``out`` when given).
    """
    pr = get_preset(preset)
    th = pr.t_history
    if len(sweeps) != th:
        raise ValueError(f"sweeps must hold preset.t_history = {th} entries, got {len(sweeps)}")
    ps = np.asarray(poses, dtype=np.float64)
    if ps.shape != (th, 3):
        raise ValueError(f"poses must have shape ({th}, 3), got {ps.shape}")
    v = pr.n_z
    shape = (v * th, *pr.grid.shape)
    if out is None:
        out = np.zeros(shape, dtype=np.uint8)
    else:
        _check_out(out, shape)
        out[...] = 0
    for t, pts in enumerate(sweeps):
        if pts is None:
            continue
        rel = None if t == 0 else relative_pose(ps[t], ps[0])
        wave = None if terrain is None else GroundWave.from_terrain(terrain, ps[0], ps[t])
        voxelize(pts, pr, transform=rel, ground=wave, out=out[t * v : (t + 1) * v])
    return out


# fmt: off
@numba.njit(cache=True)
def _voxel_index_kernel(
    points, c, s, tx, ty, x_min, y_min, cell, n_x, n_y, z_min, z_cell, n_z, ground, base, idx,
):  # pragma: no cover
    # fmt: on
    n = 0
    on = ground.shape[0] > 0
    for p in range(points.shape[0]):
        px = np.float64(points[p, 0])
        py = np.float64(points[p, 1])
        pz = np.float64(points[p, 2])
        x = c * px - s * py + tx
        y = s * px + c * py + ty
        fi = math.floor((x - x_min) / cell)
        fj = math.floor((y - y_min) / cell)
        if not (fi >= 0 and fi < n_x and fj >= 0 and fj < n_y):
            continue
        i, j = int(fi), int(fj)
        if on:
            sx, cx = ground[i], ground[n_x + i]
            sy, cy = ground[2 * n_x + j], ground[2 * n_x + n_y + j]
            pz -= sx * cy + cx * sy - ground[-1]
        fk = math.floor((pz - z_min) / z_cell)
        if fk >= 0 and fk < n_z:
            idx[n] = base + (int(fk) * n_x + i) * n_y + j
            n += 1
    return n


def voxelize_history_indices(
    sweeps: Sequence[Any | None], poses: Any, preset: str | Preset, *, terrain: Any = None
) -> np.ndarray:
    """Sparse form of ``voxelize_history``: the flat indices of its occupied voxels.

    ``dense = np.zeros(V * T_h * n_x * n_y, np.uint8); dense[idx] = 1`` reshaped to
    ``[V * T_h, n_x, n_y]`` equals ``voxelize_history(sweeps, poses, preset)``. Scattering these
    (a few MB) on the consumer's side, e.g. into a GPU tensor, avoids materializing the dense
    94 MB paper-preset array on the CPU.

    Args:
        sweeps, poses, preset, terrain: as ``voxelize_history``.

    Returns:
        int64 ``[K]`` indices into the flattened ``[V * T_h, n_x, n_y]`` array, one per point
        that lands in the grid (duplicates where points share a voxel; not sorted).
    """
    pr = get_preset(preset)
    th = pr.t_history
    if len(sweeps) != th:
        raise ValueError(f"sweeps must hold preset.t_history = {th} entries, got {len(sweeps)}")
    ps = np.asarray(poses, dtype=np.float64)
    if ps.shape != (th, 3):
        raise ValueError(f"poses must have shape ({th}, 3), got {ps.shape}")
    g = pr.grid
    block = pr.n_z * g.n_x * g.n_y
    clouds = [(t, _check_points(p)) for t, p in enumerate(sweeps) if p is not None]
    idx = np.empty(sum(p.shape[0] for _, p in clouds), dtype=np.int64)
    n = 0
    for t, arr in clouds:
        c, s, tx, ty = _transform_args(None if t == 0 else relative_pose(ps[t], ps[0]))
        ground = None if terrain is None else GroundWave.from_terrain(terrain, ps[0], ps[t])
        wave = _wave_table(ground, g)
        n += _voxel_index_kernel(
            arr, c, s, tx, ty, g.x_min, g.y_min, g.cell, g.n_x, g.n_y, pr.z_min, pr.z_cell,
            pr.n_z, wave, t * block, idx[n:],
        )  # fmt: skip
    return idx[:n]


@dataclasses.dataclass(frozen=True, eq=False)
class BevSample:
    """The BEV tensors of one frame, all on ``preset.grid`` in that frame's ego frame.

    Attributes:
        lidar: uint8 ``[V * T_h, n_x, n_y]`` occupancy, channel ``t * V + v`` (t = 0 the
            current sweep, t = 1 the previous, ...; frames before 0 are all zero); float32
            only where the caller passed a float32 ``lidar_out`` to ``featurize``.
        map: uint8 ``[M, n_x, n_y]``, channel order ``BEV_MAP_LAYERS``.
        drivable: uint8 ``[n_x, n_y]``, 1 on drivable cells.
        frame: the frame index.
        pose: float64 ``[3]`` the ego's world pose ``(x, y, theta)`` at ``frame``.
    """

    lidar: np.ndarray
    map: np.ndarray
    drivable: np.ndarray
    frame: int
    pose: np.ndarray

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check shapes and dtypes; raises ValueError naming the field."""
        for name, ndim in (("lidar", 3), ("map", 3), ("drivable", 2)):
            a = getattr(self, name)
            ok = _OUT_DTYPES if name == "lidar" else (np.dtype(np.uint8),)
            if not isinstance(a, np.ndarray) or a.dtype not in ok or a.ndim != ndim:
                raise ValueError(f"BevSample.{name} must be a uint8 array with {ndim} dims")
        if self.lidar.shape[1:] != self.drivable.shape or self.map.shape[1:] != self.drivable.shape:
            raise ValueError(
                "BevSample.lidar, map and drivable must share the grid shape, got "
                f"{self.lidar.shape}, {self.map.shape}, {self.drivable.shape}"
            )
        if np.asarray(self.pose).shape != (3,):
            raise ValueError(f"BevSample.pose must have shape (3,), got {np.shape(self.pose)}")


def featurize(
    scene: Scene,
    frame: int,
    preset: str | Preset,
    *,
    sweeps: Mapping[int, Any] | None = None,
    half_width: float | None = None,
    lidar_out: np.ndarray | None = None,
) -> BevSample:
    """The BEV tensors of ``scene`` at ``frame``.

    Args:
        scene: the scene (map, ego poses and ``scene.lidar``).
        frame: frame index in ``[0, scene.n_frames)``.
        preset: preset name or ``Preset`` (grid, height bins and what they measure from,
            ``Preset.heights``: the map's sloped terrain, ``scene_terrain``, by default;
            ``T_h``).
        sweeps: optional point clouds by frame index (``{f: float [P, 3+]}`` in the ego frame
            of ``f``, as ``scene.lidar(f)`` returns), e.g. a cache shared by consecutive
            samples; frames not in it are read with ``scene.lidar(f)``.
        half_width: buffer half-width [m] of line layers; default ``0.5 * grid.cell``.
        lidar_out: optional ``[V * T_h, n_x, n_y]`` uint8 or float32 buffer for the occupancy
            (see ``voxelize_history``); it becomes ``BevSample.lidar``.

    Returns:
        ``BevSample`` with ``lidar [V * T_h, n_x, n_y]``, ``map [len(BEV_MAP_LAYERS), n_x, n_y]``
        and ``drivable [n_x, n_y]``, all uint8.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a scenegym.scene.Scene, got {type(scene).__name__}")
    pr = get_preset(preset)
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
        raise ValueError(f"frame must be an integer, got {frame!r}")
    frame = int(frame)
    if not 0 <= frame < scene.n_frames:
        raise ValueError(f"frame must be in [0, {scene.n_frames}), got {frame}")
    pose = scene.ego_pose(frame)
    th = pr.t_history
    clouds: list[Any | None] = []
    poses = np.zeros((th, 3))
    for t in range(th):
        f = frame - t
        if f < 0:
            clouds.append(None)
            continue
        pts = sweeps.get(f) if sweeps is not None else None
        clouds.append(scene.lidar(f) if pts is None else pts)
        poses[t] = scene.ego_pose(f)
    terrain = scene_terrain(scene) if pr.heights == "ground" else None
    lidar = voxelize_history(clouds, poses, pr, terrain=terrain, out=lidar_out)
    grid = pr.grid
    hw = default_half_width(grid) if half_width is None else float(half_width)
    lights = _prepared_lights(scene, frame, hw) if math.isfinite(hw) and hw > 0 else None
    dynamic = None if lights is None else {"traffic_lights": lights}
    return BevSample(
        lidar=lidar,
        map=map_raster(scene.map, pose, grid, half_width=half_width, dynamic=dynamic),
        drivable=drivable_mask(scene.map, pose, grid),
        frame=frame,
        pose=pose,
    )
