"""The spinning multi-beam LiDAR of a scene: geometry per frame, casting, noise and intensity.

``make_lidar_source(...)`` (the Sensor -> world interface) returns a :class:`LidarSource`, a
picklable callable ``frame -> (range float32 [B, Az] m, intensity uint8 [B, Az])``. The sensor
sits at ``(mount_x, 0, mount_height)`` in the ego frame of each frame; a column's azimuth is
``LidarConfig.azimuths()[a]``, counter-clockwise from the ego's +x; a beam's elevation is
``LidarConfig.beam_angles()[b]``. A point is ``sensor + range * (cos el cos az, cos el sin az,
sin el)`` in the ego frame, as ``Scene.lidar`` computes it. All rays of a sweep are cast at the
frame's instant (no rolling-shutter motion within the 0.1 s revolution).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections import OrderedDict
from collections.abc import Callable

import numba
import numpy as np
import scipy.special

from scenegym.presets import LidarConfig
from scenegym.scene import ACTOR_CLASSES, MapLayers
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
    "LidarSource",
    "Sweep",
    "actor_primitives",
    "make_lidar_source",
    "structure_primitives",
]

#: Two-box vehicle shapes per class in ``ACTOR_CLASSES`` order: each part is
#: ``(x_offset, length, width, z_from, z_to)`` as fractions of the actor's length, length, width,
#: height, height (offset along the heading from the box centre). Parts stay inside the box.
ACTOR_PARTS: dict[str, tuple[tuple[float, float, float, float, float], ...]] = {
    "car": ((0.0, 1.0, 1.0, 0.0, 0.55), (-0.06, 0.50, 0.90, 0.55, 1.0)),
    "suv": ((0.0, 1.0, 1.0, 0.0, 0.60), (-0.07, 0.62, 0.94, 0.60, 1.0)),
    # A cab in front and a cargo box behind it, raised off the ground on its frame.
    "truck": ((0.38, 0.24, 1.0, 0.0, 0.80), (-0.12, 0.76, 1.0, 0.12, 1.0)),
    "bus": ((0.0, 1.0, 1.0, 0.05, 1.0),),
}

_METHODS: dict[str, Callable[..., RayHits]] = {
    "numba": cast_rays,
    "reference": cast_rays_reference,
}


def _parts_table() -> np.ndarray:
    """``[C, 2, 6]``: per class two parts ``(used, x_off, l, w, z_from, z_to)``."""
    table = np.zeros((len(ACTOR_CLASSES), 2, 6))
    for c, name in enumerate(ACTOR_CLASSES):
        for k, part in enumerate(ACTOR_PARTS[name]):
            table[c, k, 0] = 1.0
            table[c, k, 1:] = part
    return table


_PARTS = _parts_table()


def actor_primitives(
    boxes: np.ndarray, z: np.ndarray, classes: np.ndarray, columns: np.ndarray
) -> Boxes3D:
    """The 3D parts of actors (body + cabin, see ``ACTOR_PARTS``), world frame.

    Args:
        boxes: float64 ``[N, 5]`` world footprints ``(x, y, l, w, theta)``.
        z: float64 ``[N, 2]`` ``(z_bottom, h)``.
        classes: int64 ``[N]`` indices into ``ACTOR_CLASSES``.
        columns: int64 ``[N]`` actor columns, stored as ``Boxes3D.owner``.

    Returns:
        Up to ``2 N`` boxes of material ``vehicle_body``, grouped by actor.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    z = np.asarray(z, dtype=np.float64).reshape(-1, 2)
    parts = _PARTS[np.asarray(classes, dtype=np.int64)]  # (N, 2, 6)
    used = parts[..., 0] > 0
    c = np.cos(boxes[:, 4])[:, None]
    s = np.sin(boxes[:, 4])[:, None]
    length = boxes[:, 2:3]
    off = parts[..., 1] * length
    out = np.empty(parts.shape[:2] + (5,))
    out[..., 0] = boxes[:, 0:1] + c * off
    out[..., 1] = boxes[:, 1:2] + s * off
    out[..., 2] = parts[..., 2] * length
    out[..., 3] = parts[..., 3] * boxes[:, 3:4]
    out[..., 4] = boxes[:, 4:5]
    zz = np.empty(parts.shape[:2] + (2,))
    zz[..., 0] = z[:, 0:1] + parts[..., 4] * z[:, 1:2]
    zz[..., 1] = (parts[..., 5] - parts[..., 4]) * z[:, 1:2]
    owner = np.broadcast_to(np.asarray(columns, dtype=np.int64)[:, None], used.shape)
    mat = np.full(used.shape, material_index("vehicle_body"), dtype=np.int64)
    return Boxes3D(out[used], zz[used], mat[used], owner[used].copy())


def structure_primitives(scene_map: MapLayers) -> Boxes3D:
    """The map's static structures as ``Boxes3D`` (owner ``-1 - s``), degenerate ones dropped."""
    st = scene_map.structures
    n = len(st)
    boxes = np.asarray(st.boxes, dtype=np.float64).reshape(n, 5)
    z = np.asarray(st.z, dtype=np.float64).reshape(n, 2)
    keep = np.isfinite(boxes).all(axis=1) & np.isfinite(z).all(axis=1)
    keep &= (boxes[:, 2] > 0) & (boxes[:, 3] > 0) & (z[:, 1] > 0)
    return Boxes3D(
        boxes[keep],
        z[keep],
        np.asarray(st.material, dtype=np.int64).reshape(n)[keep],
        (-1 - np.arange(n, dtype=np.int64))[keep],
    )


@dataclasses.dataclass(frozen=True, eq=False)
class Sweep:
    """One sweep, all arrays ``[B, Az]`` (beams top first, azimuth columns).

    Attributes:
        range: float32 measured range [m]; 0 = no return.
        intensity: uint8 intensity (0 where no return).
        material: int8 material index of the surface hit (``MATERIALS``); -1 = no return.
        owner: int32 actor column hit, ``-1 - s`` for structure ``s``, ``GROUND_OWNER`` for the
            ground, ``NO_RETURN_OWNER`` for no return (or a dropped one).
        true_range: float64 noise-free range of the nearest hit [m]; ``inf`` if none.
    """

    range: np.ndarray
    intensity: np.ndarray
    material: np.ndarray
    owner: np.ndarray
    true_range: np.ndarray

    GROUND_OWNER = -(10**9)
    NO_RETURN_OWNER = -(10**9) - 1


GROUND_OWNER = Sweep.GROUND_OWNER
NO_RETURN_OWNER = Sweep.NO_RETURN_OWNER


class LidarSource:
    """The LiDAR of one scene; call it with a frame index.

    Build it with :func:`make_lidar_source`. Picklable: arrays, the map and the configuration (the
    ground's material raster is rebuilt on first use, about 0.2 s for an urban map).
    Calls keep the last ``cache_frames`` sweeps (read-only arrays): BEV featurization reads each
    sweep ``T_h`` times, once per sample that has it in its history.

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
        cache_frames: int = 16,
        parallel: bool = False,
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
        self.beam_angles = lidar.beam_angles()
        self.azimuths = lidar.azimuths()
        self.sensor_offset = np.array([lidar.mount_x, 0.0, lidar.mount_height])
        self.structures = structure_primitives(scene_map)
        self.scene_map = scene_map
        self._materials: MaterialRaster | None = None  # built on first use, not pickled
        self.reflectivity = np.asarray(lidar.reflectivity, dtype=np.float32)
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
        del state["_lock"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    @property
    def materials(self) -> MaterialRaster:
        """The ground's material raster (world frame), built from the map on first use."""
        with self._lock:
            if self._materials is None:
                self._materials = MaterialRaster.from_map(self.scene_map)
            return self._materials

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

    def sensor_pose(self, frame: int) -> tuple[np.ndarray, float]:
        """``(origin float64 [3] world [m], heading [rad])`` of the sensor at ``frame``."""
        self._check_frame(frame)
        ex, ey, _, _, th = self.boxes[frame, self.ego_index]
        c, s = math.cos(th), math.sin(th)
        mx, my, mz = self.sensor_offset
        return np.array([ex + c * mx - s * my, ey + s * mx + c * my, mz]), float(th)

    def primitives(self, frame: int) -> Boxes3D:
        """Every box the rays can hit at ``frame`` (actor parts first, then structures)."""
        self._check_frame(frame)
        cols = np.flatnonzero(self.valid[frame])
        cols = cols[cols != self.ego_index]
        actors = actor_primitives(self.boxes[frame, cols], self.z[cols], self.classes[cols], cols)
        return Boxes3D.concat([actors, self.structures])

    def cast(self, frame: int, *, method: str = "numba") -> tuple[RayHits, Boxes3D]:
        """Noise-free nearest hits of every ray at ``frame`` and the boxes they index.

        Args:
            frame: frame index.
            method: ``"numba"`` (fast, culled) or ``"reference"`` (brute force, numpy).
        """
        try:
            caster = _METHODS[method]
        except KeyError:
            raise ValueError(f"method must be one of {sorted(_METHODS)}, got {method!r}") from None
        prims = self.primitives(frame)
        origin, heading = self.sensor_pose(frame)
        args = (prims, origin, heading, self.beam_angles, self.azimuths, self.lidar.max_range)
        hits = cast_rays(*args, parallel=self.parallel) if method == "numba" else caster(*args)
        return hits, prims

    def sweep(self, frame: int, *, method: str = "numba", noise: bool = True) -> Sweep:
        """The full sweep of ``frame``: ranges with noise and dropout, intensity, labels.

        Args:
            frame: frame index.
            method: caster, see :meth:`cast`.
            noise: False turns off range noise, dropout and intensity noise (for comparisons).

        Returns:
            The sweep; deterministic in ``(seed, frame)`` and the configuration.
        """
        hits, prims = self.cast(frame, method=method)
        return self._finish(frame, hits, prims, noise=noise, fast=method != "reference")

    def _noise_key(self, frame: int) -> int:
        """The 64-bit noise key of ``(seed, frame)`` (PCG64 seeded with the pair)."""
        gen = np.random.Generator(np.random.PCG64([self.seed, int(frame)]))
        return int(gen.bit_generator.random_raw())

    def _finish(
        self, frame: int, hits: RayHits, prims: Boxes3D, *, noise: bool, fast: bool = True
    ) -> Sweep:
        """Labels, materials, noise, dropout and intensity from the nearest hits."""
        cfg = self.lidar
        key = self._noise_key(frame) if noise else 0
        origin, heading = self.sensor_pose(frame)
        raster = self.materials
        finish = _finish_kernel if fast else _finish_reference
        rng_m, inten, material, owner = finish(
            hits.t,
            hits.prim,
            hits.cos_incidence,
            np.ascontiguousarray(prims.material, dtype=np.int64),
            np.ascontiguousarray(prims.owner, dtype=np.int64),
            self.beam_angles,
            self.azimuths,
            origin,
            float(heading),
            raster.codes,
            raster.x0,
            raster.y0,
            raster.cell,
            raster.default,
            self.reflectivity,
            float(cfg.min_range),
            float(cfg.max_range),
            np.uint64(key),
            bool(noise),
            float(cfg.range_noise_std),
            float(cfg.dropout),
            float(cfg.intensity_noise_std),
        )
        return Sweep(rng_m, inten, material, owner, hits.t)

    def _check_frame(self, frame: int) -> None:
        if isinstance(frame, bool) or int(frame) != frame or not 0 <= frame < self.n_frames:
            raise ValueError(f"frame must be an integer in [0, {self.n_frames}), got {frame!r}")


_U16 = float(1 << 16)
# Standard-normal quantiles at the 65536 midpoints of [0, 1]: a 16-bit uniform indexes a
# normal deviate (tails to about 4.3 sigma), much cheaper than Box-Muller's log and cos per ray.
_NORMAL_TABLE = scipy.special.ndtri((np.arange(1 << 16, dtype=np.float64) + 0.5) / _U16).astype(
    np.float32
)


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)
_S16, _S48, _LOW16 = np.uint64(16), np.uint64(48), np.uint64(0xFFFF)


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
    """``(range normal, intensity normal, dropout uniform in [0, 1))`` from uint64 words.

    Bits 0-15 and 16-31 index ``_NORMAL_TABLE``; bits 48-63 are the dropout uniform.
    Plain numpy; ``_finish_kernel`` repeats it per ray.
    """
    z_r = _NORMAL_TABLE[(bits & _LOW16).astype(np.int64)].astype(np.float64)
    z_i = _NORMAL_TABLE[((bits >> _S16) & _LOW16).astype(np.int64)].astype(np.float64)
    ud = (bits >> _S48).astype(np.float64) / _U16
    return z_r, z_i, ud


def _finish_reference(
    t: np.ndarray,
    prim: np.ndarray,
    cos_inc: np.ndarray,
    prim_material: np.ndarray,
    prim_owner: np.ndarray,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    origin: np.ndarray,
    heading: float,
    codes: np.ndarray,
    x0: float,
    y0: float,
    cell: float,
    default: int,
    reflectivity: np.ndarray,
    min_range: float,
    max_range: float,
    key: np.uint64,
    noise: bool,
    std_r: float,
    dropout: float,
    std_i: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Plain numpy version of :func:`_finish_kernel` (the reference for tests).

    Args:
        t, prim, cos_inc: the hits (``RayHits`` fields), ``[B, Az]``.
        prim_material, prim_owner: ``[P]`` per box.
        beam_angles, azimuths, origin, heading: the rays.
        codes, x0, y0, cell, default: the ground ``MaterialRaster``.
        reflectivity: float32 ``[len(MATERIALS)]``.
        min_range, max_range: returns outside are dropped [m].
        key: noise key; ray ``b * Az + a`` draws from ``_ray_word(key, b * Az + a)``.
        noise: False: no range noise, dropout or intensity noise.
        std_r, dropout, std_i: range noise [m], dropout probability, intensity noise.

    Returns:
        ``(range float32, intensity uint8, material int8, owner int32)``, all ``[B, Az]``.
    """
    shape = t.shape
    ret = (prim != NO_HIT) & (t >= min_range) & (t <= max_range)
    is_box = prim >= 0
    pidx = np.where(is_box, prim, 0)
    material = np.full(shape, -1, dtype=np.int64)
    owner = np.full(shape, Sweep.NO_RETURN_OWNER, dtype=np.int32)
    material[is_box] = prim_material[pidx[is_box]]
    owner[is_box] = prim_owner[pidx[is_box]]
    ground = prim == GROUND
    el = np.broadcast_to(beam_angles[:, None], shape)[ground]
    phi = np.broadcast_to(azimuths[None, :] + heading, shape)[ground]
    horiz = t[ground] * np.cos(el)
    raster = MaterialRaster(codes, x0, y0, cell, default)
    material[ground] = raster.lookup(
        origin[0] + horiz * np.cos(phi), origin[1] + horiz * np.sin(phi)
    )
    owner[ground] = Sweep.GROUND_OWNER
    rng_m = np.where(ret, t, 0.0)
    inten = reflectivity[np.where(ret, material, 0)].astype(np.float64) * (
        0.25 + 0.75 * cos_inc.astype(np.float64)
    )
    if noise:
        z_r, z_i, u_d = _ray_noise(_ray_words(key, t.size).reshape(shape))
        rng_m = rng_m + std_r * z_r
        inten = inten + std_i * z_i
        ret &= u_d >= dropout
    # Noise must not turn a return into "no return" (0) or push it past the maximum range.
    rng_out = np.where(ret, np.clip(rng_m, 1e-3, max_range), 0.0).astype(np.float32)
    inten_u8 = np.where(ret, np.floor(np.clip(inten, 0.0, 1.0) * 255.0 + 0.5), 0).astype(np.uint8)
    return (
        rng_out,
        inten_u8,
        np.where(ret, material, -1).astype(np.int8),
        np.where(ret, owner, Sweep.NO_RETURN_OWNER).astype(np.int32),
    )


@numba.njit(cache=True)
def _finish_kernel(
    t: np.ndarray,
    prim: np.ndarray,
    cos_inc: np.ndarray,
    prim_material: np.ndarray,
    prim_owner: np.ndarray,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    origin: np.ndarray,
    heading: float,
    codes: np.ndarray,
    x0: float,
    y0: float,
    cell: float,
    default: int,
    reflectivity: np.ndarray,
    min_range: float,
    max_range: float,
    key: np.uint64,
    noise: bool,
    std_r: float,
    dropout: float,
    std_i: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Materials (ground ones from the raster), owners, noise, dropout and intensity per ray.

    Same arguments and results as :func:`_finish_reference`.
    """
    n_b, n_az = t.shape
    rng_out = np.zeros((n_b, n_az), dtype=np.float32)
    inten_out = np.zeros((n_b, n_az), dtype=np.uint8)
    mat_out = np.full((n_b, n_az), -1, dtype=np.int8)
    own_out = np.full((n_b, n_az), NO_RETURN_OWNER, dtype=np.int32)
    n_y, n_x = codes.shape
    table = _NORMAL_TABLE
    cphi = np.cos(azimuths + heading)
    sphi = np.sin(azimuths + heading)
    for b in range(n_b):
        ce = math.cos(beam_angles[b])
        for a in range(n_az):
            p = prim[b, a]
            tt = t[b, a]
            if p == NO_HIT or tt < min_range or tt > max_range:
                continue
            z_r = 0.0
            z_i = 0.0
            if noise:
                w = _ray_word(key, b * n_az + a)
                ud = np.float64(w >> _S48) / _U16
                if ud < dropout:
                    continue
                z_r = np.float64(table[np.int64(w & _LOW16)])
                z_i = np.float64(table[np.int64((w >> _S16) & _LOW16)])
            if p >= 0:
                m = prim_material[p]
                own = prim_owner[p]
            else:
                horiz = tt * ce
                fi = math.floor((origin[0] + horiz * cphi[a] - x0) / cell)
                fj = math.floor((origin[1] + horiz * sphi[a] - y0) / cell)
                if fi >= 0 and fi < n_x and fj >= 0 and fj < n_y:
                    m = codes[int(fj), int(fi)]
                else:
                    m = default
                own = GROUND_OWNER
            r = tt + std_r * z_r
            rng_out[b, a] = np.float32(min(max(r, 1e-3), max_range))
            val = float(reflectivity[m]) * (0.25 + 0.75 * float(cos_inc[b, a]))
            val = min(max(val + std_i * z_i, 0.0), 1.0)
            inten_out[b, a] = np.uint8(math.floor(val * 255.0 + 0.5))
            mat_out[b, a] = m
            own_out[b, a] = own
    return rng_out, inten_out, mat_out, own_out


def make_lidar_source(
    scene_map: MapLayers,
    boxes: np.ndarray,
    valid: np.ndarray,
    z: np.ndarray,
    classes: np.ndarray,
    ego_index: int,
    lidar: LidarConfig,
    seed: int,
) -> LidarSource:
    """The LiDAR of a scene as ``frame -> (range float32 [B, Az] m, intensity uint8 [B, Az])``.

    Args:
        scene_map: the vector map (ground materials) and its static structures (hit as boxes).
        boxes: float64 ``[F, A, 5]`` world-frame actor boxes; NaN where not valid.
        valid: bool ``[F, A]``.
        z: float64 ``[A, 2]`` ``(z_bottom, h)`` per actor [m].
        classes: int ``[A]`` indices into ``ACTOR_CLASSES`` (the two-box shape per class).
        ego_index: the SDV's column; its own box is never hit. Must be valid in every frame.
        lidar: the sensor configuration.
        seed: seeds range noise, dropout and intensity noise per frame as ``(seed, frame)``.

    Returns:
        A picklable :class:`LidarSource`; range 0 means no return.

    Raises:
        ValueError: naming the argument, for bad shapes, classes, ego index, seed or config.
    """
    return LidarSource(scene_map, boxes, valid, z, classes, ego_index, lidar, seed)
