"""Ray casting of a spinning multi-beam LiDAR against a ground plane and 3D primitives.

Primitives (``Boxes3D.kind``), each described by an oriented box ``(x, y, l, w, theta)`` with
``(z_bottom, h)``:

- ``BOX``: the box itself (buildings, vehicle parts).
- ``CYLINDER``: the vertical elliptic cylinder inscribed in it (poles, tree trunks).
- ``FOLIAGE``: the ellipsoid inscribed in it as a sparse volume (tree crowns): a ray that crosses
  ``d`` metres of it returns from it with probability ``1 - exp(-density * d)``, at an
  exponentially distributed depth. The draw is counter-based, keyed by ``(foliage_key, primitive,
  ray)``, so both casters see the same leaves.

Primitives may move during the sweep (rolling shutter): column ``a`` is cast at the time
``column_times[a]`` [s] from the frame time, with primitive ``p`` at
``boxes[p] + tau * motion[p, k]`` (``k = 0`` before the frame time, 1 after; ``motion`` is
``(vx, vy, omega)``) and the sensor at ``origin[a]`` with heading ``heading[a]``.

Two implementations with the same inputs and outputs:

- :func:`cast_rays`: numba, bin by bin of azimuth columns (optionally on numba's threads: bins
  are independent). Each primitive gets an azimuth window (the columns its footprint, grown by
  its motion and the sensor's during the sweep, subtends from the sensor) and an elevation
  window (the beams that can reach its height span at its distance); only the rays inside both
  windows are tested. The tests are factored into a horizontal part (one per column) and a
  vertical part (one per beam).
- :func:`cast_rays_reference`: plain numpy, every ray against every primitive in full 3D. The
  reference for tests.

Conventions: a ray of beam ``b`` and column ``a`` leaves the sensor at ``origin[a]`` (world
frame) with elevation ``beam_angles[b]`` and world azimuth ``azimuths[a] + heading[a]``
(azimuths are counter-clockwise from the ego's +x). The range ``t`` is the distance along the
ray [m]. The ground is the plane ``z = 0``, or with ``ground`` a :class:`GroundRaster`: a height
field of flat cells (curbs, camber, a sloped terrain; outside the raster, the nearest edge
cell's height). A ray meets it at the first sample ``s_k = k * cell`` of its horizontal
distance (``k >= ceil(s_lo / cell)``, ``s_lo`` where the ray comes down to the highest ground,
0 for a level or rising ray, which meets only ground above the sensor) whose ray height is at
or below the ground of the sample's cell ``H_k``; the hit is where the ray crosses ``H_k`` (the
cell's top) if that lies after the previous sample, else at the previous sample (the ray
entered a higher cell through its side, as a rising ray always does: a curb's face where the
step from the previous sample's cell is at least ``FACE_STEP``, with a vertical face's
incidence; the top's otherwise). Both
casters compute the samples from the same numpy tables (``cos``, ``sin`` of each column's
azimuth, ``tan`` of each beam), so they see the same cells.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from scenegym.sensors import buffers
from scenegym.sensors.ground import STEP, TILE, GroundRaster

__all__ = [
    "BOX",
    "CYLINDER",
    "FOLIAGE",
    "GROUND",
    "NO_HIT",
    "Boxes3D",
    "RayHits",
    "cast_rays",
    "cast_rays_reference",
    "foliage_words",
]

#: ``RayHits.prim`` value of a ray that hit the ground plane.
GROUND = -1
#: ``RayHits.prim`` value of a ray without a hit within range.
NO_HIT = -2

# Ground samples skipped at most at a time by the fast caster: the samples within a tile's width
# of one (GroundRaster.tile_max bounds their cells' heights).
_SKIP = TILE

#: A ground step at least this high [m] is a face (a curb's) where a ray enters it from the
#: side; lower steps (the stairs of a cambered road on its cells) count as the top.
FACE_STEP = 0.02

#: ``Boxes3D.kind`` values.
BOX = 0
CYLINDER = 1
FOLIAGE = 2

# Azimuth columns per bin of the culling lists: small enough that few boxes are listed for
# columns they do not cover, large enough that the lists stay short.
_BIN_COLUMNS = 8

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_PRIM = np.uint64(0xD6E8FEB86659FD93)
_S30, _S27, _S31 = np.uint64(30), np.uint64(27), np.uint64(31)
_S11, _S40, _LOW24 = np.uint64(11), np.uint64(40), np.uint64(0xFFFFFF)
_U24 = float(1 << 24)
_U53 = float(1 << 53)


@dataclasses.dataclass(frozen=True, eq=False)
class Boxes3D:
    """Oriented 3D primitives (rotated about z only), world frame at the frame time.

    Attributes:
        boxes: float64 ``[P, 5]`` footprints ``(x, y, l, w, theta)`` [m, rad].
        z: float64 ``[P, 2]`` ``(z_bottom, h)`` [m].
        material: int64 ``[P]`` indices into ``scenegym.scene.MATERIALS``.
        owner: int64 ``[P]``: the actor column for actor parts, ``-1 - s`` for structure ``s``.
        kind: int8 ``[P]``: ``BOX``, ``CYLINDER`` or ``FOLIAGE`` (None: all boxes).
        motion: float64 ``[P, 2, 3]`` ``(vx, vy, omega)`` [m/s, rad/s] before (``[:, 0]``) and
            after (``[:, 1]``) the frame time (None: static).
        reflectivity: float32 ``[P]`` diffuse reflectivity, or -1 for the material's (None: all -1).
        surface: int8 ``[P]`` vehicle surface layout of the part (``scenegym.sensors.lidar``:
            0 plain, 1 body with plate and lamps, 2 glazed cabin, 3 bus side; None: all 0).
    """

    boxes: np.ndarray
    z: np.ndarray
    material: np.ndarray
    owner: np.ndarray
    kind: np.ndarray = None  # type: ignore[assignment]
    motion: np.ndarray = None  # type: ignore[assignment]
    reflectivity: np.ndarray = None  # type: ignore[assignment]
    surface: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        p = self.boxes.shape[0] if self.boxes.ndim == 2 else -1
        if (
            self.boxes.shape != (p, 5)
            or self.z.shape != (p, 2)
            or self.material.shape != (p,)
            or self.owner.shape != (p,)
        ):
            raise ValueError(
                "Boxes3D: boxes [P, 5], z [P, 2], material [P], owner [P] expected, got "
                f"{self.boxes.shape}, {self.z.shape}, {self.material.shape}, {self.owner.shape}"
            )
        defaults: dict[str, tuple[np.ndarray, tuple[int, ...], type]] = {
            "kind": (np.zeros(p, dtype=np.int8), (p,), np.int8),
            "motion": (np.zeros((p, 2, 3)), (p, 2, 3), np.float64),
            "reflectivity": (np.full(p, -1.0, dtype=np.float32), (p,), np.float32),
            "surface": (np.zeros(p, dtype=np.int8), (p,), np.int8),
        }
        for name, (default, shape, dtype) in defaults.items():
            given = getattr(self, name)
            value = default if given is None else np.asarray(given, dtype=dtype)
            if value.shape != shape:
                raise ValueError(f"Boxes3D.{name} must be {list(shape)}, got {list(value.shape)}")
            object.__setattr__(self, name, value)
        if p and (self.kind.min() < BOX or self.kind.max() > FOLIAGE):
            raise ValueError(f"Boxes3D.kind must be in [{BOX}, {FOLIAGE}], got {self.kind}")

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    @property
    def moving(self) -> np.ndarray:
        """bool ``[P]``: the primitive moves during the sweep."""
        return (self.motion != 0).reshape(-1, 6).any(axis=1)

    def at(self, tau: float) -> Boxes3D:
        """The primitives posed at ``tau`` seconds from the frame time, static."""
        seg = 0 if tau < 0 else 1
        boxes = self.boxes.copy()
        boxes[:, 0] += tau * self.motion[:, seg, 0]
        boxes[:, 1] += tau * self.motion[:, seg, 1]
        boxes[:, 4] += tau * self.motion[:, seg, 2]
        return Boxes3D(
            boxes, self.z, self.material, self.owner, self.kind, np.zeros_like(self.motion),
            self.reflectivity, self.surface,
        )  # fmt: skip

    @staticmethod
    def concat(parts: list[Boxes3D]) -> Boxes3D:
        """Concatenate primitive sets (order kept: it breaks ties between equal ranges)."""
        return Boxes3D(
            np.concatenate([p.boxes for p in parts]).astype(np.float64, copy=False),
            np.concatenate([p.z for p in parts]).astype(np.float64, copy=False),
            np.concatenate([p.material for p in parts]).astype(np.int64, copy=False),
            np.concatenate([p.owner for p in parts]).astype(np.int64, copy=False),
            np.concatenate([p.kind for p in parts]),
            np.concatenate([p.motion for p in parts]),
            np.concatenate([p.reflectivity for p in parts]),
            np.concatenate([p.surface for p in parts]),
        )


@dataclasses.dataclass(frozen=True, eq=False)
class RayHits:
    """The nearest hit of every ray, all arrays ``[B, Az]`` (beams, azimuth columns).

    Attributes:
        t: float64 range along the ray [m]; ``inf`` where ``prim == NO_HIT``.
        prim: int32 index of the primitive hit, ``GROUND`` (-1) or ``NO_HIT`` (-2).
        cos_incidence: float32 ``|cos|`` of the angle between the ray and the surface normal
            (for foliage, a leaf's, drawn uniformly in [0, 1]).
        local: float32 ``[2, B, Az]`` the hit point in the primitive's frame at the column's
            time ``(x along its heading, y to its left)`` [m]; 0 where ``prim < 0``.
    """

    t: np.ndarray
    prim: np.ndarray
    cos_incidence: np.ndarray
    local: np.ndarray


def _check_inputs(
    prims: Boxes3D,
    origin: np.ndarray,
    heading: float | np.ndarray,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    column_times: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate and broadcast: ``(origins [Az, 3], headings [Az], beams, azimuths, times [Az])``."""
    if not isinstance(prims, Boxes3D):
        raise ValueError(f"prims must be a Boxes3D, got {type(prims).__name__}")
    beam_angles = np.asarray(beam_angles, dtype=np.float64)
    azimuths = np.asarray(azimuths, dtype=np.float64)
    if beam_angles.ndim != 1 or beam_angles.size == 0:
        raise ValueError(f"beam_angles must be a non-empty [B] array, got {beam_angles.shape}")
    if azimuths.ndim != 1 or azimuths.size == 0:
        raise ValueError(f"azimuths must be a non-empty [Az] array, got {azimuths.shape}")
    n_az = azimuths.shape[0]
    origin = np.asarray(origin, dtype=np.float64)
    if origin.shape == (3,):
        origin = np.broadcast_to(origin, (n_az, 3))
    if origin.shape != (n_az, 3) or not np.isfinite(origin).all():
        raise ValueError(f"origin must be a finite [3] or [Az={n_az}, 3] array, got {origin!r}")
    if (origin[:, 2] <= 0).any():
        raise ValueError(f"origin z must be above the ground (> 0), got {origin[:, 2].min()}")
    heading = np.asarray(heading, dtype=np.float64)
    if heading.ndim == 0:
        heading = np.broadcast_to(heading, (n_az,))
    if heading.shape != (n_az,) or not np.isfinite(heading).all():
        raise ValueError(f"heading must be a finite scalar or [Az={n_az}] array, got {heading!r}")
    times = np.zeros(n_az) if column_times is None else np.asarray(column_times, np.float64)
    if times.shape != (n_az,) or not np.isfinite(times).all():
        raise ValueError(f"column_times must be a finite [Az={n_az}] array, got {times.shape}")
    return (
        np.ascontiguousarray(origin),
        np.ascontiguousarray(heading),
        beam_angles,
        azimuths,
        np.ascontiguousarray(times),
    )


def foliage_words(key: int | np.uint64, prim: int, rays: np.ndarray) -> np.ndarray:
    """The uint64 draw of each ray of ``rays`` (indices ``b * Az + a``) in foliage ``prim``.

    SplitMix64 keyed by ``key ^ (prim * K)``; the numba caster computes the same words per ray.
    """
    # uint64 arrays (not scalars) wrap around silently.
    k = np.array([key], dtype=np.uint64) ^ (np.array([prim], dtype=np.uint64) * _PRIM)
    z = k + (np.asarray(rays, dtype=np.uint64) + np.uint64(1)) * _GOLDEN
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


def _foliage_draws(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(-log(1 - u), v)`` from foliage words: an exponential depth (in units of the mean free
    path) from ``u`` (bits 11-63) and a leaf's incidence cosine ``v`` (bits 0-23), both uniform."""
    u = (words >> _S11).astype(np.float64) / _U53
    v = (words & _LOW24).astype(np.float64) / _U24
    return -np.log1p(-u), v


def cast_rays_reference(
    prims: Boxes3D,
    origin: np.ndarray,
    heading: float | np.ndarray,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    max_range: float,
    *,
    column_times: np.ndarray | None = None,
    foliage_key: int = 0,
    foliage_density: float = 0.8,
    ground: GroundRaster | None = None,
) -> RayHits:
    """Brute-force caster: every ray against the ground and every primitive (plain numpy).

    Args:
        prims: the primitives, world frame at the frame time, with their motion.
        origin: float64 ``[3]`` or ``[Az, 3]`` sensor position per column, world frame [m].
        heading: ego heading [rad] per column (scalar or ``[Az]``; azimuth 0 points along it).
        beam_angles: float64 ``[B]`` elevations [rad].
        azimuths: float64 ``[Az]`` ego-frame azimuths [rad].
        max_range: hits farther than this are dropped [m].
        column_times: float64 ``[Az]`` time of each column from the frame time [s] (None: 0).
        foliage_key: key of the foliage draws (see :func:`foliage_words`).
        foliage_density: extinction coefficient of foliage [1/m].
        ground: the ground's relief (None: the plane ``z = 0``); see the module docstring.

    Returns:
        The nearest hit per ray; ties between primitives go to the lower index, the ground
        loses ties against primitives.
    """
    origins, headings, beam_angles, azimuths, times = _check_inputs(
        prims, origin, heading, beam_angles, azimuths, column_times
    )
    n_b, n_az = beam_angles.shape[0], azimuths.shape[0]
    el = beam_angles[:, None]
    phi = azimuths[None, :] + headings[None, :]
    dirs = np.stack(
        np.broadcast_arrays(np.cos(el) * np.cos(phi), np.cos(el) * np.sin(phi), np.sin(el)),
        axis=-1,
    )  # (B, Az, 3)
    o = np.broadcast_to(origins[None], (n_b, n_az, 3))
    shape = (n_b, n_az)
    rays = np.arange(n_b * n_az).reshape(shape)
    best = np.full(shape, np.inf)
    prim = np.full(shape, NO_HIT, dtype=np.int32)
    cosi = np.zeros(shape, dtype=np.float32)
    local = np.zeros((2,) + shape, dtype=np.float32)

    down = dirs[..., 2] < 0
    if _has_relief(ground):
        assert ground is not None
        t_ground, cos_ground = _ground_reference(
            ground, origins, headings, beam_angles, azimuths, float(max_range)
        )
        # Level and rising rays too: a slope may rise above the sensor.
        down = np.isfinite(t_ground)
        best[down] = t_ground[down]
        cosi[down] = cos_ground[down]
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(down, -o[..., 2] / np.where(down, dirs[..., 2], -1.0), np.inf)
        best[down] = t_ground[down]
        cosi[down] = np.abs(dirs[..., 2][down])
    prim[down] = GROUND
    after = (times >= 0).astype(np.int64)

    for p in range(len(prims)):
        mot = prims.motion[p][after]  # (Az, 3)
        cx = prims.boxes[p, 0] + times * mot[:, 0]
        cy = prims.boxes[p, 1] + times * mot[:, 1]
        th = prims.boxes[p, 4] + times * mot[:, 2]
        length, width = prims.boxes[p, 2], prims.boxes[p, 3]
        z0, h = prims.z[p]
        c, s = np.cos(th)[None], np.sin(th)[None]
        rx, ry = o[..., 0] - cx[None], o[..., 1] - cy[None]
        ob = np.stack([c * rx + s * ry, -s * rx + c * ry, o[..., 2]], axis=-1)
        db = np.stack(
            [
                c * dirs[..., 0] + s * dirs[..., 1],
                -s * dirs[..., 0] + c * dirs[..., 1],
                dirs[..., 2],
            ],
            axis=-1,
        )
        kind = int(prims.kind[p])
        if kind == BOX:
            t_hit, hit, cos_hit = _ref_box(ob, db, length, width, z0, h)
        elif kind == CYLINDER:
            t_hit, hit, cos_hit = _ref_cylinder(ob, db, length, width, z0, h)
        else:
            t_in, t_out, hit = _ref_ellipsoid(ob, db, length, width, z0, h)
            scale, leaf = _foliage_draws(foliage_words(foliage_key, p, rays))
            depth = scale / foliage_density
            hit &= depth < t_out - t_in
            t_hit = t_in + depth
            cos_hit = leaf
        better = hit & (t_hit <= best) & ((t_hit < best) | (prim == GROUND))
        best = np.where(better, t_hit, best)
        prim = np.where(better, p, prim).astype(np.int32)
        cosi = np.where(better, cos_hit, cosi).astype(np.float32)
        for k in range(2):
            at = ob[..., k] + np.where(better, t_hit, 0.0) * db[..., k]
            local[k] = np.where(better, at, local[k])

    far = best > max_range
    best[far] = np.inf
    prim[far] = NO_HIT
    cosi[far] = 0.0
    local[:, prim < 0] = 0.0
    return RayHits(best, prim, cosi, local)


def _has_relief(ground: GroundRaster | None) -> bool:
    return ground is not None and ground.h_max > 0


def _ground_tables(
    headings: np.ndarray, beam_angles: np.ndarray, azimuths: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(cos [Az], sin [Az], tan [B])`` of the columns' world azimuths and the beams'
    elevations: the tables both casters march the ground with."""
    phi = azimuths + headings
    return np.cos(phi), np.sin(phi), np.tan(beam_angles)


def _ground_reference(
    ground: GroundRaster,
    origins: np.ndarray,
    headings: np.ndarray,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    max_range: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``(t [B, Az], |cos incidence| [B, Az])`` of the ground hits (module docstring), plain
    numpy: every downward ray sampled on its own from its first to its last possible sample.
    ``t`` is ``inf`` for rays that point up or whose hit lies beyond ``max_range``."""
    cphi, sphi, tan_el = _ground_tables(headings, beam_angles, azimuths)
    n_b, n_az = tan_el.shape[0], cphi.shape[0]
    t = np.full((n_b, n_az), np.inf)
    cosi = np.zeros((n_b, n_az))
    cell = ground.cell
    h_min, h_max = ground.h_min, ground.h_max
    oz = origins[:, 2]
    for b in range(n_b):
        down = -tan_el[b]
        if down > 0:
            s_lo = np.maximum((oz - h_max) / down, 0.0)
            s_hi = (oz - h_min) / down
        else:
            # A level or rising ray meets only ground above the sensor (a slope ahead).
            s_lo = np.where(oz <= h_max, 0.0, np.inf)
            s_hi = np.full(n_az, np.inf)
        # Samples beyond the range cannot give a hit within it (t >= s): stop there.
        k_cap = int(max_range / cell) + 2
        k0 = np.ceil(np.minimum(s_lo, 1e9) / cell).astype(np.int64)
        k1 = np.minimum(np.ceil(np.minimum(s_hi, 1e9) / cell), k_cap).astype(np.int64)
        rows = np.flatnonzero(k0 <= k1)  # columns whose ray may meet the ground in range
        if rows.size == 0:
            continue
        n = int((k1[rows] - k0[rows]).max()) + 1
        kk = k0[rows, None] + np.arange(n)[None, :]  # (rows, n)
        s = kk * cell
        x = origins[rows, 0, None] + s * cphi[rows, None]
        y = origins[rows, 1, None] + s * sphi[rows, None]
        h = ground.lookup(x, y)
        z = oz[rows, None] - s * down
        hit = (z <= h) & (kk <= k1[rows, None])
        found = hit.any(axis=1)
        first = np.argmax(hit, axis=1)
        r = np.arange(rows.size)
        h_k = h[r, first]
        s_prev = np.maximum((kk[r, first] - 1) * cell, s_lo[rows])
        # A rising ray enters a hit cell through its side.
        s_top = (oz[rows] - h_k) / down if down > 0 else np.full(rows.size, -np.inf)
        s_hit = np.maximum(s_top, s_prev)
        # Through a side (then s_prev is the previous sample): a face for a curb's step.
        h_prev = ground.lookup(
            origins[rows, 0] + s_prev * cphi[rows], origins[rows, 1] + s_prev * sphi[rows]
        )
        top = (s_top >= s_prev) | (h_k - h_prev < FACE_STEP)
        t_b = s_hit / math.cos(beam_angles[b])
        t[b, rows] = np.where(found & (t_b <= max_range), t_b, np.inf)
        cosi[b, rows] = np.where(top, abs(math.sin(beam_angles[b])), math.cos(beam_angles[b]))
    return t, cosi


def _ref_box(
    ob: np.ndarray, db: np.ndarray, length: float, width: float, z0: float, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slab test in the box frame: ``(t, hit, |cos|)`` per ray (``t`` clamped at 0)."""
    shape = ob.shape[:2]
    lo = (-length / 2, -width / 2, z0)
    hi = (length / 2, width / 2, z0 + h)
    t_near = np.full(shape, -np.inf)
    t_far = np.full(shape, np.inf)
    axis_near = np.zeros(shape, dtype=np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            d = db[..., k]
            flat = np.abs(d) < 1e-15
            safe = np.where(flat, 1.0, d)
            t1 = (lo[k] - ob[..., k]) / safe
            t2 = (hi[k] - ob[..., k]) / safe
            tmin = np.minimum(t1, t2)
            tmax = np.maximum(t1, t2)
            inside = (ob[..., k] >= lo[k]) & (ob[..., k] <= hi[k])
            tmin = np.where(flat, np.where(inside, -np.inf, np.inf), tmin)
            tmax = np.where(flat, np.where(inside, np.inf, -np.inf), tmax)
            axis_near = np.where(tmin > t_near, k, axis_near)
            t_near = np.maximum(t_near, tmin)
            t_far = np.minimum(t_far, tmax)
    hit = (t_near <= t_far) & (t_far >= 0)
    d_axis = np.take_along_axis(db, axis_near[..., None], axis=-1)[..., 0]
    return np.maximum(t_near, 0.0), hit, np.abs(d_axis)


def _ref_cylinder(
    ob: np.ndarray, db: np.ndarray, length: float, width: float, z0: float, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertical elliptic cylinder (semi-axes ``l/2``, ``w/2``) between ``z0`` and ``z0 + h``."""
    a, b = length / 2, width / 2
    x, y = ob[..., 0] / a, ob[..., 1] / b
    dx, dy = db[..., 0] / a, db[..., 1] / b
    qa = dx * dx + dy * dy
    qb = x * dx + y * dy
    qc = x * x + y * y - 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = qb * qb - qa * qc
        root = np.sqrt(np.maximum(disc, 0.0))
        flat = qa < 1e-30
        s0 = np.where(flat, np.where(qc <= 0, -np.inf, np.inf), (-qb - root) / qa)
        s1 = np.where(flat, np.where(qc <= 0, np.inf, -np.inf), (-qb + root) / qa)
        ok = flat | (disc >= 0)
        dz = db[..., 2]
        zflat = np.abs(dz) < 1e-15
        safe = np.where(zflat, 1.0, dz)
        u = (z0 - ob[..., 2]) / safe
        v = (z0 + h - ob[..., 2]) / safe
        inside_z = (ob[..., 2] >= z0) & (ob[..., 2] <= z0 + h)
        z_lo = np.where(zflat, np.where(inside_z, -np.inf, np.inf), np.minimum(u, v))
        z_hi = np.where(zflat, np.where(inside_z, np.inf, -np.inf), np.maximum(u, v))
    side = s0 >= z_lo
    t_near = np.where(side, s0, z_lo)
    t_far = np.minimum(s1, z_hi)
    hit = ok & (t_near <= t_far) & (t_far >= 0)
    px = x + np.where(np.isfinite(s0), s0, 0.0) * dx
    py = y + np.where(np.isfinite(s0), s0, 0.0) * dy
    nx, ny = px / a, py / b
    norm = np.sqrt(nx * nx + ny * ny)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_side = np.abs(nx * db[..., 0] + ny * db[..., 1]) / np.where(norm > 0, norm, 1.0)
    return np.maximum(t_near, 0.0), hit, np.where(side, cos_side, np.abs(dz))


def _ref_ellipsoid(
    ob: np.ndarray, db: np.ndarray, length: float, width: float, z0: float, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Entry and exit ranges ``(t_in >= 0, t_out, hit)`` of the ellipsoid inscribed in the box."""
    a, b, c = length / 2, width / 2, h / 2
    x, y, z = ob[..., 0] / a, ob[..., 1] / b, (ob[..., 2] - z0 - c) / c
    dx, dy, dz = db[..., 0] / a, db[..., 1] / b, db[..., 2] / c
    qa = dx * dx + dy * dy + dz * dz
    qb = x * dx + y * dy + z * dz
    qc = x * x + y * y + z * z - 1.0
    disc = qb * qb - qa * qc
    root = np.sqrt(np.maximum(disc, 0.0))
    t0 = (-qb - root) / qa
    t1 = (-qb + root) / qa
    hit = (disc > 0) & (t1 > 0)
    return np.maximum(t0, 0.0), t1, hit


@numba.njit(cache=True, inline="always")
def _azimuth_at(az0: float, az_step: float, a: int) -> float:
    """Azimuth of column ``a`` of an evenly spaced table starting at ``az0``."""
    return az0 + a * az_step


@numba.njit(cache=True)
def _windows(
    boxes: np.ndarray,
    zs: np.ndarray,
    motion: np.ndarray,
    origins: np.ndarray,
    headings: np.ndarray,
    times: np.ndarray,
    ref: int,
    grow_sensor: float,
    turn_sensor: float,
    sensor_speed: float,
    sensor_turn_rate: float,
    d_tau: float,
    linear: bool,
    beam_angles: np.ndarray,
    az0: float,
    az_step: float,
    n_az: int,
    max_range: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per primitive: cos/sin of its heading, azimuth window (first column, count), beam window.

    Two windows, the tighter one used where it is valid:

    - the sweep-wide window: the footprint at the frame time seen from the sensor's pose at
      column ``ref``, grown by the primitive's motion over the whole sweep plus the sensor's
      (``grow_sensor`` [m], ``turn_sensor`` [rad]);
    - the column window (column times linear in the index, ``d_tau`` s apart): the footprint
      posed at the time ``tau0`` of the column ``c0`` that points at it, seen from the sensor at
      ``c0``. Its angular extent moves at most ``w_max`` (relative speed over its least
      distance, plus the sensor's turn rate) while the beam sweeps ``az_step / d_tau``, so the
      columns that can see it are those whose offset ``k`` from ``c0`` satisfies
      ``off_min - kappa |k| step <= k step <= off_max + kappa |k| step``,
      ``kappa = w_max d_tau / step``. It needs ``kappa < 1/2`` and no wrap around the azimuth
      seam (where the time jumps by a period).

    Culling is conservative (a spare column each side, a small angular margin on the beams): the
    exact tests decide every hit, so a wider window only costs time.
    """
    n_p = boxes.shape[0]
    n_b = beam_angles.shape[0]
    cs = np.empty((n_p, 2))
    a_lo = np.zeros(n_p, dtype=np.int64)
    a_cnt = np.zeros(n_p, dtype=np.int64)
    b_lo = np.zeros(n_p, dtype=np.int64)
    b_hi = np.full(n_p, -1, dtype=np.int64)
    active = np.zeros(n_p, dtype=np.bool_)
    sz = origins[ref, 2]
    margin = 1e-9
    turn_cols = turn_sensor / az_step
    tau_min = min(times.min(), 0.0)
    tau_max = max(times.max(), 0.0)
    span = tau_max - tau_min
    for p in range(n_p):
        cx = boxes[p, 0]
        cy = boxes[p, 1]
        hl = 0.5 * boxes[p, 2]
        hw = 0.5 * boxes[p, 3]
        c = math.cos(boxes[p, 4])
        s = math.sin(boxes[p, 4])
        cs[p, 0] = c
        cs[p, 1] = s
        if not (hl > 0 and hw > 0 and zs[p, 1] > 0):
            continue
        half_diag = math.sqrt(hl * hl + hw * hw)
        v0 = math.hypot(motion[p, 0, 0], motion[p, 0, 1]) + abs(motion[p, 0, 2]) * half_diag
        v1 = math.hypot(motion[p, 1, 0], motion[p, 1, 1]) + abs(motion[p, 1, 2]) * half_diag
        grow = max(-tau_min * v0, tau_max * v1) + grow_sensor
        z0 = zs[p, 0]
        z1 = zs[p, 0] + zs[p, 1]
        ox_s = origins[ref, 0]
        oy_s = origins[ref, 1]
        rx = ox_s - cx
        ry = oy_s - cy
        ox = c * rx + s * ry
        oy = -s * rx + c * ry
        ex = max(abs(ox) - hl - grow, 0.0)
        ey = max(abs(oy) - hw - grow, 0.0)
        d_min = math.sqrt(ex * ex + ey * ey)
        d_max = math.sqrt((abs(ox) + hl + grow) ** 2 + (abs(oy) + hw + grow) ** 2)
        if d_min > max_range:
            continue
        heading = headings[ref]
        ang_c = math.atan2(cy - oy_s, cx - ox_s) - heading
        tight = False
        lo_col = 0
        hi_col = n_az - 1
        if linear and d_min > 1e-6:
            c0 = int(round((ang_c - az0) / az_step)) % n_az
            tau0 = times[c0]
            seg = 0 if tau0 < 0 else 1
            px0 = cx + tau0 * motion[p, seg, 0]
            py0 = cy + tau0 * motion[p, seg, 1]
            th0 = boxes[p, 4] + tau0 * motion[p, seg, 2]
            c_0 = math.cos(th0)
            s_0 = math.sin(th0)
            sx = origins[c0, 0]
            sy = origins[c0, 1]
            lx = c_0 * (sx - px0) + s_0 * (sy - py0)
            ly = -s_0 * (sx - px0) + c_0 * (sy - py0)
            gx = max(abs(lx) - hl, 0.0)
            gy = max(abs(ly) - hw, 0.0)
            speed = max(v0, v1) + sensor_speed
            d_lb = math.sqrt(gx * gx + gy * gy) - speed * span
            if d_lb > 0.5:
                w_max = speed / d_lb + sensor_turn_rate
                kappa = w_max * d_tau / az_step
                if kappa < 0.5:
                    beam0 = _azimuth_at(az0, az_step, c0) + headings[c0]
                    off_min = np.inf
                    off_max = -np.inf
                    for k in range(4):
                        qx = hl if (k == 0 or k == 3) else -hl
                        qy = hw if (k == 0 or k == 1) else -hw
                        wx = px0 + c_0 * qx - s_0 * qy
                        wy = py0 + s_0 * qx + c_0 * qy
                        off = math.atan2(wy - sy, wx - sx) - beam0
                        off = (off + math.pi) % (2 * math.pi) - math.pi
                        off_min = min(off_min, off)
                        off_max = max(off_max, off)
                    k_hi = off_max / ((1.0 - kappa if off_max >= 0 else 1.0 + kappa) * az_step)
                    k_lo = off_min / ((1.0 - kappa if off_min <= 0 else 1.0 + kappa) * az_step)
                    lo_col = c0 + math.floor(k_lo) - 1
                    hi_col = c0 + math.ceil(k_hi) + 1
                    if d_tau == 0.0 or (lo_col >= 0 and hi_col <= n_az - 1):
                        tight = True
                        # Over the window's columns the footprint and the sensor move at most
                        # ``speed * dt_max``: the elevation window covers that.
                        dt_max = max(c0 - lo_col, hi_col - c0) * d_tau
                        g = speed * dt_max
                        d_lo = math.sqrt(gx * gx + gy * gy) - g
                        d_min = max(d_lo, 0.0)
                        d_max = math.sqrt((abs(lx) + hl + g) ** 2 + (abs(ly) + hw + g) ** 2)
        # Elevation window of the height span over the horizontal distance span.
        el_max = math.atan2(z1 - sz, d_min if z1 >= sz else d_max)
        el_min = math.atan2(z0 - sz, d_max if z0 >= sz else d_min)
        lo = n_b
        hi = -1
        for b in range(n_b):
            e = beam_angles[b]
            if e <= el_max + margin and e >= el_min - margin:
                if b < lo:
                    lo = b
                hi = b
        if hi < 0:
            continue
        b_lo[p] = lo
        b_hi[p] = hi
        active[p] = True
        if tight:
            count = hi_col - lo_col + 1
            if count >= n_az:
                a_lo[p] = 0
                a_cnt[p] = n_az
            else:
                a_lo[p] = lo_col % n_az
                a_cnt[p] = count
            continue
        if d_min <= 1e-6:
            a_lo[p] = 0
            a_cnt[p] = n_az
            continue
        # Sweep-wide window: the grown corners' angles around the centre's angle (the grown
        # footprint does not contain the sensor, so it subtends less than pi).
        gl = hl + grow
        gw = hw + grow
        off_min = 0.0
        off_max = 0.0
        for k in range(4):
            qx = gl if (k == 0 or k == 3) else -gl
            qy = gw if (k == 0 or k == 1) else -gw
            wx = cx + c * qx - s * qy
            wy = cy + s * qx + c * qy
            ang = math.atan2(wy - oy_s, wx - ox_s) - heading
            off = ang - ang_c
            off = (off + math.pi) % (2 * math.pi) - math.pi
            off_min = min(off_min, off)
            off_max = max(off_max, off)
        col_c = (ang_c - az0) / az_step
        lo_col = math.floor(col_c + off_min / az_step - turn_cols) - 1
        hi_col = math.ceil(col_c + off_max / az_step + turn_cols) + 1
        count = hi_col - lo_col + 1
        if count >= n_az:
            a_lo[p] = 0
            a_cnt[p] = n_az
        else:
            a_lo[p] = lo_col % n_az
            a_cnt[p] = count
    return cs, a_lo, a_cnt, b_lo, b_hi, active


@numba.njit(cache=True)
def _bin_lists(
    a_lo: np.ndarray, a_cnt: np.ndarray, active: np.ndarray, n_az: int, bin_cols: int
) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists: for each bin of ``bin_cols`` azimuth columns, the boxes whose window meets it."""
    n_bins = (n_az + bin_cols - 1) // bin_cols
    counts = np.zeros(n_bins + 1, dtype=np.int64)
    n_p = a_lo.shape[0]
    for p in range(n_p):
        if not active[p]:
            continue
        last = -1
        for k in range(a_cnt[p]):
            bi = ((a_lo[p] + k) % n_az) // bin_cols
            if bi != last:
                counts[bi + 1] += 1
                last = bi
    # A window that wraps around may list its first bin twice; duplicates are harmless
    # (the same box gives the same t, and ties keep the first) but keep counts consistent.
    ptr = np.cumsum(counts)
    fill = ptr[:-1].copy()
    idx = np.empty(ptr[-1], dtype=np.int64)
    for p in range(n_p):
        if not active[p]:
            continue
        last = -1
        for k in range(a_cnt[p]):
            bi = ((a_lo[p] + k) % n_az) // bin_cols
            if bi != last:
                idx[fill[bi]] = p
                fill[bi] += 1
                last = bi
    return ptr, idx


@numba.njit(cache=True, inline="always")
def _foliage_word(key: np.uint64, p: int, ray: int) -> np.uint64:
    k = key ^ (np.uint64(p) * _PRIM)
    z = k + np.uint64(ray + 1) * _GOLDEN
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    return z ^ (z >> _S31)


@numba.njit(cache=True)
def _ground_bin(
    a_start: int,
    a_end: int,
    origins: np.ndarray,
    sin_el: np.ndarray,
    cos_el: np.ndarray,
    inv_cos: np.ndarray,
    max_range: float,
    heights: np.ndarray,
    tile_max: np.ndarray,
    g_par: np.ndarray,
    g_cphi: np.ndarray,
    g_sphi: np.ndarray,
    g_tan: np.ndarray,
    out_t: np.ndarray,
    out_prim: np.ndarray,
    out_cos: np.ndarray,
) -> None:
    """Ground hits of columns ``a_start .. a_end - 1`` over the relief (module docstring).

    Beams are marched from the steepest up: a shallower beam's ray lies above a steeper one's,
    so its first hit is no nearer and its march starts at the steeper beam's hit sample.
    Where a sample's ray height is above its tile's ``tile_max`` (the highest ground within a
    tile's width of it), the following samples whose ray height stays above it, up to
    ``_SKIP``, are skipped, which changes no hit: the same samples as the reference decide.
    """
    n_b = sin_el.shape[0]
    n_y, n_x = heights.shape
    t_y, t_x = tile_max.shape
    inv_tile = 1.0 / (g_par[2] * TILE)
    gx0 = g_par[0]
    gy0 = g_par[1]
    cell = g_par[2]
    h_max = g_par[5]
    for a in range(a_start, a_end):
        ox = origins[a, 0]
        oy = origins[a, 1]
        oz = origins[a, 2]
        cphi = g_cphi[a]
        sphi = g_sphi[a]
        k_prev = 0
        for b in range(n_b - 1, -1, -1):
            down = -g_tan[b]
            if not (down > 0 or oz <= h_max):
                # A level or rising ray above the highest ground.
                out_t[b, a] = np.inf
                out_prim[b, a] = -2
                out_cos[b, a] = 0.0
                continue
            s_lo = max((oz - h_max) / down, 0.0) if down > 0 else 0.0
            k = max(int(math.ceil(s_lo / cell)), k_prev)
            t = np.inf
            top = True
            while True:
                s_prev = max((k - 1) * cell, s_lo)
                if s_prev > max_range:
                    break
                sk = k * cell
                # Skip the samples, up to _SKIP of them, where the ray stays above the highest
                # ground within a tile of this sample (they lie within a tile of it): exact.
                ti = math.floor((ox + sk * cphi - gx0) * inv_tile)
                tj = math.floor((oy + sk * sphi - gy0) * inv_tile)
                if ti >= 0 and ti < t_x and tj >= 0 and tj < t_y:
                    z_tile = STEP * np.float64(tile_max[tj, ti])
                    if oz - sk * down > z_tile:
                        if down > 0:
                            # Descending: up to the last sample above z_tile (the samples'
                            # heights, computed as below, never rise with k).
                            j = k + _SKIP - 1
                            if oz - (j * cell) * down <= z_tile:
                                j = min(int((oz - z_tile) / (down * cell)), j)
                                while j > k and oz - (j * cell) * down <= z_tile:
                                    j -= 1
                            k = j + 1
                        else:
                            k += _SKIP  # a level or rising ray only climbs above z_tile
                        continue
                # Outside the raster: the nearest edge cell (GroundRaster.lookup).
                fi = min(max(math.floor((ox + sk * cphi - gx0) / cell), 0), n_x - 1)
                fj = min(max(math.floor((oy + sk * sphi - gy0) / cell), 0), n_y - 1)
                h = STEP * np.float64(heights[int(fj), int(fi)])
                if oz - sk * down <= h:
                    s_top = (oz - h) / down if down > 0 else -np.inf
                    s_hit = max(s_top, s_prev)
                    if s_top < s_prev:
                        # Entered through a side: a face if the step from the previous
                        # sample's cell is a curb's, not a camber, verge or slope stair.
                        fi = min(max(math.floor((ox + s_prev * cphi - gx0) / cell), 0), n_x - 1)
                        fj = min(max(math.floor((oy + s_prev * sphi - gy0) / cell), 0), n_y - 1)
                        h_prev = STEP * np.float64(heights[int(fj), int(fi)])
                        top = bool(h - h_prev < FACE_STEP)
                    t = s_hit * inv_cos[b]
                    break
                k += 1
            k_prev = k
            out_t[b, a] = t
            out_prim[b, a] = -1
            out_cos[b, a] = -sin_el[b] if top else cos_el[b]


@numba.njit(cache=True)
def _cast_bin(
    bi: int,
    boxes: np.ndarray,
    zs: np.ndarray,
    kinds: np.ndarray,
    motion: np.ndarray,
    moving: np.ndarray,
    cs: np.ndarray,
    origins: np.ndarray,
    headings: np.ndarray,
    times: np.ndarray,
    azimuths: np.ndarray,
    sin_el: np.ndarray,
    cos_el: np.ndarray,
    tan_el: np.ndarray,
    inv_cos: np.ndarray,
    max_range: float,
    a_lo: np.ndarray,
    a_cnt: np.ndarray,
    b_lo: np.ndarray,
    b_hi: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    bin_cols: int,
    foliage_key: np.uint64,
    inv_density: float,
    relief: bool,
    heights: np.ndarray,
    tile_max: np.ndarray,
    g_par: np.ndarray,
    g_cphi: np.ndarray,
    g_sphi: np.ndarray,
    g_tan: np.ndarray,
    out_t: np.ndarray,
    out_prim: np.ndarray,
    out_cos: np.ndarray,
    out_local: np.ndarray,
) -> None:
    """Cast the rays of azimuth bin ``bi``: ground first, then the bin's primitives, nearest wins.

    Per column the primitive is posed at the column's time and the ray is expressed in its frame;
    ``s`` is the horizontal distance along the ray (``t = s / cos(el)``). ``relief``: march the
    ground's height field (``heights``, ``g_par = (x0, y0, cell, default code, h_min, h_max)``,
    the tables ``g_cphi``, ``g_sphi``, ``g_tan``); else the plane ``z = 0``.
    """
    n_b = sin_el.shape[0]
    n_az = azimuths.shape[0]
    a_start = bi * bin_cols
    a_end = min(a_start + bin_cols, n_az)
    if relief:
        _ground_bin(
            a_start, a_end, origins, sin_el, cos_el, inv_cos, max_range, heights, tile_max,
            g_par, g_cphi, g_sphi, g_tan, out_t, out_prim, out_cos,
        )  # fmt: skip
    # Outputs are [B, Az]: a bin's columns share cache lines, row by row.
    for b in range(n_b):
        if relief:
            pass
        elif sin_el[b] < 0:
            inv = -1.0 / sin_el[b]
            for a in range(a_start, a_end):
                out_t[b, a] = origins[a, 2] * inv
                out_prim[b, a] = -1
                out_cos[b, a] = -sin_el[b]
        else:
            for a in range(a_start, a_end):
                out_t[b, a] = np.inf
                out_prim[b, a] = -2
                out_cos[b, a] = 0.0
        for a in range(a_start, a_end):
            out_local[0, b, a] = 0.0
            out_local[1, b, a] = 0.0
    for a in range(a_start, a_end):
        phi = azimuths[a] + headings[a]
        cphi = math.cos(phi)
        sphi = math.sin(phi)
        orx = origins[a, 0]
        ory = origins[a, 1]
        sz = origins[a, 2]
        tau = times[a]
        seg = 0 if tau < 0 else 1
        for k in range(ptr[bi], ptr[bi + 1]):
            p = idx[k]
            rel = (a - a_lo[p]) % n_az
            if rel >= a_cnt[p]:
                continue
            cx = boxes[p, 0]
            cy = boxes[p, 1]
            c = cs[p, 0]
            s = cs[p, 1]
            if moving[p]:
                cx += tau * motion[p, seg, 0]
                cy += tau * motion[p, seg, 1]
                w = motion[p, seg, 2]
                if w != 0.0:
                    th = boxes[p, 4] + tau * w
                    c = math.cos(th)
                    s = math.sin(th)
            rx = orx - cx
            ry = ory - cy
            ox = c * rx + s * ry
            oy = -s * rx + c * ry
            hl = 0.5 * boxes[p, 2]
            hw = 0.5 * boxes[p, 3]
            # Horizontal direction in the primitive's frame (unit).
            dx = c * cphi + s * sphi
            dy = -s * cphi + c * sphi
            z0 = zs[p, 0]
            z1 = zs[p, 0] + zs[p, 1]
            kind = kinds[p]
            if kind == 2:
                # Foliage: the inscribed ellipsoid, s-parametrised; horizontal terms per column.
                hh = 0.5 * zs[p, 1]
                ex = ox / hl
                ey = oy / hw
                ez = (sz - z0 - hh) / hh
                ddx = dx / hl
                ddy = dy / hw
                qa_h = ddx * ddx + ddy * ddy
                qb_h = ex * ddx + ey * ddy
                qc = ex * ex + ey * ey + ez * ez - 1.0
                for b in range(b_lo[p], b_hi[p] + 1):
                    ddz = tan_el[b] / hh
                    qa = qa_h + ddz * ddz
                    qb = qb_h + ez * ddz
                    disc = qb * qb - qa * qc
                    if disc <= 0:
                        continue
                    root = math.sqrt(disc)
                    s1 = (-qb + root) / qa
                    if s1 <= 0:
                        continue
                    s0 = max((-qb - root) / qa, 0.0)
                    t_in = s0 * inv_cos[b]
                    if t_in > out_t[b, a]:
                        continue
                    word = _foliage_word(foliage_key, p, b * n_az + a)
                    u = np.float64(word >> _S11) / _U53
                    depth = -math.log1p(-u) * inv_density
                    if depth >= (s1 - s0) * inv_cos[b]:
                        continue
                    t = t_in + depth
                    cur = out_t[b, a]
                    if t < cur or (t == cur and out_prim[b, a] == -1):
                        out_t[b, a] = t
                        out_prim[b, a] = p
                        out_cos[b, a] = np.float64(word & _LOW24) / _U24
                        sh = t * cos_el[b]
                        out_local[0, b, a] = ox + sh * dx
                        out_local[1, b, a] = oy + sh * dy
                continue
            if kind == 1:
                # Vertical elliptic cylinder: horizontal entry/exit from a quadratic in s.
                ex = ox / hl
                ey = oy / hw
                ddx = dx / hl
                ddy = dy / hw
                qa = ddx * ddx + ddy * ddy
                qb = ex * ddx + ey * ddy
                qc = ex * ex + ey * ey - 1.0
                disc = qb * qb - qa * qc
                if disc < 0:
                    continue
                root = math.sqrt(disc)
                s_near = (-qb - root) / qa
                s_far = (-qb + root) / qa
                nx = (ex + s_near * ddx) / hl
                ny = (ey + s_near * ddy) / hw
                norm = math.sqrt(nx * nx + ny * ny)
                cos_h = abs(nx * dx + ny * dy) / norm if norm > 0 else 1.0
            else:
                # Box: slab test on x and y.
                if abs(dx) < 1e-15:
                    if abs(ox) > hl:
                        continue
                    sx0 = -np.inf
                    sx1 = np.inf
                else:
                    u = (-hl - ox) / dx
                    v = (hl - ox) / dx
                    sx0 = min(u, v)
                    sx1 = max(u, v)
                if abs(dy) < 1e-15:
                    if abs(oy) > hw:
                        continue
                    sy0 = -np.inf
                    sy1 = np.inf
                else:
                    u = (-hw - oy) / dy
                    v = (hw - oy) / dy
                    sy0 = min(u, v)
                    sy1 = max(u, v)
                if sx0 >= sy0:
                    s_near = sx0
                    cos_h = abs(dx)
                else:
                    s_near = sy0
                    cos_h = abs(dy)
                s_far = min(sx1, sy1)
            if s_near > s_far or s_far < 0:
                continue
            for b in range(b_lo[p], b_hi[p] + 1):
                tb = tan_el[b]
                if abs(sin_el[b]) < 1e-15:
                    if sz < z0 or sz > z1:
                        continue
                    zlo = -np.inf
                    zhi = np.inf
                else:
                    u = (z0 - sz) / tb
                    v = (z1 - sz) / tb
                    zlo = min(u, v)
                    zhi = max(u, v)
                if zlo > s_near:
                    enter = zlo
                    cos_i = abs(sin_el[b])
                else:
                    enter = s_near
                    cos_i = cos_h * cos_el[b]
                if enter > min(s_far, zhi):
                    continue
                if enter < 0:
                    enter = 0.0
                t = enter * inv_cos[b]
                cur = out_t[b, a]
                if t < cur or (t == cur and out_prim[b, a] == -1):
                    out_t[b, a] = t
                    out_prim[b, a] = p
                    out_cos[b, a] = cos_i
                    out_local[0, b, a] = ox + enter * dx
                    out_local[1, b, a] = oy + enter * dy
    for b in range(n_b):
        for a in range(a_start, a_end):
            if out_t[b, a] > max_range:
                out_t[b, a] = np.inf
                out_prim[b, a] = -2
                out_cos[b, a] = 0.0
                out_local[0, b, a] = 0.0
                out_local[1, b, a] = 0.0


@numba.njit(cache=True)
def _cast_serial(
    boxes, zs, kinds, motion, moving, cs, origins, headings, times, azimuths, beam_angles,
    max_range, a_lo, a_cnt, b_lo, b_hi, ptr, idx, bin_cols, foliage_key, inv_density, relief,
    heights, tile_max, g_par, g_cphi, g_sphi, g_tan, out_t, out_prim, out_cos, out_local,
):  # fmt: skip
    sin_el = np.sin(beam_angles)
    cos_el = np.cos(beam_angles)
    tan_el = sin_el / cos_el
    inv_cos = 1.0 / cos_el
    for bi in range(ptr.shape[0] - 1):
        _cast_bin(
            bi, boxes, zs, kinds, motion, moving, cs, origins, headings, times, azimuths,
            sin_el, cos_el, tan_el, inv_cos, max_range, a_lo, a_cnt, b_lo, b_hi, ptr, idx,
            bin_cols, foliage_key, inv_density, relief, heights, tile_max, g_par, g_cphi, g_sphi,
            g_tan, out_t, out_prim, out_cos, out_local,
        )  # fmt: skip


# Bins are independent (each writes only its own columns): safe to run in parallel.
@numba.njit(cache=True, parallel=True)
def _cast_parallel(
    boxes, zs, kinds, motion, moving, cs, origins, headings, times, azimuths, beam_angles,
    max_range, a_lo, a_cnt, b_lo, b_hi, ptr, idx, bin_cols, foliage_key, inv_density, relief,
    heights, tile_max, g_par, g_cphi, g_sphi, g_tan, out_t, out_prim, out_cos, out_local,
):  # fmt: skip
    sin_el = np.sin(beam_angles)
    cos_el = np.cos(beam_angles)
    tan_el = sin_el / cos_el
    inv_cos = 1.0 / cos_el
    for bi in numba.prange(ptr.shape[0] - 1):
        _cast_bin(
            bi, boxes, zs, kinds, motion, moving, cs, origins, headings, times, azimuths,
            sin_el, cos_el, tan_el, inv_cos, max_range, a_lo, a_cnt, b_lo, b_hi, ptr, idx,
            bin_cols, foliage_key, inv_density, relief, heights, tile_max, g_par, g_cphi, g_sphi,
            g_tan, out_t, out_prim, out_cos, out_local,
        )  # fmt: skip


def cast_rays(
    prims: Boxes3D,
    origin: np.ndarray,
    heading: float | np.ndarray,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    max_range: float,
    *,
    column_times: np.ndarray | None = None,
    foliage_key: int = 0,
    foliage_density: float = 0.8,
    parallel: bool = False,
    ground: GroundRaster | None = None,
) -> RayHits:
    """Fast caster (numba, azimuth and elevation culling); same contract as the reference.

    Args:
        prims: the primitives, world frame at the frame time, with their motion.
        origin: float64 ``[3]`` or ``[Az, 3]`` sensor position per column, world frame [m].
        heading: ego heading [rad] per column (scalar or ``[Az]``).
        beam_angles: float64 ``[B]`` elevations [rad].
        azimuths: float64 ``[Az]`` ego-frame azimuths [rad], evenly spaced and increasing
            (``LidarConfig.azimuths()``); the culling windows rely on the even spacing.
        max_range: hits farther than this are dropped [m].
        column_times: float64 ``[Az]`` time of each column from the frame time [s] (None: 0).
        foliage_key: key of the foliage draws (see :func:`foliage_words`).
        foliage_density: extinction coefficient of foliage [1/m].
        parallel: run the azimuth bins on numba's threads. Off by default: a sweep takes about
            a millisecond on one core, and dataset generation already runs one process per
            core, where extra threads only oversubscribe (a parallel region waits for its
            slowest, possibly descheduled, thread).
        ground: the ground's relief (None: the plane ``z = 0``), as the reference's.

    Returns:
        The nearest hit per ray, ``[B, Az]`` arrays.
    """
    origins, headings, beam_angles, azimuths, times = _check_inputs(
        prims, origin, heading, beam_angles, azimuths, column_times
    )
    if not foliage_density > 0:
        raise ValueError(f"foliage_density must be positive, got {foliage_density}")
    n_az = azimuths.shape[0]
    n_b = beam_angles.shape[0]
    az_step = 2 * math.pi / n_az
    if n_az > 1 and not np.allclose(np.diff(azimuths), az_step, rtol=0, atol=1e-9):
        raise ValueError("azimuths must be evenly spaced over 2*pi, increasing (n_azimuth steps)")
    boxes = np.ascontiguousarray(prims.boxes, dtype=np.float64)
    zs = np.ascontiguousarray(prims.z, dtype=np.float64)
    motion = np.ascontiguousarray(prims.motion, dtype=np.float64)
    # Reference pose: the column nearest the frame time; the others deviate by at most this.
    ref = int(np.argmin(np.abs(times)))
    grow_sensor = float(np.hypot(*(origins[:, :2] - origins[ref, :2]).T).max())
    turn = (headings - headings[ref] + np.pi) % (2 * np.pi) - np.pi
    # Column windows need column times linear in the index (the rolling shutter's, or all 0).
    d_tau = float((times[-1] - times[0]) / (n_az - 1)) if n_az > 1 else 0.0
    linear = n_az > 1 and bool(np.allclose(np.diff(times), d_tau, rtol=0, atol=1e-12))
    if linear and d_tau == 0.0 and (grow_sensor > 0 or np.abs(turn).max() > 0):
        linear = False  # a moving sensor with every column at one time: sweep-wide windows
    sensor_speed = turn_rate = 0.0
    if linear and d_tau > 0:
        step = np.hypot(*np.diff(origins[:, :2], axis=0).T)
        sensor_speed = float(step.max() / d_tau) * (1 + 1e-9) + 1e-9
        d_head = (np.diff(headings) + np.pi) % (2 * np.pi) - np.pi
        turn_rate = float(np.abs(d_head).max() / d_tau) * (1 + 1e-9) + 1e-9
    cs, a_lo, a_cnt, b_lo, b_hi, active = _windows(
        boxes,
        zs,
        motion,
        origins,
        headings,
        times,
        ref,
        grow_sensor + 1e-9,
        float(np.abs(turn).max()),
        sensor_speed,
        turn_rate,
        d_tau,
        linear,
        beam_angles,
        float(azimuths[0]),
        az_step,
        n_az,
        float(max_range),
    )
    ptr, idx = _bin_lists(a_lo, a_cnt, active, n_az, _BIN_COLUMNS)
    # Recycled buffers (no page faults); the kernel writes every element.
    out_t = buffers.empty((n_b, n_az), np.float64)
    out_prim = buffers.empty((n_b, n_az), np.int32)
    out_cos = buffers.empty((n_b, n_az), np.float32)
    out_local = buffers.empty((2, n_b, n_az), np.float32)
    relief = _has_relief(ground)
    if relief:
        assert ground is not None
        g_cphi, g_sphi, g_tan = _ground_tables(headings, beam_angles, azimuths)
        heights = np.ascontiguousarray(ground.heights)
        tile_max = np.ascontiguousarray(ground.tile_max)
        g_par = np.array(
            [ground.x0, ground.y0, ground.cell, ground.default, ground.h_min, ground.h_max]
        )
    else:
        g_cphi = g_sphi = np.zeros(1)
        g_tan = np.zeros(1)
        heights = tile_max = np.zeros((1, 1), np.uint8)
        g_par = np.zeros(6)
    kernel = _cast_parallel if parallel else _cast_serial
    kernel(
        boxes,
        zs,
        np.ascontiguousarray(prims.kind, dtype=np.int8),
        motion,
        prims.moving,
        cs,
        origins,
        headings,
        times,
        azimuths,
        beam_angles,
        float(max_range),
        a_lo,
        a_cnt,
        b_lo,
        b_hi,
        ptr,
        idx,
        _BIN_COLUMNS,
        np.uint64(foliage_key),
        1.0 / float(foliage_density),
        relief,
        heights,
        tile_max,
        g_par,
        g_cphi,
        g_sphi,
        g_tan,
        out_t,
        out_prim,
        out_cos,
        out_local,
    )
    return RayHits(out_t, out_prim, out_cos, out_local)
