"""Ray casting of a spinning multi-beam LiDAR against a ground plane and oriented 3D boxes.

Two implementations with the same inputs and outputs:

- :func:`cast_rays`: numba, bin by bin of azimuth columns (optionally on numba's threads: bins
  are independent). Each box gets an azimuth window (the columns its footprint subtends from
  the sensor) and an elevation window (the beams that can reach its height span at its
  distance); only the rays inside both windows are tested. The slab test runs in the box frame
  and is factored into a horizontal part (one per column) and a vertical part (one per beam).
- :func:`cast_rays_reference`: plain numpy, every ray against every box with a full 3D slab
  test. The reference for tests.

Conventions: a ray of beam ``b`` and column ``a`` leaves the sensor at ``origin`` (world frame)
with elevation ``beam_angles[b]`` and world azimuth ``azimuths[a] + heading`` (azimuths are
counter-clockwise from the ego's +x). The range ``t`` is the distance along the ray [m]. The
ground is the plane ``z = 0``.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

__all__ = ["Boxes3D", "RayHits", "cast_rays", "cast_rays_reference", "GROUND", "NO_HIT"]

#: ``RayHits.prim`` value of a ray that hit the ground plane.
GROUND = -1
#: ``RayHits.prim`` value of a ray without a hit within range.
NO_HIT = -2

# Azimuth columns per bin of the culling lists: small enough that few boxes are listed for
# columns they do not cover, large enough that the lists stay short.
_BIN_COLUMNS = 8


@dataclasses.dataclass(frozen=True, eq=False)
class Boxes3D:
    """Oriented 3D boxes (rotated about z only), world frame.

    Attributes:
        boxes: float64 ``[P, 5]`` footprints ``(x, y, l, w, theta)`` [m, rad].
        z: float64 ``[P, 2]`` ``(z_bottom, h)`` [m].
        material: int64 ``[P]`` indices into ``scenegym.scene.MATERIALS``.
        owner: int64 ``[P]``: the actor column for actor parts, ``-1 - s`` for structure ``s``.
    """

    boxes: np.ndarray
    z: np.ndarray
    material: np.ndarray
    owner: np.ndarray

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

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    @staticmethod
    def concat(parts: list[Boxes3D]) -> Boxes3D:
        """Concatenate box sets (order kept: it breaks ties between equal ranges)."""
        return Boxes3D(
            np.concatenate([p.boxes for p in parts]).astype(np.float64, copy=False),
            np.concatenate([p.z for p in parts]).astype(np.float64, copy=False),
            np.concatenate([p.material for p in parts]).astype(np.int64, copy=False),
            np.concatenate([p.owner for p in parts]).astype(np.int64, copy=False),
        )


@dataclasses.dataclass(frozen=True, eq=False)
class RayHits:
    """The nearest hit of every ray, all arrays ``[B, Az]`` (beams, azimuth columns).

    Attributes:
        t: float64 range along the ray [m]; ``inf`` where ``prim == NO_HIT``.
        prim: int32 index of the box hit, ``GROUND`` (-1) or ``NO_HIT`` (-2).
        cos_incidence: float32 ``|cos|`` of the angle between the ray and the surface normal.
    """

    t: np.ndarray
    prim: np.ndarray
    cos_incidence: np.ndarray


def _check_inputs(
    prims: Boxes3D, origin: np.ndarray, beam_angles: np.ndarray, azimuths: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    origin = np.asarray(origin, dtype=np.float64)
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise ValueError(f"origin must be a finite [3] array, got {origin!r}")
    if origin[2] <= 0:
        raise ValueError(f"origin z must be above the ground (> 0), got {origin[2]}")
    beam_angles = np.asarray(beam_angles, dtype=np.float64)
    azimuths = np.asarray(azimuths, dtype=np.float64)
    if beam_angles.ndim != 1 or beam_angles.size == 0:
        raise ValueError(f"beam_angles must be a non-empty [B] array, got {beam_angles.shape}")
    if azimuths.ndim != 1 or azimuths.size == 0:
        raise ValueError(f"azimuths must be a non-empty [Az] array, got {azimuths.shape}")
    if not isinstance(prims, Boxes3D):
        raise ValueError(f"prims must be a Boxes3D, got {type(prims).__name__}")
    return origin, beam_angles, azimuths


def cast_rays_reference(
    prims: Boxes3D,
    origin: np.ndarray,
    heading: float,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    max_range: float,
) -> RayHits:
    """Brute-force caster: every ray against the ground and every box (plain numpy).

    Args:
        prims: the boxes, world frame.
        origin: float64 ``[3]`` sensor position, world frame [m].
        heading: ego heading [rad] (azimuth 0 points along it).
        beam_angles: float64 ``[B]`` elevations [rad].
        azimuths: float64 ``[Az]`` ego-frame azimuths [rad].
        max_range: hits farther than this are dropped [m].

    Returns:
        The nearest hit per ray; ties between boxes go to the lower index, the ground loses
        ties against boxes.
    """
    origin, beam_angles, azimuths = _check_inputs(prims, origin, beam_angles, azimuths)
    el = beam_angles[:, None]
    phi = azimuths[None, :] + float(heading)
    dirs = np.stack(
        np.broadcast_arrays(np.cos(el) * np.cos(phi), np.cos(el) * np.sin(phi), np.sin(el)),
        axis=-1,
    )  # (B, Az, 3)
    shape = dirs.shape[:2]
    best = np.full(shape, np.inf)
    prim = np.full(shape, NO_HIT, dtype=np.int32)
    cosi = np.zeros(shape, dtype=np.float32)

    down = dirs[..., 2] < 0
    with np.errstate(divide="ignore"):
        t_ground = np.where(down, -origin[2] / np.where(down, dirs[..., 2], -1.0), np.inf)
    best[down] = t_ground[down]
    prim[down] = GROUND
    cosi[down] = np.abs(dirs[..., 2][down])

    for p in range(len(prims)):
        cx, cy, length, width, th = prims.boxes[p]
        z0, h = prims.z[p]
        c, s = math.cos(th), math.sin(th)
        ox = c * (origin[0] - cx) + s * (origin[1] - cy)
        oy = -s * (origin[0] - cx) + c * (origin[1] - cy)
        o_box = np.array([ox, oy, origin[2]])
        d_box = np.stack(
            [
                c * dirs[..., 0] + s * dirs[..., 1],
                -s * dirs[..., 0] + c * dirs[..., 1],
                dirs[..., 2],
            ],
            axis=-1,
        )
        lo = np.array([-length / 2, -width / 2, z0])
        hi = np.array([length / 2, width / 2, z0 + h])
        t_near = np.full(shape, -np.inf)
        t_far = np.full(shape, np.inf)
        axis_near = np.zeros(shape, dtype=np.int64)
        for k in range(3):
            d = d_box[..., k]
            flat = np.abs(d) < 1e-15
            safe = np.where(flat, 1.0, d)
            t1 = (lo[k] - o_box[k]) / safe
            t2 = (hi[k] - o_box[k]) / safe
            tmin = np.minimum(t1, t2)
            tmax = np.maximum(t1, t2)
            inside = (o_box[k] >= lo[k]) & (o_box[k] <= hi[k])
            tmin = np.where(flat, np.where(inside, -np.inf, np.inf), tmin)
            tmax = np.where(flat, np.where(inside, np.inf, -np.inf), tmax)
            axis_near = np.where(tmin > t_near, k, axis_near)
            t_near = np.maximum(t_near, tmin)
            t_far = np.minimum(t_far, tmax)
        hit = (t_near <= t_far) & (t_far >= 0)
        t_hit = np.maximum(t_near, 0.0)
        better = hit & (t_hit <= best) & ((t_hit < best) | (prim == GROUND))
        best = np.where(better, t_hit, best)
        prim = np.where(better, p, prim).astype(np.int32)
        d_axis = np.take_along_axis(d_box, axis_near[..., None], axis=-1)[..., 0]
        cosi = np.where(better, np.abs(d_axis), cosi).astype(np.float32)

    far = best > max_range
    best[far] = np.inf
    prim[far] = NO_HIT
    cosi[far] = 0.0
    return RayHits(best, prim, cosi)


@numba.njit(cache=True)
def _windows(
    boxes: np.ndarray,
    zs: np.ndarray,
    origin: np.ndarray,
    heading: float,
    beam_angles: np.ndarray,
    az0: float,
    az_step: float,
    n_az: int,
    max_range: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per box: sensor in the box frame, azimuth window (first column, count), beam window.

    Culling is conservative (one spare column each side, a small angular margin on the beams):
    the slab test decides every hit, so a wider window only costs time.
    """
    n_p = boxes.shape[0]
    n_b = beam_angles.shape[0]
    local = np.empty((n_p, 4))  # ox, oy, cos(theta), sin(theta)
    a_lo = np.zeros(n_p, dtype=np.int64)
    a_cnt = np.zeros(n_p, dtype=np.int64)
    b_lo = np.zeros(n_p, dtype=np.int64)
    b_hi = np.full(n_p, -1, dtype=np.int64)
    active = np.zeros(n_p, dtype=np.bool_)
    sz = origin[2]
    margin = 1e-9
    for p in range(n_p):
        cx = boxes[p, 0]
        cy = boxes[p, 1]
        hl = 0.5 * boxes[p, 2]
        hw = 0.5 * boxes[p, 3]
        c = math.cos(boxes[p, 4])
        s = math.sin(boxes[p, 4])
        rx = origin[0] - cx
        ry = origin[1] - cy
        ox = c * rx + s * ry
        oy = -s * rx + c * ry
        local[p, 0] = ox
        local[p, 1] = oy
        local[p, 2] = c
        local[p, 3] = s
        if not (hl > 0 and hw > 0 and zs[p, 1] > 0):
            continue
        ex = max(abs(ox) - hl, 0.0)
        ey = max(abs(oy) - hw, 0.0)
        d_min = math.sqrt(ex * ex + ey * ey)
        d_max = math.sqrt((abs(ox) + hl) ** 2 + (abs(oy) + hw) ** 2)
        z0 = zs[p, 0]
        z1 = zs[p, 0] + zs[p, 1]
        if d_min > max_range:
            continue
        # Elevation window of the box's height span over its horizontal distance span.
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
        if d_min <= 1e-6:
            a_lo[p] = 0
            a_cnt[p] = n_az
            continue
        # Azimuth window: the corners' angles around the centre's angle (the footprint does not
        # contain the sensor, so it subtends less than pi).
        ang_c = math.atan2(cy - origin[1], cx - origin[0]) - heading
        off_min = 0.0
        off_max = 0.0
        for k in range(4):
            sx = hl if (k == 0 or k == 3) else -hl
            sy = hw if (k == 0 or k == 1) else -hw
            px = cx + c * sx - s * sy
            py = cy + s * sx + c * sy
            ang = math.atan2(py - origin[1], px - origin[0]) - heading
            off = ang - ang_c
            off = (off + math.pi) % (2 * math.pi) - math.pi
            off_min = min(off_min, off)
            off_max = max(off_max, off)
        col_c = (ang_c - az0) / az_step
        lo_col = math.floor(col_c + off_min / az_step) - 1
        hi_col = math.ceil(col_c + off_max / az_step) + 1
        count = hi_col - lo_col + 1
        if count >= n_az:
            a_lo[p] = 0
            a_cnt[p] = n_az
        else:
            a_lo[p] = lo_col % n_az
            a_cnt[p] = count
    return local, a_lo, a_cnt, b_lo, b_hi, active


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


@numba.njit(cache=True)
def _cast_bin(
    bi: int,
    boxes: np.ndarray,
    zs: np.ndarray,
    sz: float,
    heading: float,
    azimuths: np.ndarray,
    sin_el: np.ndarray,
    cos_el: np.ndarray,
    tan_el: np.ndarray,
    inv_cos: np.ndarray,
    max_range: float,
    local: np.ndarray,
    a_lo: np.ndarray,
    a_cnt: np.ndarray,
    b_lo: np.ndarray,
    b_hi: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    bin_cols: int,
    out_t: np.ndarray,
    out_prim: np.ndarray,
    out_cos: np.ndarray,
) -> None:
    """Cast the rays of azimuth bin ``bi``: ground first, then the bin's boxes, nearest wins."""
    n_b = sin_el.shape[0]
    n_az = azimuths.shape[0]
    a_start = bi * bin_cols
    a_end = min(a_start + bin_cols, n_az)
    # Outputs are [B, Az]: a bin's columns share cache lines, row by row.
    for b in range(n_b):
        if sin_el[b] < 0:
            t_g = -sz / sin_el[b]
            for a in range(a_start, a_end):
                out_t[b, a] = t_g
                out_prim[b, a] = -1
                out_cos[b, a] = -sin_el[b]
        else:
            for a in range(a_start, a_end):
                out_t[b, a] = np.inf
                out_prim[b, a] = -2
                out_cos[b, a] = 0.0
    for a in range(a_start, a_end):
        phi = azimuths[a] + heading
        cphi = math.cos(phi)
        sphi = math.sin(phi)
        for k in range(ptr[bi], ptr[bi + 1]):
            p = idx[k]
            rel = (a - a_lo[p]) % n_az
            if rel >= a_cnt[p]:
                continue
            ox = local[p, 0]
            oy = local[p, 1]
            c = local[p, 2]
            s = local[p, 3]
            hl = 0.5 * boxes[p, 2]
            hw = 0.5 * boxes[p, 3]
            # Horizontal direction in the box frame (unit); s_* are horizontal distances.
            dx = c * cphi + s * sphi
            dy = -s * cphi + c * sphi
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
            z0 = zs[p, 0]
            z1 = zs[p, 0] + zs[p, 1]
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
    for b in range(n_b):
        for a in range(a_start, a_end):
            if out_t[b, a] > max_range:
                out_t[b, a] = np.inf
                out_prim[b, a] = -2
                out_cos[b, a] = 0.0


@numba.njit(cache=True)
def _cast_serial(
    boxes: np.ndarray,
    zs: np.ndarray,
    origin: np.ndarray,
    heading: float,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    max_range: float,
    local: np.ndarray,
    a_lo: np.ndarray,
    a_cnt: np.ndarray,
    b_lo: np.ndarray,
    b_hi: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    bin_cols: int,
    out_t: np.ndarray,
    out_prim: np.ndarray,
    out_cos: np.ndarray,
) -> None:
    sin_el = np.sin(beam_angles)
    cos_el = np.cos(beam_angles)
    tan_el = sin_el / cos_el
    inv_cos = 1.0 / cos_el
    for bi in range(ptr.shape[0] - 1):
        _cast_bin(
            bi, boxes, zs, origin[2], heading, azimuths, sin_el, cos_el, tan_el, inv_cos,
            max_range, local, a_lo, a_cnt, b_lo, b_hi, ptr, idx, bin_cols, out_t, out_prim,
            out_cos,
        )  # fmt: skip


# Bins are independent (each writes only its own columns): safe to run in parallel.
@numba.njit(cache=True, parallel=True)
def _cast_parallel(
    boxes: np.ndarray,
    zs: np.ndarray,
    origin: np.ndarray,
    heading: float,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    max_range: float,
    local: np.ndarray,
    a_lo: np.ndarray,
    a_cnt: np.ndarray,
    b_lo: np.ndarray,
    b_hi: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    bin_cols: int,
    out_t: np.ndarray,
    out_prim: np.ndarray,
    out_cos: np.ndarray,
) -> None:
    sin_el = np.sin(beam_angles)
    cos_el = np.cos(beam_angles)
    tan_el = sin_el / cos_el
    inv_cos = 1.0 / cos_el
    for bi in numba.prange(ptr.shape[0] - 1):
        _cast_bin(
            bi, boxes, zs, origin[2], heading, azimuths, sin_el, cos_el, tan_el, inv_cos,
            max_range, local, a_lo, a_cnt, b_lo, b_hi, ptr, idx, bin_cols, out_t, out_prim,
            out_cos,
        )  # fmt: skip


def cast_rays(
    prims: Boxes3D,
    origin: np.ndarray,
    heading: float,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    max_range: float,
    *,
    parallel: bool = False,
) -> RayHits:
    """Fast caster (numba, azimuth and elevation culling); same contract as the reference.

    Args:
        prims: the boxes, world frame.
        origin: float64 ``[3]`` sensor position, world frame [m].
        heading: ego heading [rad] (azimuth 0 points along it).
        beam_angles: float64 ``[B]`` elevations [rad].
        azimuths: float64 ``[Az]`` ego-frame azimuths [rad], evenly spaced and increasing
            (``LidarConfig.azimuths()``); the culling windows rely on the even spacing.
        max_range: hits farther than this are dropped [m].
        parallel: run the azimuth bins on numba's threads. Off by default: a sweep takes about
            a millisecond on one core, and dataset generation already runs one process per
            core, where extra threads only oversubscribe (a parallel region waits for its
            slowest, possibly descheduled, thread).

    Returns:
        The nearest hit per ray, ``[B, Az]`` arrays.
    """
    origin, beam_angles, azimuths = _check_inputs(prims, origin, beam_angles, azimuths)
    n_az = azimuths.shape[0]
    n_b = beam_angles.shape[0]
    az_step = 2 * math.pi / n_az
    if n_az > 1 and not np.allclose(np.diff(azimuths), az_step, rtol=0, atol=1e-9):
        raise ValueError("azimuths must be evenly spaced over 2*pi, increasing (n_azimuth steps)")
    boxes = np.ascontiguousarray(prims.boxes, dtype=np.float64)
    zs = np.ascontiguousarray(prims.z, dtype=np.float64)
    local, a_lo, a_cnt, b_lo, b_hi, active = _windows(
        boxes,
        zs,
        origin,
        float(heading),
        beam_angles,
        float(azimuths[0]),
        az_step,
        n_az,
        float(max_range),
    )
    ptr, idx = _bin_lists(a_lo, a_cnt, active, n_az, _BIN_COLUMNS)
    out_t = np.empty((n_b, n_az))
    out_prim = np.empty((n_b, n_az), dtype=np.int32)
    out_cos = np.empty((n_b, n_az), dtype=np.float32)
    kernel = _cast_parallel if parallel else _cast_serial
    kernel(
        boxes,
        zs,
        origin,
        float(heading),
        beam_angles,
        azimuths,
        float(max_range),
        local,
        a_lo,
        a_cnt,
        b_lo,
        b_hi,
        ptr,
        idx,
        _BIN_COLUMNS,
        out_t,
        out_prim,
        out_cos,
    )
    return RayHits(out_t, out_prim, out_cos)
