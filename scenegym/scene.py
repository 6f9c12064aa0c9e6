"""The Scene record: a map, an actor log at 10 Hz and a sensor log (DESIGN.md section 5)."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import shapely

from scenegym.sweeps import SweepProjector, column_poses, track_motion

__all__ = [
    "ACTOR_CLASSES",
    "VEHICLE_CLASSES",
    "CLASS_GROUPS",
    "class_group",
    "MATERIALS",
    "MapLayers",
    "Structures",
    "Scene",
]

#: Actor class names; ``Scene.classes`` indexes this tuple: the vehicle kinds, then the
#: vulnerable road users (DESIGN.md section 5).
ACTOR_CLASSES: tuple[str, ...] = ("car", "suv", "truck", "bus", "pedestrian", "cyclist")
#: The vehicle kinds among ``ACTOR_CLASSES`` (the paper's tables are on vehicles).
VEHICLE_CLASSES: tuple[str, ...] = ("car", "suv", "truck", "bus")
#: The classes a detector tells apart (MultiXNet's): every vehicle kind is a ``vehicle``.
CLASS_GROUPS: tuple[str, ...] = ("vehicle", "pedestrian", "cyclist")


def class_group(classes: np.ndarray) -> np.ndarray:
    """``ACTOR_CLASSES`` indices (any shape) -> ``CLASS_GROUPS`` indices, int64, same shape."""
    table = np.array(
        [0 if name in VEHICLE_CLASSES else CLASS_GROUPS.index(name) for name in ACTOR_CLASSES],
        dtype=np.int64,
    )
    classes = np.asarray(classes, dtype=np.int64)
    if classes.size and (classes.min() < 0 or classes.max() >= len(ACTOR_CLASSES)):
        raise ValueError(
            f"classes must index ACTOR_CLASSES {list(ACTOR_CLASSES)}, got values in "
            f"[{classes.min()}, {classes.max()}]"
        )
    return table[classes]


#: Surface materials; ``Structures.material`` and LiDAR intensity tables index this tuple.
#: ``pedestrian`` is a walker's clothing and skin; ``cyclist`` a cyclist's rider and bicycle.
MATERIALS: tuple[str, ...] = (
    "asphalt",
    "lane_paint",
    "concrete",
    "grass",
    "vehicle_body",
    "building",
    "pole",
    "vegetation",
    "pedestrian",
    "cyclist",
)

#: Names of the shapely map layers, in their rasterization order.
MAP_LAYERS: tuple[str, ...] = (
    "drivable",
    "lane_surfaces",
    "lane_boundaries",
    "markings",
    "centerlines",
    "junctions",
    "parking",
    "sidewalks",
    "crosswalks",
)


@dataclasses.dataclass(frozen=True, eq=False)
class Structures:
    """Static 3D structures beside the road (buildings, poles, trees) as oriented boxes.

    Attributes:
        boxes: float64 ``[S, 5]`` world-frame footprints ``(x, y, l, w, theta)`` [m, rad].
        z: float64 ``[S, 2]`` as ``(z_bottom, h)`` [m].
        material: int64 ``[S]`` indices into ``MATERIALS``.
    """

    boxes: np.ndarray
    z: np.ndarray
    material: np.ndarray

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        s = self.boxes.shape[0] if self.boxes.ndim == 2 else -1
        if self.boxes.shape != (s, 5) or self.z.shape != (s, 2) or self.material.shape != (s,):
            raise ValueError(
                "Structures: boxes [S, 5], z [S, 2], material [S] expected, got "
                f"{self.boxes.shape}, {self.z.shape}, {self.material.shape}"
            )

    @staticmethod
    def empty() -> Structures:
        return Structures(np.zeros((0, 5)), np.zeros((0, 2)), np.zeros((0,), dtype=np.int64))

    def __len__(self) -> int:
        return int(self.boxes.shape[0])


@dataclasses.dataclass(frozen=True, eq=False)
class MapLayers:
    """The vector map of a scene, world frame.

    Attributes:
        layers: shapely geometry per name of ``MAP_LAYERS`` (polygons for surfaces, lines for
            boundaries, markings and centerlines). ``layers["drivable"]`` is the drivable region.
        structures: static 3D structures for the LiDAR.
    """

    layers: dict[str, Any]
    structures: Structures

    #: Layers that are areas ((Multi)Polygon); the others are lines ((Multi)LineString).
    SURFACES: ClassVar[tuple[str, ...]] = (
        "drivable",
        "lane_surfaces",
        "junctions",
        "parking",
        "sidewalks",
        "crosswalks",
    )

    def __post_init__(self) -> None:
        missing = [name for name in MAP_LAYERS if name not in self.layers]
        if missing:
            raise ValueError(f"MapLayers.layers is missing {missing}; expected {list(MAP_LAYERS)}")

    def validate(self) -> None:
        """Check that each layer is a valid geometry of its kind; raises ValueError naming it.

        Surfaces must be (Multi)Polygons and lines (Multi)LineStrings (an empty layer may be any
        empty geometry), each ``shapely.is_valid``: a MultiPolygon's parts must not overlap, so
        that areas and overlays (``intersection`` with the drivable region) are defined.
        ``build_map`` runs this on every map it builds, so generated (and stored) maps are
        valid; construction checks only the layer names, so that hand-made maps and maps stored
        by older versions (overlapping lane surfaces) still load.
        """
        self.__post_init__()
        for name in MAP_LAYERS:
            geom = self.layers[name]
            if not isinstance(geom, shapely.Geometry):
                raise ValueError(
                    f"MapLayers.layers[{name!r}] must be a shapely geometry, "
                    f"got {type(geom).__name__}"
                )
            kinds = (
                ("Polygon", "MultiPolygon")
                if name in self.SURFACES
                else ("LineString", "MultiLineString")
            )
            if not geom.is_empty and geom.geom_type not in kinds:
                raise ValueError(
                    f"MapLayers.layers[{name!r}] must be a {' or '.join(kinds)}, "
                    f"got {geom.geom_type}"
                )
            if not shapely.is_valid(geom):
                raise ValueError(
                    f"MapLayers.layers[{name!r}] is not a valid {geom.geom_type}: "
                    f"{shapely.is_valid_reason(geom)}"
                )

    @property
    def drivable(self) -> Any:
        return self.layers["drivable"]

    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the whole map [m]."""
        return tuple(shapely.total_bounds(list(self.layers.values())))  # type: ignore[return-value]


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """One generated (or stored) scene.

    All arrays have shape ``(F, A, ...)`` (frames, actors) or ``(A, ...)``.

    Attributes:
        scenario: scenario name.
        seed: generation seed.
        preset: preset name.
        map: the vector map and structures.
        boxes: float64 ``[F, A, 5]`` world-frame boxes; NaN where not valid.
        valid: bool ``[F, A]``.
        parked: bool ``[A]``: parked (static, off-road by design).
        z: float64 ``[A, 2]`` ``(z_bottom, h)`` per actor [m].
        classes: int64 ``[A]`` indices into ``ACTOR_CLASSES``.
        actor_ids: int64 ``[A]`` stable ids.
        speeds: float64 ``[F, A]`` [m/s]; NaN where not valid.
        ego_index: the SDV's column in ``boxes``.
        dt: time step [s].
        lidar_source: ``frame -> (range [B, Az] float32 m, intensity [B, Az] uint8)``; a range of
            0 means no return. None until a sensor is attached.
        beam_angles: float64 ``[B]`` vertical beam angles [rad].
        azimuths: float64 ``[Az]`` azimuth of each column [rad], ego frame.
        sensor_offset: float64 ``[3]`` sensor position in the ego frame [m].
    """

    scenario: str
    seed: int
    preset: str
    map: MapLayers
    boxes: np.ndarray
    valid: np.ndarray
    parked: np.ndarray
    z: np.ndarray
    classes: np.ndarray
    actor_ids: np.ndarray
    speeds: np.ndarray
    ego_index: int
    dt: float = 0.1
    lidar_source: Callable[[int], tuple[np.ndarray, np.ndarray]] | None = None
    beam_angles: np.ndarray | None = None
    azimuths: np.ndarray | None = None
    sensor_offset: np.ndarray | None = None
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check shapes and dtypes; raises ValueError naming the field."""
        if self.boxes.ndim != 3 or self.boxes.shape[-1] != 5:
            raise ValueError(f"Scene.boxes must be [F, A, 5], got {self.boxes.shape}")
        f, a = self.boxes.shape[:2]
        expected = {
            "valid": ((f, a), np.bool_),
            "parked": ((a,), np.bool_),
            "z": ((a, 2), np.float64),
            "classes": ((a,), np.int64),
            "actor_ids": ((a,), np.int64),
            "speeds": ((f, a), np.float64),
        }
        for name, (shape, dtype) in expected.items():
            value = getattr(self, name)
            if value.shape != shape or value.dtype != dtype:
                raise ValueError(
                    f"Scene.{name} must be {np.dtype(dtype).name} {list(shape)}, "
                    f"got {value.dtype} {list(value.shape)}"
                )
        if not 0 <= self.ego_index < a:
            raise ValueError(f"Scene.ego_index must be in [0, {a}), got {self.ego_index}")

    @property
    def n_frames(self) -> int:
        return int(self.boxes.shape[0])

    @property
    def n_actors(self) -> int:
        return int(self.boxes.shape[1])

    @property
    def drivable(self) -> Any:
        """Drivable region, shapely (Multi)Polygon in the world frame."""
        return self.map.drivable

    def ego_pose(self, frame: int) -> np.ndarray:
        """``(x, y, theta)`` of the SDV at ``frame``, world frame, float64 ``[3]``."""
        self._check_frame(frame)
        b = self.boxes[frame, self.ego_index]
        return np.array([b[0], b[1], b[4]], dtype=np.float64)

    def range_image(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """``(range [B, Az] float32 m, intensity [B, Az] uint8)`` of the sweep at ``frame``."""
        self._check_frame(frame)
        if self.lidar_source is None:
            raise NotImplementedError("this Scene has no sensor attached (lidar_source is None)")
        return self.lidar_source(frame)

    def lidar(self, frame: int, *, fields: bool = False, deskew: bool = False) -> np.ndarray:
        """The sweep at ``frame``: float32 ``[P, 4]`` ``(x, y, z, intensity)`` in that frame's ego frame.

        Intensity is in [0, 1]; points are the range image's returns in row-major order. With a
        rolling shutter (the sensor's ``column_times``), each column's points are as the sensor
        reports them: in the ego frame of the column's firing time, so a moving ego or actor
        shows its motion distortion.

        Args:
            frame: frame index.
            fields: append ``(time [s from the frame time], ring)``: float32 ``[P, 6]``; ring is
                the beam index (0 = top beam).
            deskew: move every point into the ego frame at the frame time (ego-motion
                compensation from the ego's interpolated track); the static world then lines
                up whatever the ego's speed, moving actors keep their own motion.
        """
        rng, inten = self.range_image(frame)
        times = self.column_times
        poses = None
        if deskew and times is not None and np.any(times != 0):
            motion = track_motion(
                self.boxes[:, self.ego_index : self.ego_index + 1],
                self.valid[:, self.ego_index : self.ego_index + 1],
                int(frame),
                self.dt,
            )[0]
            poses = column_poses(motion, float(self.boxes[frame, self.ego_index, 4]), times)
        if fields and times is None:
            times = np.zeros(rng.shape[1])
        return self.projector(
            rng, inten, column_poses=poses, column_times=times if fields else None
        )

    @property
    def column_times(self) -> np.ndarray | None:
        """float64 ``[Az]`` firing time of each column from the frame time [s], from the sensor
        (its ``column_times`` attribute); None for a sensor without one (all at the frame time)."""
        times = getattr(self.lidar_source, "column_times", None)
        return None if times is None else np.asarray(times, dtype=np.float64)

    @functools.cached_property
    def projector(self) -> SweepProjector:
        """The range-image-to-points projector of this scene's sensor."""
        if self.beam_angles is None or self.azimuths is None or self.sensor_offset is None:
            raise ValueError("scene has no sensor tables (beam_angles, azimuths, sensor_offset)")
        return SweepProjector(self.beam_angles, self.azimuths, self.sensor_offset)

    def _check_frame(self, frame: int) -> None:
        if not 0 <= int(frame) < self.n_frames:
            raise ValueError(f"frame must be in [0, {self.n_frames}), got {frame}")
