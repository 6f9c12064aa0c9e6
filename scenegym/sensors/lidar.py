"""The spinning multi-beam LiDAR of a scene: geometry per frame, casting, noise and intensity.

``make_lidar_source(...)`` (the Sensor -> world interface) returns a :class:`LidarSource`, a
picklable callable ``frame -> (range float32 [B, Az] m, intensity uint8 [B, Az])``. The sensor
sits at ``(mount_x, 0, mount_height)`` in the ego frame; a column's azimuth is
``LidarConfig.azimuths()[a]``, counter-clockwise from the ego's +x; a beam's elevation is
``LidarConfig.beam_angles()[b]``. A point is ``sensor + range * (cos el cos az, cos el sin az,
sin el)`` in the ego frame of the column's firing time ``LidarConfig.column_times()[a]`` (the
rolling shutter; with it off, every column fires at the frame time), as ``Scene.lidar``
computes it.

Within a sweep the actors and the ego move along the piecewise-linear interpolation of their
10 Hz poses (``scenegym.sweeps.track_motion``). Vehicles are two boxes (body and cabin) with a
paint reflectivity drawn per actor, glazed cabins and bus sides, bright number plates and lamps;
pedestrians are legs, torso and head (cylinders) and cyclists a bicycle under a rider, of their
own materials, with a clothing reflectivity drawn per actor (``ACTOR_PARTS``); poles are cylinders; trees are a trunk cylinder under a sparse ellipsoidal crown. Detection,
range noise and intensity follow the radiometric model of ``LidarConfig``.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable
from typing import NamedTuple

import numba
import numpy as np
import scipy.special

from scenegym.geometry import box_corners
from scenegym.presets import LidarConfig
from scenegym.scene import ACTOR_CLASSES, VEHICLE_CLASSES, MapLayers, Scene
from scenegym.sensors import buffers
from scenegym.sensors.ground import GroundConfig, GroundRaster, Terrain
from scenegym.sensors.materials import MaterialRaster, material_index
from scenegym.sensors.raycast import (
    BOX,
    CYLINDER,
    FOLIAGE,
    GROUND,
    NO_HIT,
    Boxes3D,
    RayHits,
    cast_rays,
    cast_rays_reference,
)
from scenegym.sweeps import track_motion

__all__ = [
    "ACTOR_PARTS",
    "LidarSource",
    "Part",
    "Sweep",
    "actor_primitives",
    "ground_lift",
    "scene_terrain",
    "terrain_record",
    "make_lidar_source",
    "structure_primitives",
]


class Part(NamedTuple):
    """One 3D part of an actor, in fractions of the actor's box.

    ``x`` / ``y``: offset of the part's centre along / across the heading (fractions of the
    length / width); ``length``, ``width``: its size (fractions of the length, width);
    ``z_from``, ``z_to``: its height span (fractions of the height); ``surface``: the layout of
    its faces (``SURFACE_*``); ``kind``: ``BOX`` or ``CYLINDER`` (the vertical elliptic
    cylinder inscribed in the part's box); ``material``: a name of ``MATERIALS``; ``paint``:
    True where the part has the actor's drawn reflectivity (paint, clothing), False for the
    material's.
    """

    x: float
    length: float
    width: float
    z_from: float
    z_to: float
    surface: int = 0
    y: float = 0.0
    kind: int = BOX
    material: str = "vehicle_body"
    paint: bool = True


_PED, _CYC = "pedestrian", "cyclist"

#: Actor shapes per class name (``Part``); parts stay inside the actor's box. Vehicles are a
#: body and a cabin (a truck a cab and a raised cargo box, a bus one box). A pedestrian is two
#: legs, a torso with the arms and a head (cylinders; the box's length is the stride). A
#: cyclist is a bicycle (two wheels and a frame, the material's reflectivity) under a rider
#: (legs, torso leaning forward, head). A class not named here is one plain box.
ACTOR_PARTS: dict[str, tuple[Part, ...]] = {
    "car": (Part(0.0, 1.0, 1.0, 0.0, 0.55, 1), Part(-0.06, 0.50, 0.90, 0.55, 1.0, 2)),
    "suv": (Part(0.0, 1.0, 1.0, 0.0, 0.60, 1), Part(-0.07, 0.62, 0.94, 0.60, 1.0, 2)),
    # A cab in front and a cargo box behind it, raised off the ground on its frame.
    "truck": (Part(0.38, 0.24, 1.0, 0.0, 0.80, 3), Part(-0.12, 0.76, 1.0, 0.12, 1.0, 0)),
    "bus": (Part(0.0, 1.0, 1.0, 0.05, 1.0, 3),),
    "pedestrian": (
        Part(0.0, 0.55, 0.32, 0.0, 0.48, y=0.2, kind=CYLINDER, material=_PED),
        Part(0.0, 0.55, 0.32, 0.0, 0.48, y=-0.2, kind=CYLINDER, material=_PED),
        Part(0.0, 0.45, 0.90, 0.48, 0.83, kind=CYLINDER, material=_PED),
        Part(0.0, 0.30, 0.30, 0.86, 1.0, kind=CYLINDER, material=_PED),
    ),
    "cyclist": (
        Part(0.32, 0.36, 0.08, 0.0, 0.40, material=_CYC, paint=False),
        Part(-0.32, 0.36, 0.08, 0.0, 0.40, material=_CYC, paint=False),
        Part(0.0, 0.50, 0.10, 0.22, 0.55, material=_CYC, paint=False),
        Part(0.02, 0.24, 0.50, 0.22, 0.58, material=_CYC),
        Part(-0.04, 0.22, 0.70, 0.58, 0.88, kind=CYLINDER, material=_CYC),
        Part(0.04, 0.13, 0.32, 0.88, 1.0, kind=CYLINDER, material=_CYC),
    ),
}

#: Face layouts of a vehicle part (``Boxes3D.surface``): plain paint; a body with a number plate
#: and lamps on its front and rear faces; a glazed cabin (windows up to 85% of its height, a
#: painted roof); a bus or truck cab (a band of windows, plate and lamps low on the ends).
SURFACE_PLAIN, SURFACE_BODY, SURFACE_CABIN, SURFACE_BUS = 0, 1, 2, 3

_VEHICLES = VEHICLE_CLASSES

_METHODS: dict[str, Callable[..., RayHits]] = {
    "numba": cast_rays,
    "reference": cast_rays_reference,
}

#: Columns of the parts table: used, x, y, length, width, z_from, z_to, surface, kind,
#: material, paint.
_USED, _X, _Y, _L, _W, _Z0, _Z1, _SURF, _KIND, _MAT, _PAINT = range(11)


def _parts_table() -> np.ndarray:
    """``[C, K, 11]``: per class up to ``K`` parts (columns ``_USED`` .. ``_PAINT``)."""
    plain = (Part(0.0, 1.0, 1.0, 0.0, 1.0),)
    shapes = [ACTOR_PARTS.get(name, plain) for name in ACTOR_CLASSES]
    table = np.zeros((len(ACTOR_CLASSES), max(len(p) for p in shapes), 11))
    for c, parts in enumerate(shapes):
        for k, part in enumerate(parts):
            table[c, k] = (
                1.0, part.x, part.y, part.length, part.width, part.z_from, part.z_to,
                part.surface, part.kind, material_index(part.material), float(part.paint),
            )  # fmt: skip
    return table


_PARTS = _parts_table()


def actor_primitives(
    boxes: np.ndarray,
    z: np.ndarray,
    classes: np.ndarray,
    columns: np.ndarray,
    motion: np.ndarray | None = None,
    reflectivity: np.ndarray | None = None,
) -> Boxes3D:
    """The 3D parts of actors (see ``ACTOR_PARTS``), world frame.

    Args:
        boxes: float64 ``[N, 5]`` world footprints ``(x, y, l, w, theta)``.
        z: float64 ``[N, 2]`` ``(z_bottom, h)``.
        classes: int64 ``[N]`` indices into ``ACTOR_CLASSES``.
        columns: int64 ``[N]`` actor columns, stored as ``Boxes3D.owner``.
        motion: float64 ``[N, 2, 3]`` each actor's ``(vx, vy, omega)`` before/after the frame
            time (None: static). A part off the centre gets the velocity of its centre.
        reflectivity: float32 ``[N]`` paint (clothing) reflectivity per actor (None: the
            material's); parts with ``paint=False`` keep their material's.

    Returns:
        The parts, grouped by actor in the order of ``ACTOR_PARTS``.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    z = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    n = boxes.shape[0]
    parts = _PARTS[np.asarray(classes, dtype=np.int64)]  # (N, K, 11)
    used = parts[..., _USED] > 0
    c = np.cos(boxes[:, 4])[:, None]
    s = np.sin(boxes[:, 4])[:, None]
    length = boxes[:, 2:3]
    width = boxes[:, 3:4]
    off = parts[..., _X] * length
    side = parts[..., _Y] * width
    # World offset of each part's centre from the actor's centre.
    ox = c * off - s * side
    oy = s * off + c * side
    out = np.empty(parts.shape[:2] + (5,))
    out[..., 0] = boxes[:, 0:1] + ox
    out[..., 1] = boxes[:, 1:2] + oy
    out[..., 2] = parts[..., _L] * length
    out[..., 3] = parts[..., _W] * width
    out[..., 4] = boxes[:, 4:5]
    zz = np.empty(parts.shape[:2] + (2,))
    zz[..., 0] = z[:, 0:1] + parts[..., _Z0] * z[:, 1:2]
    zz[..., 1] = (parts[..., _Z1] - parts[..., _Z0]) * z[:, 1:2]
    owner = np.broadcast_to(np.asarray(columns, dtype=np.int64)[:, None], used.shape)
    mat = parts[..., _MAT].astype(np.int64)
    mot = np.zeros(parts.shape[:2] + (2, 3))
    if motion is not None:
        motion = np.asarray(motion, dtype=np.float64).reshape(n, 2, 3)
        mot[:] = motion[:, None]
        # The centre of a part at offset ``(ox, oy)`` turns with the actor: v += omega x offset.
        omega = motion[:, None, :, 2]  # (N, 1, 2)
        mot[..., 0] += -omega * oy[..., None]
        mot[..., 1] += omega * ox[..., None]
    refl = np.full(used.shape, -1.0, dtype=np.float32)
    if reflectivity is not None:
        own = np.broadcast_to(np.asarray(reflectivity, dtype=np.float32).reshape(n, 1), used.shape)
        refl = np.where(parts[..., _PAINT] > 0, own, refl).astype(np.float32)
    return Boxes3D(
        out[used],
        zz[used],
        mat[used],
        owner[used].copy(),
        parts[..., _KIND][used].astype(np.int8),
        mot[used],
        refl[used],
        parts[..., _SURF][used].astype(np.int8),
    )


def structure_primitives(scene_map: MapLayers) -> Boxes3D:
    """The map's static structures as primitives (owner ``-1 - s``), degenerate ones dropped.

    Buildings are boxes; poles the cylinder inscribed in their box; a tree (``vegetation``) a
    trunk cylinder (about 0.3 m across) from the ground to the middle of the crown and a
    ``FOLIAGE`` crown filling its box from 30% of its height up.
    """
    st = scene_map.structures
    n = len(st)
    boxes = np.asarray(st.boxes, dtype=np.float64).reshape(n, 5)
    z = np.asarray(st.z, dtype=np.float64).reshape(n, 2)
    material = np.asarray(st.material, dtype=np.int64).reshape(n)
    keep = np.isfinite(boxes).all(axis=1) & np.isfinite(z).all(axis=1)
    keep &= (boxes[:, 2] > 0) & (boxes[:, 3] > 0) & (z[:, 1] > 0)
    owner = -1 - np.arange(n, dtype=np.int64)
    kind = np.full(n, BOX, dtype=np.int8)
    kind[material == material_index("pole")] = CYLINDER
    tree = keep & (material == material_index("vegetation"))
    kind[tree] = FOLIAGE
    crown_z = z.copy()
    crown_z[tree, 0] = z[tree, 0] + 0.3 * z[tree, 1]
    crown_z[tree, 1] = 0.7 * z[tree, 1]
    t = np.flatnonzero(tree)
    trunk = boxes[t].copy()
    size = np.minimum(boxes[t, 2], boxes[t, 3])
    trunk[:, 2] = trunk[:, 3] = np.clip(0.12 * size, 0.2, 0.5)
    trunk_z = np.stack([z[t, 0], 0.65 * z[t, 1]], axis=1)
    return Boxes3D(
        np.concatenate([boxes[keep], trunk]),
        np.concatenate([crown_z[keep], trunk_z]),
        np.concatenate([material[keep], material[t]]),
        np.concatenate([owner[keep], owner[t]]),
        np.concatenate([kind[keep], np.full(len(t), CYLINDER, dtype=np.int8)]),
    )


def _on_ground(prims: Boxes3D, ground: GroundRaster) -> Boxes3D:
    """``prims`` with each bottom raised by the lowest ground under its footprint's corners
    and centre [m]."""
    if len(prims) == 0 or ground.h_max == 0:
        return prims
    pts = np.concatenate([box_corners(prims.boxes), prims.boxes[:, None, :2]], axis=1)
    z = prims.z.copy()
    z[:, 0] += ground.lookup(pts[..., 0], pts[..., 1]).min(axis=1)
    return dataclasses.replace(prims, z=z)


@dataclasses.dataclass(frozen=True, eq=False)
class Sweep:
    """One sweep, all arrays ``[B, Az]`` (beams top first, azimuth columns).

    Attributes:
        range: float32 measured range [m]; 0 = no return.
        intensity: uint8 intensity (0 where no return).
        material: int8 material index of the surface hit (``MATERIALS``); -1 = no return or a
            spurious one.
        owner: int32 actor column hit, ``-1 - s`` for structure ``s``, ``GROUND_OWNER`` for the
            ground, ``SPURIOUS_OWNER`` for a spurious return, ``NO_RETURN_OWNER`` for no return
            (or a dropped one).
        true_range: float64 noise-free range of the nearest hit [m]; ``inf`` if none.
    """

    range: np.ndarray
    intensity: np.ndarray
    material: np.ndarray
    owner: np.ndarray
    true_range: np.ndarray

    GROUND_OWNER = -(10**9)
    NO_RETURN_OWNER = -(10**9) - 1
    SPURIOUS_OWNER = -(10**9) - 2


GROUND_OWNER = Sweep.GROUND_OWNER
NO_RETURN_OWNER = Sweep.NO_RETURN_OWNER
SPURIOUS_OWNER = Sweep.SPURIOUS_OWNER


def draw_reflectivity(lidar: LidarConfig, classes: np.ndarray, seed: int) -> np.ndarray:
    """Paint (vehicles) or clothing (other classes) reflectivity per actor: float32 ``[A]``.

    Vehicles draw a component of ``lidar.paint`` by weight, then a value uniform in it; other
    classes uniform in [0.1, 0.5]. Deterministic in ``(seed, classes)``.
    """
    classes = np.asarray(classes, dtype=np.int64)
    gen = np.random.Generator(np.random.PCG64([int(seed), 0x9A1E7]))
    comps = np.asarray(lidar.paint, dtype=np.float64)
    w = comps[:, 0] / comps[:, 0].sum()
    k = gen.choice(len(comps), size=classes.shape[0], p=w)
    u = gen.random(classes.shape[0])
    paint = comps[k, 1] + u * (comps[k, 2] - comps[k, 1])
    vehicle = np.isin(np.asarray(ACTOR_CLASSES, dtype=object)[classes], _VEHICLES)
    other = 0.1 + 0.4 * gen.random(classes.shape[0])
    return np.where(vehicle, paint, other).astype(np.float32)


# Per map object (weakly: dropped with the map), its material raster and reliefs, shared by
# every LidarSource of the map: building them takes about a second for an urban map. The map's
# layers must not change once a source has used them.
_MAP_RASTERS: weakref.WeakKeyDictionary[MapLayers, dict] = weakref.WeakKeyDictionary()
_MAP_LOCK = threading.Lock()


def _map_raster(
    scene_map: MapLayers, config: GroundConfig | None, seed: int
) -> MaterialRaster | GroundRaster:
    """The map's ``MaterialRaster`` (``config`` None) or its ``GroundRaster`` for ``(config,
    seed)``, built on first use and cached per map object."""
    with _MAP_LOCK:
        per_map = _MAP_RASTERS.setdefault(scene_map, {})
        if "materials" not in per_map:
            per_map["materials"] = MaterialRaster.from_map(scene_map)
        if config is None:
            return per_map["materials"]
        key = (config, int(seed))
        if key not in per_map:
            per_map[key] = GroundRaster.from_materials(per_map["materials"], config, seed)
        return per_map[key]


class LidarSource:
    """The LiDAR of one scene; call it with a frame index.

    Build it with :func:`make_lidar_source`. Picklable: arrays, the map and the configuration (the
    ground's material raster is rebuilt on first use, about 0.2 s for an urban map).
    Calls keep the last ``cache_frames`` sweeps (read-only arrays): BEV featurization reads each
    sweep ``T_h`` times, once per sample that has it in its history.

    Attributes:
        column_times: float64 ``[Az]`` firing time of each column from the frame time [s].
        actor_reflectivity: float32 ``[A]`` paint reflectivity drawn per actor.

    Args:
        cache_frames: sweeps kept by ``__call__`` (0 turns the cache off).
        parallel: cast on numba's threads (see ``cast_rays``); results are identical.
        Others: see :func:`make_lidar_source`.
    """

    def __init__(
        self,
        scene_map: MapLayers,
        boxes: np.ndarray,
        valid: np.ndarray,
        z: np.ndarray,
        classes: np.ndarray,
        ego_index: int,
        lidar: LidarConfig,
        seed: int,
        *,
        dt: float = 0.1,
        cache_frames: int = 16,
        parallel: bool = False,
        ground: GroundConfig | None = None,
    ) -> None:
        if not isinstance(scene_map, MapLayers):
            raise ValueError(f"scene_map must be a MapLayers, got {type(scene_map).__name__}")
        if not isinstance(lidar, LidarConfig):
            raise ValueError(f"lidar must be a LidarConfig, got {type(lidar).__name__}")
        boxes = np.asarray(boxes, dtype=np.float64)
        if boxes.ndim != 3 or boxes.shape[-1] != 5:
            raise ValueError(f"boxes must be float [F, A, 5], got shape {boxes.shape}")
        f, a = boxes.shape[:2]
        valid = np.asarray(valid)
        if valid.shape != (f, a) or valid.dtype != np.bool_:
            raise ValueError(f"valid must be bool [{f}, {a}], got {valid.dtype} {valid.shape}")
        z = np.asarray(z, dtype=np.float64)
        if z.shape != (a, 2):
            raise ValueError(f"z must be [{a}, 2] (z_bottom, h), got {z.shape}")
        classes = np.asarray(classes)
        if classes.shape != (a,) or not np.issubdtype(classes.dtype, np.integer):
            raise ValueError(f"classes must be integer [{a}], got {classes.dtype} {classes.shape}")
        if a and (classes.min() < 0 or classes.max() >= len(ACTOR_CLASSES)):
            raise ValueError(
                f"classes must index ACTOR_CLASSES {list(ACTOR_CLASSES)}, got values in "
                f"[{classes.min()}, {classes.max()}]"
            )
        if isinstance(ego_index, bool) or int(ego_index) != ego_index or not 0 <= ego_index < a:
            raise ValueError(f"ego_index must be an integer in [0, {a}), got {ego_index!r}")
        if isinstance(seed, bool) or int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if not (dt > 0):
            raise ValueError(f"dt must be positive, got {dt!r}")
        ego_ok = valid[:, ego_index] & np.isfinite(boxes[:, ego_index]).all(axis=-1)
        if not ego_ok.all():
            raise ValueError(
                f"the SDV (ego_index={ego_index}) must be valid with a finite box in every frame; "
                f"it is not in frames {np.flatnonzero(~ego_ok)[:10].tolist()}"
            )
        self.boxes = boxes
        self.valid = valid & np.isfinite(boxes).all(axis=-1)
        self.z = z
        self.classes = classes.astype(np.int64)
        self.ego_index = int(ego_index)
        self.lidar = lidar
        self.seed = int(seed)
        self.dt = float(dt)
        self.beam_angles = lidar.beam_angles()
        self.azimuths = lidar.azimuths()
        self.column_times = lidar.column_times()
        self.sensor_offset = np.array([lidar.mount_x, 0.0, lidar.mount_height])
        self._flat_structures = structure_primitives(scene_map)
        self._structures: Boxes3D | None = None  # on the ground, built on first use
        self.scene_map = scene_map
        self._materials: MaterialRaster | None = None  # built on first use, not pickled
        self.ground_config = GroundConfig() if ground is None else ground
        if not isinstance(self.ground_config, GroundConfig):
            raise ValueError(f"ground must be a GroundConfig, got {type(ground).__name__}")
        self._ground: GroundRaster | None = None  # built on first use, not pickled
        self.reflectivity = np.asarray(lidar.reflectivity, dtype=np.float32)
        self.actor_reflectivity = draw_reflectivity(lidar, self.classes, self.seed)
        self._params = np.array(
            [
                lidar.min_range,
                lidar.max_range,
                lidar.range_noise_std,
                lidar.dropout,
                lidar.intensity_noise_std,
                lidar.intensity_range_scale,
                lidar.detection_threshold,
                lidar.detection_order,
                lidar.spurious_rate,
                lidar.spurious_max_range,
                lidar.glass_reflectivity,
                lidar.plate_reflectivity,
                lidar.light_reflectivity,
            ],
            dtype=np.float64,
        )
        if isinstance(cache_frames, bool) or int(cache_frames) != cache_frames or cache_frames < 0:
            raise ValueError(f"cache_frames must be a non-negative integer, got {cache_frames!r}")
        self.cache_frames = int(cache_frames)
        self.parallel = bool(parallel)
        self._cache: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._lock = threading.Lock()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_cache"] = OrderedDict()
        state["_materials"] = None
        state["_ground"] = None
        state["_structures"] = None
        del state["_lock"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    @property
    def materials(self) -> MaterialRaster:
        """The ground's material raster (world frame), built from the map on first use (once
        per map object: the sources of one map share it)."""
        with self._lock:
            if self._materials is None:
                raster = _map_raster(self.scene_map, None, self.seed)
                assert isinstance(raster, MaterialRaster)
                self._materials = raster
            return self._materials

    @property
    def ground(self) -> GroundRaster:
        """The ground's relief (curbs, camber; world frame), built with the materials (once per
        map object, ground configuration and seed)."""
        with self._lock:
            return self._ground_unlocked()

    @property
    def structures(self) -> Boxes3D:
        """The map's static structures standing on the ground: each primitive's bottom at the
        lowest ground under its footprint's corners and centre (a building on a slope reaches
        into the hillside rather than floating above it)."""
        with self._lock:
            if self._structures is None:
                self._structures = _on_ground(self._flat_structures, self._ground_unlocked())
            return self._structures

    def _ground_unlocked(self) -> GroundRaster:
        if self._ground is None:
            ground = _map_raster(self.scene_map, self.ground_config, self.seed)
            assert isinstance(ground, GroundRaster)
            self._ground = ground
        return self._ground

    def ground_height(self, frame: int) -> float:
        """Height [m] of the ground under the SDV's centre at ``frame`` (world frame): the ego
        frame's ``z = 0``; the sensor sits ``mount_height`` above it."""
        self._check_frame(frame)
        ex, ey = self.boxes[frame, self.ego_index, :2]
        return float(self.ground.lookup(ex, ey))

    @property
    def n_frames(self) -> int:
        return int(self.boxes.shape[0])

    def __call__(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """``(range float32 [B, Az] m, intensity uint8 [B, Az])`` of ``frame``; range 0 = none.

        The arrays are read-only (they may be shared with the sweep cache).
        """
        self._check_frame(frame)
        key = int(frame)
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                return hit
        sweep = self.sweep(key)
        out = (sweep.range, sweep.intensity)
        for arr in out:
            arr.setflags(write=False)
        if self.cache_frames:
            with self._lock:
                self._cache[key] = out
                while len(self._cache) > self.cache_frames:
                    self._cache.popitem(last=False)
        return out

    def motion(self, frame: int) -> np.ndarray:
        """float64 ``[A, 2, 3]`` ``(vx, vy, omega)`` of every actor before/after ``frame``."""
        self._check_frame(frame)
        if not self.lidar.rolling_shutter:
            return np.zeros((self.boxes.shape[1], 2, 3))
        return track_motion(self.boxes, self.valid, int(frame), self.dt)

    def sensor_pose(self, frame: int) -> tuple[np.ndarray, float]:
        """``(origin float64 [3] world [m], heading [rad])`` of the sensor at the frame time."""
        self._check_frame(frame)
        ex, ey, _, _, th = self.boxes[frame, self.ego_index]
        c, s = math.cos(th), math.sin(th)
        mx, my, mz = self.sensor_offset
        mz = mz + self.ground_height(frame)
        return np.array([ex + c * mx - s * my, ey + s * mx + c * my, mz]), float(th)

    def sensor_poses(
        self, frame: int, ego_motion: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(origins float64 [Az, 3] world [m], headings [Az] rad)``: the sensor per column.

        ``ego_motion``: the ego's row of :meth:`motion` if already computed.
        """
        self._check_frame(frame)
        m = self.motion(frame)[self.ego_index] if ego_motion is None else ego_motion
        tau = self.column_times
        seg = m[(tau >= 0).astype(np.int64)]
        ego = self.boxes[frame, self.ego_index]
        ex, ey = ego[0] + tau * seg[:, 0], ego[1] + tau * seg[:, 1]
        th = ego[4] + tau * seg[:, 2]
        c, s = np.cos(th), np.sin(th)
        mx, my, mz = self.sensor_offset
        # The SDV keeps its frame-time height over the sweep (the ego frame's z = 0).
        mz = mz + self.ground_height(frame)
        origins = np.stack([ex + c * mx - s * my, ey + s * mx + c * my, np.full_like(ex, mz)], 1)
        return origins, th

    def primitives(self, frame: int, motion: np.ndarray | None = None) -> Boxes3D:
        """Every primitive the rays can hit at ``frame`` (actor parts first, then structures).

        ``motion``: :meth:`motion` of the frame if already computed.
        """
        self._check_frame(frame)
        motion = self.motion(frame) if motion is None else motion
        cols = np.flatnonzero(self.valid[frame])
        cols = cols[cols != self.ego_index]
        # Actors stand on the ground under their centre (a pedestrian on a raised sidewalk).
        z = self.z[cols].copy()
        z[:, 0] += self.ground.lookup(self.boxes[frame, cols, 0], self.boxes[frame, cols, 1])
        actors = actor_primitives(
            self.boxes[frame, cols],
            z,
            self.classes[cols],
            cols,
            motion[cols],
            self.actor_reflectivity[cols],
        )
        return Boxes3D.concat([actors, self.structures])

    def _geometry(self, frame: int) -> tuple[Boxes3D, np.ndarray, np.ndarray]:
        """``(primitives, sensor origins [Az, 3], headings [Az])`` of ``frame``, motion computed once."""
        motion = self.motion(frame)
        origins, headings = self.sensor_poses(frame, motion[self.ego_index])
        return self.primitives(frame, motion), origins, headings

    def _foliage_key(self, frame: int) -> int:
        gen = np.random.Generator(np.random.PCG64([self.seed, int(frame), 0xF011]))
        return int(gen.bit_generator.random_raw())

    def cast(self, frame: int, *, method: str = "numba") -> tuple[RayHits, Boxes3D]:
        """Noise-free nearest hits of every ray at ``frame`` and the primitives they index.

        Args:
            frame: frame index.
            method: ``"numba"`` (fast, culled) or ``"reference"`` (brute force, numpy).
        """
        hits, prims, _ = self._cast(frame, method)
        return hits, prims

    def _cast(
        self, frame: int, method: str
    ) -> tuple[RayHits, Boxes3D, tuple[np.ndarray, np.ndarray]]:
        try:
            caster = _METHODS[method]
        except KeyError:
            raise ValueError(f"method must be one of {sorted(_METHODS)}, got {method!r}") from None
        prims, origins, headings = self._geometry(frame)
        args = (prims, origins, headings, self.beam_angles, self.azimuths, self.lidar.max_range)
        kwargs = {
            "column_times": self.column_times,
            "foliage_key": self._foliage_key(frame),
            "foliage_density": self.lidar.foliage_density,
            "ground": self.ground,
        }
        if method == "numba":
            hits = cast_rays(*args, **kwargs, parallel=self.parallel)  # type: ignore[arg-type]
        else:
            hits = caster(*args, **kwargs)
        return hits, prims, (origins, headings)

    def sweep(self, frame: int, *, method: str = "numba", noise: bool = True) -> Sweep:
        """The full sweep of ``frame``: ranges with noise and dropout, intensity, labels.

        Args:
            frame: frame index.
            method: caster, see :meth:`cast`.
            noise: False turns off range noise, detection losses, spurious returns and
                intensity noise (for comparisons).

        Returns:
            The sweep; deterministic in ``(seed, frame)`` and the configuration.
        """
        hits, prims, poses = self._cast(frame, method)
        return self._finish(
            frame, hits, prims, noise=noise, fast=method != "reference", poses=poses
        )

    def _noise_key(self, frame: int) -> int:
        """The 64-bit noise key of ``(seed, frame)`` (PCG64 seeded with the pair)."""
        gen = np.random.Generator(np.random.PCG64([self.seed, int(frame)]))
        return int(gen.bit_generator.random_raw())

    def _finish(
        self,
        frame: int,
        hits: RayHits,
        prims: Boxes3D,
        *,
        noise: bool,
        fast: bool = True,
        poses: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Sweep:
        """Labels, materials, reflectivity, detection, noise and intensity from the nearest hits.

        ``poses``: the sensor's ``(origins, headings)`` per column if already computed.
        """
        key = self._noise_key(frame) if noise else 0
        origins, headings = self.sensor_poses(frame) if poses is None else poses
        raster = self.materials
        args = (
            hits.t,
            hits.prim,
            hits.cos_incidence,
            hits.local,
            np.ascontiguousarray(prims.material, dtype=np.int64),
            np.ascontiguousarray(prims.owner, dtype=np.int64),
            np.ascontiguousarray(prims.reflectivity, dtype=np.float32),
            np.ascontiguousarray(prims.surface, dtype=np.int8),
            np.ascontiguousarray(prims.boxes, dtype=np.float64),
            np.ascontiguousarray(prims.z, dtype=np.float64),
            self.beam_angles,
            self.azimuths,
            origins,
            headings,
            raster.codes,
            raster.x0,
            raster.y0,
            raster.cell,
            raster.default,
            self.reflectivity,
            self._params,
            np.uint64(key),
            bool(noise),
        )
        if fast:
            # Recycled buffers (no page faults); the kernel writes every element.
            shape = hits.t.shape
            outs = (
                buffers.empty(shape, np.float32),
                buffers.empty(shape, np.uint8),
                buffers.empty(shape, np.int8),
                buffers.empty(shape, np.int32),
            )
            _finish_kernel(*args, *outs)
            rng_m, inten, material, owner = outs
        else:
            rng_m, inten, material, owner = _finish_reference(*args)
        return Sweep(rng_m, inten, material, owner, hits.t)

    def _check_frame(self, frame: int) -> None:
        if isinstance(frame, bool) or int(frame) != frame or not 0 <= frame < self.n_frames:
            raise ValueError(f"frame must be an integer in [0, {self.n_frames}), got {frame!r}")


_U16 = float(1 << 16)
_U24 = float(1 << 24)
# Standard-normal quantiles at the 65536 midpoints of [0, 1]: a 16-bit uniform indexes a
# normal deviate (tails to about 4.3 sigma), much cheaper than Box-Muller's log and cos per ray.
_NORMAL_TABLE = scipy.special.ndtri((np.arange(1 << 16, dtype=np.float64) + 0.5) / _U16).astype(
    np.float32
)


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_SPURIOUS = np.uint64(0x5851F42D4C957F2D)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)
_S16, _S48, _LOW16 = np.uint64(16), np.uint64(48), np.uint64(0xFFFF)
_S24, _S32, _LOW24 = np.uint64(24), np.uint64(32), np.uint64(0xFFFFFF)

# Indices into the ``params`` vector of the finish kernels (``LidarSource._params``).
_P_MIN, _P_MAX, _P_STD_R, _P_DROP, _P_STD_I, _P_ISCALE, _P_THR, _P_ORDER = range(8)
_P_SPUR, _P_SPUR_MAX, _P_GLASS, _P_PLATE, _P_LIGHT = range(8, 13)
# Spurious returns are faint: intensity uniform in [0, _SPURIOUS_INTENSITY].
_SPURIOUS_INTENSITY = 0.08


@numba.njit(cache=True)
def _ray_word(key: np.uint64, ray: int) -> np.uint64:
    """SplitMix64 output number ``ray + 1`` of the stream starting at ``key``: one word per ray.

    Counter-based: any ray's noise is computed on its own, in any order, with no buffers.
    """
    z = key + np.uint64(ray + 1) * _GOLDEN
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


def _ray_words(key: np.uint64, n: int) -> np.ndarray:
    """``_ray_word(key, i)`` for ``i`` in ``range(n)``, plain numpy (uint64 wraps around)."""
    z = np.uint64(key) + (np.arange(n, dtype=np.uint64) + np.uint64(1)) * _GOLDEN
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


def _ray_noise(bits: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(range normal, intensity normal, detection uniform in [0, 1))`` from uint64 words.

    Bits 0-15 and 16-31 index ``_NORMAL_TABLE``; bits 48-63 are the detection uniform (bits
    32-47 decide spurious returns).
    Plain numpy; ``_finish_kernel`` repeats it per ray.
    """
    z_r = _NORMAL_TABLE[(bits & _LOW16).astype(np.int64)].astype(np.float64)
    z_i = _NORMAL_TABLE[((bits >> _S16) & _LOW16).astype(np.int64)].astype(np.float64)
    ud = (bits >> _S48).astype(np.float64) / _U16
    return z_r, z_i, ud


def _surface_reference(
    surface: np.ndarray,
    paint: np.ndarray,
    lx: np.ndarray,
    ly: np.ndarray,
    uz: np.ndarray,
    hl: np.ndarray,
    hw: np.ndarray,
    face: np.ndarray,
    params: np.ndarray,
) -> np.ndarray:
    """Reflectivity of vehicle hits from the part's layout, plain numpy (see ``_surface_rho``)."""
    glass, plate, light = params[_P_GLASS], params[_P_PLATE], params[_P_LIGHT]
    end, side = face == 0, face == 1
    vertical = end | side
    centre = np.abs(ly) < 0.26
    rho = paint.astype(np.float64).copy()
    body = surface == SURFACE_BODY
    rho = np.where(body & end & centre & (uz >= 0.35) & (uz <= 0.65), plate, rho)
    lamp = body & end & ~centre & (np.abs(ly) > hw - 0.45) & (uz >= 0.6) & (uz <= 0.9)
    rho = np.where(lamp, light, rho)
    rho = np.where((surface == SURFACE_CABIN) & vertical & (uz < 0.85), glass, rho)
    bus = surface == SURFACE_BUS
    window = bus & ((side & (uz >= 0.45) & (uz <= 0.85)) | (end & (uz >= 0.45) & (uz <= 0.9)))
    low = bus & end & ~window
    rho = np.where(low & centre & (uz >= 0.08) & (uz <= 0.2), plate, rho)
    bus_lamp = low & ~centre & (np.abs(ly) > hw - 0.4) & (uz >= 0.1) & (uz <= 0.3)
    rho = np.where(bus_lamp, light, rho)
    return np.where(window, glass, rho)


@numba.njit(cache=True)
def _surface_rho(
    surface: int,
    paint: float,
    lx: float,
    ly: float,
    uz: float,
    hl: float,
    hw: float,
    face: int,
    params: np.ndarray,
) -> float:
    """Reflectivity of a hit on a vehicle part at local ``(lx, ly)`` [m], relative height ``uz``.

    ``face``: 0 front/rear (x), 1 side (y), 2 top. Plates (0.52 m wide) and lamps (the outer
    0.45 m) on the ends of a body; windows on a cabin's vertical faces below 85% of its height;
    a bus's window band (45-85% up its sides, 45-90% on its ends), plate and lamps low on its ends.
    """
    end = face == 0
    vertical = face != 2
    centre = abs(ly) < 0.26
    if surface == 1:
        if end and centre and 0.35 <= uz <= 0.65:
            return params[_P_PLATE]
        if end and not centre and abs(ly) > hw - 0.45 and 0.6 <= uz <= 0.9:
            return params[_P_LIGHT]
    elif surface == 2:
        if vertical and uz < 0.85:
            return params[_P_GLASS]
    elif surface == 3:
        if (face == 1 and 0.45 <= uz <= 0.85) or (end and 0.45 <= uz <= 0.9):
            return params[_P_GLASS]
        if end and centre and 0.08 <= uz <= 0.2:
            return params[_P_PLATE]
        if end and not centre and abs(ly) > hw - 0.4 and 0.1 <= uz <= 0.3:
            return params[_P_LIGHT]
    return paint


def _finish_reference(
    t: np.ndarray,
    prim: np.ndarray,
    cos_inc: np.ndarray,
    local: np.ndarray,
    prim_material: np.ndarray,
    prim_owner: np.ndarray,
    prim_refl: np.ndarray,
    prim_surface: np.ndarray,
    prim_boxes: np.ndarray,
    prim_z: np.ndarray,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    origins: np.ndarray,
    headings: np.ndarray,
    codes: np.ndarray,
    x0: float,
    y0: float,
    cell: float,
    default: int,
    reflectivity: np.ndarray,
    params: np.ndarray,
    key: np.uint64,
    noise: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Plain numpy version of :func:`_finish_kernel` (the reference for tests).

    Args:
        t, prim, cos_inc, local: the hits (``RayHits`` fields), ``[B, Az]`` (``local [2, B, Az]``).
        prim_*: ``[P, ...]`` per primitive (``Boxes3D`` fields).
        beam_angles, azimuths: the ray tables.
        origins, headings: ``[Az, 3]``, ``[Az]`` sensor pose per column.
        codes, x0, y0, cell, default: the ground ``MaterialRaster``.
        reflectivity: float32 ``[len(MATERIALS)]``.
        params: float64 ``[13]`` radiometry (``LidarSource._params``).
        key: noise key; ray ``b * Az + a`` draws from ``_ray_word(key, b * Az + a)`` and
            ``_ray_word(key ^ _SPURIOUS, b * Az + a)``.
        noise: False: no range noise, detection losses, spurious returns or intensity noise.

    Returns:
        ``(range float32, intensity uint8, material int8, owner int32)``, all ``[B, Az]``.
    """
    shape = t.shape
    ret = (prim != NO_HIT) & (t >= params[_P_MIN]) & (t <= params[_P_MAX])
    is_box = prim >= 0
    pidx = np.where(is_box, prim, 0)
    material = np.full(shape, -1, dtype=np.int64)
    owner = np.full(shape, Sweep.NO_RETURN_OWNER, dtype=np.int32)
    material[is_box] = prim_material[pidx[is_box]]
    owner[is_box] = prim_owner[pidx[is_box]]
    el = np.broadcast_to(beam_angles[:, None], shape)
    phi = azimuths[None, :] + headings[None, :]
    horiz = np.where(np.isfinite(t), t, 0.0) * np.cos(el)
    wx = origins[None, :, 0] + horiz * np.cos(phi)
    wy = origins[None, :, 1] + horiz * np.sin(phi)
    wz = origins[None, :, 2] + np.where(np.isfinite(t), t, 0.0) * np.sin(el)
    ground = prim == GROUND
    raster = MaterialRaster(codes, x0, y0, cell, default)
    material[ground] = raster.lookup(wx[ground], wy[ground])
    owner[ground] = Sweep.GROUND_OWNER
    rho = reflectivity[np.where(material >= 0, material, 0)].astype(np.float64)
    own_refl = prim_refl[pidx].astype(np.float64)
    rho = np.where(is_box & (own_refl >= 0), own_refl, rho)
    # Vehicle surfaces: the hit in the part's frame at the column's time (from the caster).
    surf = np.where(is_box, prim_surface[pidx], 0)
    on = surf > 0
    if on.any():
        b_i, a_i = np.nonzero(on)
        p = pidx[b_i, a_i]
        lx = local[0, b_i, a_i].astype(np.float64)
        ly = local[1, b_i, a_i].astype(np.float64)
        hl, hw = prim_boxes[p, 2] / 2, prim_boxes[p, 3] / 2
        z0, h = prim_z[p, 0], prim_z[p, 1]
        uz = (wz[b_i, a_i] - z0) / h
        gaps = np.stack([hl - np.abs(lx), hw - np.abs(ly), z0 + h - wz[b_i, a_i]], axis=1)
        face = np.argmin(gaps, axis=1)
        rho[b_i, a_i] = _surface_reference(
            surf[b_i, a_i], rho[b_i, a_i], lx, ly, uz, hl, hw, face, params
        )
    gain = rho * (0.25 + 0.75 * cos_inc.astype(np.float64))
    r_safe = np.maximum(np.where(np.isfinite(t), t, 1.0), 0.1)
    rng_m = np.where(ret, t, 0.0)
    inten = gain / (1.0 + r_safe / params[_P_ISCALE])
    if noise:
        z_r, z_i, u_d = _ray_noise(_ray_words(key, t.size).reshape(shape))
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            # q = threshold / signal, signal = gain / r^2; detected iff u (1 + q^n) < 1 - dropout.
            q = np.where(gain > 0, params[_P_THR] * r_safe * r_safe / gain, np.inf)
            qn = q.copy()
            for _ in range(int(params[_P_ORDER]) - 1):
                qn *= q
            detected = u_d * (1.0 + qn) < 1.0 - params[_P_DROP]
            sigma = params[_P_STD_R] * np.minimum(np.sqrt(1.0 + q), 5.0)
        rng_m = rng_m + np.where(ret, sigma, 0.0) * z_r
        inten = inten + params[_P_STD_I] * z_i
        ret &= detected
    # Noise must not turn a return into "no return" (0) or push it past the maximum range.
    rng_out = np.where(ret, np.clip(rng_m, 1e-3, params[_P_MAX]), 0.0).astype(np.float32)
    inten_u8 = np.where(ret, np.floor(np.clip(inten, 0.0, 1.0) * 255.0 + 0.5), 0).astype(np.uint8)
    material = np.where(ret, material, -1).astype(np.int8)
    owner = np.where(ret, owner, Sweep.NO_RETURN_OWNER).astype(np.int32)
    if noise and params[_P_SPUR] > 0:
        words = _ray_words(key, t.size).reshape(shape)
        w2 = _ray_words(np.uint64(key) ^ _SPURIOUS, t.size).reshape(shape)
        spur = ((words >> _S32) & _LOW16).astype(np.float64) / _U16 < params[_P_SPUR]
        r_s = params[_P_MIN] + (w2 & _LOW24).astype(np.float64) / _U24 * (
            params[_P_SPUR_MAX] - params[_P_MIN]
        )
        spur &= ~ret | (r_s < rng_out)
        i_s = ((w2 >> _S24) & _LOW16).astype(np.float64) / _U16 * _SPURIOUS_INTENSITY
        rng_out = np.where(spur, r_s, rng_out).astype(np.float32)
        inten_u8 = np.where(spur, np.floor(i_s * 255.0 + 0.5), inten_u8).astype(np.uint8)
        material = np.where(spur, -1, material).astype(np.int8)
        owner = np.where(spur, Sweep.SPURIOUS_OWNER, owner).astype(np.int32)
    return rng_out, inten_u8, material, owner


@numba.njit(cache=True)
def _finish_kernel(
    t: np.ndarray,
    prim: np.ndarray,
    cos_inc: np.ndarray,
    local: np.ndarray,
    prim_material: np.ndarray,
    prim_owner: np.ndarray,
    prim_refl: np.ndarray,
    prim_surface: np.ndarray,
    prim_boxes: np.ndarray,
    prim_z: np.ndarray,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    origins: np.ndarray,
    headings: np.ndarray,
    codes: np.ndarray,
    x0: float,
    y0: float,
    cell: float,
    default: int,
    reflectivity: np.ndarray,
    params: np.ndarray,
    key: np.uint64,
    noise: bool,
    rng_out: np.ndarray,
    inten_out: np.ndarray,
    mat_out: np.ndarray,
    own_out: np.ndarray,
) -> None:
    """Materials (ground ones from the raster), owners, reflectivity, detection, noise and
    intensity per ray. Same arguments as :func:`_finish_reference`; its results are written
    to ``rng_out`` (float32), ``inten_out`` (uint8), ``mat_out`` (int8), ``own_out`` (int32),
    all ``[B, Az]`` (any contents on entry: every element is written)."""
    n_b, n_az = t.shape
    rng_out[:] = 0.0
    inten_out[:] = 0
    mat_out[:] = -1
    own_out[:] = NO_RETURN_OWNER
    n_y, n_x = codes.shape
    table = _NORMAL_TABLE
    min_r = params[_P_MIN]
    max_r = params[_P_MAX]
    thr = params[_P_THR]
    order = int(params[_P_ORDER])
    keep = 1.0 - params[_P_DROP]
    inv_scale = 1.0 / params[_P_ISCALE]
    spur_rate = params[_P_SPUR] if noise else 0.0
    spur_span = params[_P_SPUR_MAX] - min_r
    spur_key = key ^ _SPURIOUS
    cphi = np.cos(azimuths + headings)
    sphi = np.sin(azimuths + headings)
    for b in range(n_b):
        ce = math.cos(beam_angles[b])
        se = math.sin(beam_angles[b])
        for a in range(n_az):
            ray = b * n_az + a
            w = _ray_word(key, ray) if noise else np.uint64(0)
            p = prim[b, a]
            tt = t[b, a]
            ok = p != NO_HIT and tt >= min_r and tt <= max_r
            if ok:
                if p >= 0:
                    m = prim_material[p]
                    own = prim_owner[p]
                    rho = float(prim_refl[p])
                    if rho < 0:
                        rho = float(reflectivity[m])
                    surf = prim_surface[p]
                    if surf > 0:
                        lx = float(local[0, b, a])
                        ly = float(local[1, b, a])
                        hl = 0.5 * prim_boxes[p, 2]
                        hw = 0.5 * prim_boxes[p, 3]
                        wz = origins[a, 2] + tt * se
                        z0 = prim_z[p, 0]
                        h = prim_z[p, 1]
                        g0 = hl - abs(lx)
                        g1 = hw - abs(ly)
                        g2 = z0 + h - wz
                        face = 0
                        if g1 < g0:
                            face = 1
                        if g2 < min(g0, g1):
                            face = 2
                        rho = _surface_rho(surf, rho, lx, ly, (wz - z0) / h, hl, hw, face, params)
                else:
                    horiz = tt * ce
                    wx = origins[a, 0] + horiz * cphi[a]
                    wy = origins[a, 1] + horiz * sphi[a]
                    fi = math.floor((wx - x0) / cell)
                    fj = math.floor((wy - y0) / cell)
                    if fi >= 0 and fi < n_x and fj >= 0 and fj < n_y:
                        m = codes[int(fj), int(fi)]
                    else:
                        m = default
                    own = GROUND_OWNER
                    rho = float(reflectivity[m])
                gain = rho * (0.25 + 0.75 * float(cos_inc[b, a]))
                r_safe = max(tt, 0.1)
                val = gain / (1.0 + r_safe * inv_scale)
                r = tt
                if noise:
                    q = thr * r_safe * r_safe / gain if gain > 0 else np.inf
                    qn = q
                    for _ in range(order - 1):
                        qn *= q
                    # Detected with probability keep / (1 + q^n): u (1 + q^n) < keep.
                    ud = np.float64(w >> _S48) / _U16
                    if ud * (1.0 + qn) >= keep:
                        ok = False
                    else:
                        z_r = np.float64(table[np.int64(w & _LOW16)])
                        z_i = np.float64(table[np.int64((w >> _S16) & _LOW16)])
                        r = tt + params[_P_STD_R] * min(math.sqrt(1.0 + q), 5.0) * z_r
                        val = val + params[_P_STD_I] * z_i
                if ok:
                    rng_out[b, a] = np.float32(min(max(r, 1e-3), max_r))
                    val = min(max(val, 0.0), 1.0)
                    inten_out[b, a] = np.uint8(math.floor(val * 255.0 + 0.5))
                    mat_out[b, a] = m
                    own_out[b, a] = own
            # Spurious returns: bits 32-47 of the ray's word decide, a second word places them.
            if spur_rate > 0 and np.float64((w >> _S32) & _LOW16) / _U16 < spur_rate:
                w2 = _ray_word(spur_key, ray)
                r_s = min_r + np.float64(w2 & _LOW24) / _U24 * spur_span
                if not ok or r_s < rng_out[b, a]:
                    rng_out[b, a] = np.float32(r_s)
                    i_s = np.float64((w2 >> _S24) & _LOW16) / _U16 * _SPURIOUS_INTENSITY
                    inten_out[b, a] = np.uint8(math.floor(i_s * 255.0 + 0.5))
                    mat_out[b, a] = -1
                    own_out[b, a] = SPURIOUS_OWNER


def terrain_record(terrain: Terrain | None) -> list[float] | None:
    """``scene.metadata["terrain"]``: ``[amplitude, wavenumber, direction, phase]`` of a sloped
    :class:`~scenegym.sensors.ground.Terrain`, None for level ground (JSON as it is)."""
    if terrain is None:
        return None
    return [terrain.amplitude, terrain.wavenumber, terrain.direction, terrain.phase]


def scene_terrain(scene: Scene) -> Terrain | None:
    """The sloped :class:`~scenegym.sensors.ground.Terrain` under ``scene``'s map (None: level):
    its :class:`LidarSource`'s, else the one ``scene.metadata["terrain"]`` records (a stored
    scene: :func:`terrain_record`). A scene with neither, such as a hand-built one or one stored
    before the terrain was recorded, is level. The map's large-scale ground (the swell; curbs
    and camber are not in it): ``scenegym.bev.featurize`` measures LiDAR heights from it, as a
    map's ground-height prior does (HDNET, Yang et al. 2018)."""
    src = scene.lidar_source
    if isinstance(src, LidarSource):
        return src.ground_config.draw_terrain(src.seed)
    rec = scene.metadata.get("terrain")
    if rec is None:
        return None
    if len(rec) != 4 or not all(math.isfinite(float(v)) for v in rec):
        raise ValueError(
            "scene.metadata['terrain'] must be [amplitude, wavenumber, direction, phase] "
            f"(finite numbers) or None, got {rec!r}"
        )
    return Terrain(*(float(v) for v in rec))


def ground_lift(scene: Scene, frame: int) -> np.ndarray:
    """float64 ``[A]``: the ground under each actor's centre above the ground under the SDV at
    ``frame`` [m] (0 for actors not valid then): where an actor stands in the ego frame, whose
    ``z = 0`` is the ground under the SDV (an actor's ``scene.z`` is from its own ground).

    A scene with a :class:`LidarSource` uses its relief (curbs, camber, terrain); another (a
    stored scene) its recorded terrain, :func:`scene_terrain` (curbs and camber, a few
    centimetres, left out)."""
    frame = int(frame)
    boxes = scene.boxes[frame]
    valid = scene.valid[frame] & np.isfinite(boxes[:, :2]).all(axis=1)
    out = np.zeros(boxes.shape[0])
    src = scene.lidar_source
    ego = boxes[scene.ego_index, :2]
    if isinstance(src, LidarSource):
        out[valid] = src.ground.lookup(boxes[valid, 0], boxes[valid, 1])
        return np.where(valid, out - src.ground_height(frame), 0.0)
    terrain = scene_terrain(scene)
    if terrain is None or not np.isfinite(ego).all():
        return out
    out[valid] = terrain.height(boxes[valid, 0], boxes[valid, 1]) - terrain.height(*ego)
    return out


def make_lidar_source(
    scene_map: MapLayers,
    boxes: np.ndarray,
    valid: np.ndarray,
    z: np.ndarray,
    classes: np.ndarray,
    ego_index: int,
    lidar: LidarConfig,
    seed: int,
    *,
    dt: float = 0.1,
    ground: GroundConfig | None = None,
) -> LidarSource:
    """The LiDAR of a scene as ``frame -> (range float32 [B, Az] m, intensity uint8 [B, Az])``.

    Args:
        scene_map: the vector map (ground materials) and its static structures.
        boxes: float64 ``[F, A, 5]`` world-frame actor boxes; NaN where not valid.
        valid: bool ``[F, A]``.
        z: float64 ``[A, 2]`` ``(z_bottom, h)`` per actor [m].
        classes: int ``[A]`` indices into ``ACTOR_CLASSES`` (the parts per class).
        ego_index: the SDV's column; its own box is never hit. Must be valid in every frame.
        lidar: the sensor configuration.
        seed: seeds the paint per actor, and range noise, detection, spurious returns, foliage
            and intensity noise per frame as ``(seed, frame)``.
        dt: time step of the actor log [s] (the rolling shutter interpolates between frames).
        ground: how the ground's relief (curbs, camber) is drawn per map (None: the default
            ``GroundConfig()``; ``GroundConfig(flat=True)``: the plane ``z = 0``).

    Returns:
        A picklable :class:`LidarSource`; range 0 means no return.

    Raises:
        ValueError: naming the argument, for bad shapes, classes, ego index, seed or config.
    """
    return LidarSource(
        scene_map, boxes, valid, z, classes, ego_index, lidar, seed, dt=dt, ground=ground
    )
