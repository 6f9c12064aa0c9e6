"""LiDAR in the replays: voxel thinning, the ego-to-world transform, the ``world/lidar`` entity.

Near rings of a sweep are oversampled (a few cm between returns); :func:`voxel_downsample` keeps
the first return of each occupied voxel (a numba hash over voxel keys, tested against the
plain-loop :func:`voxel_downsample_reference`) so that replays stay small. :func:`log_lidar`
thins an ego-frame sweep, moves it into the world and logs it coloured by height or intensity.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import rerun as rr

from scenegym.viz.palette import colormap

__all__ = [
    "COLOR_BY",
    "DEFAULT_LIDAR_VOXEL",
    "lidar_to_world",
    "log_lidar",
    "voxel_downsample",
    "voxel_downsample_reference",
]

#: Default voxel [m] for thinning the LiDAR before logging: it keeps a 20 s cpu-preset replay
#: within its 50 MB budget.
DEFAULT_LIDAR_VOXEL = 0.2

#: LiDAR colourings of :func:`log_lidar`.
COLOR_BY: tuple[str, ...] = ("height", "intensity")

_HEIGHT_RANGE = (-0.3, 4.0)  # [m] ego-frame z mapped onto the colour ramp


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
        raise ValueError(f"points must have shape [P, >=3], got {list(p.shape)}")
    if p.shape[0] == 0:
        return np.zeros((0,), dtype=np.int64)
    xyz = np.ascontiguousarray(p[:, :3], dtype=np.float64)
    ext = (xyz.max(axis=0) - xyz.min(axis=0)) / voxel + 2
    if not np.all(np.isfinite(ext)) or float(np.prod(ext)) >= 2.0**62:
        raise ValueError(f"points must be finite and span < 2^62 voxels of {voxel} m")
    result: np.ndarray = _voxel_first(xyz, float(voxel))
    return result


def voxel_downsample_reference(points: np.ndarray, voxel: float) -> np.ndarray:
    """Plain-loop reference of :func:`voxel_downsample` (for tests): int64 ``[Q]`` indices."""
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


def lidar_to_world(points: np.ndarray, ego_pose: np.ndarray) -> np.ndarray:
    """Move ego-frame points into the world.

    The ego frame sits on the ground (z = 0), so z is unchanged.

    Args:
        points: float ``[P, >=3]`` ego-frame points [m] (columns past z are ignored).
        ego_pose: ``(x, y, theta)`` of the ego frame in the world [m, rad].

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


def log_lidar(
    rec: rr.RecordingStream,
    points: np.ndarray,
    ego_pose: np.ndarray,
    *,
    color_by: str = "height",
    lidar_voxel: float | None = DEFAULT_LIDAR_VOXEL,
) -> int:
    """Log a sweep as ``world/lidar`` Points3D (at the recording's current time).

    Args:
        rec: the recording.
        points: float32 ``[P, 4]`` ego-frame ``(x, y, z, intensity in [0, 1])`` [m].
        ego_pose: ``(x, y, theta)`` of the SDV, world frame [m, rad].
        color_by: ``"height"`` (ego-frame z, -0.3..4 m) or ``"intensity"``.
        lidar_voxel: keep one point per voxel of this edge [m]; None or 0 keeps all.

    Returns:
        The number of points logged.
    """
    if color_by not in COLOR_BY:
        raise ValueError(f"color_by must be one of {list(COLOR_BY)}, got {color_by!r}")
    if lidar_voxel:
        points = points[voxel_downsample(points, lidar_voxel)]
    world = lidar_to_world(points, ego_pose)
    if color_by == "height":
        colors = colormap(points[:, 2], *_HEIGHT_RANGE, packed=True)
    else:
        colors = colormap(points[:, 3], 0.0, 1.0, packed=True)
    rec.log("world/lidar", rr.Points3D(world, colors=colors))
    return int(world.shape[0])
