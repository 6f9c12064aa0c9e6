"""Rerun archetypes built from scenegym arrays: batched 3D boxes and batches of trajectory strips.

Boxes are the 2D ``(x, y, l, w, theta)`` boxes of scenegym (metres, radians) extruded by a
``(z_bottom, height)`` pair; strips are built directly as Arrow arrays, skipping Rerun's per-strip
Python conversion, since a frame holds one strip per actor. Also :func:`as_numpy` for inputs that
may be torch tensors, and the class colours of detections (:func:`class_indices`,
:func:`class_colors`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from scenegym.scene import ACTOR_CLASSES, CLASS_GROUPS
from scenegym.viz.palette import CLASS_COLORS

__all__ = [
    "as_numpy",
    "boxes3d",
    "GROUP_ACTOR_CLASS",
    "class_colors",
    "class_indices",
    "future_strips",
    "future_strips_reference",
    "strip_batch",
    "yaw_quaternions",
]


def as_numpy(x: Any, dtype: Any = np.float64) -> np.ndarray:
    """numpy array of an array-like or a torch tensor (detached, on the cpu), cast to ``dtype``."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def yaw_quaternions(theta: Any) -> np.ndarray:
    """float32 xyzw quaternions ``[..., 4]`` of rotations by ``theta [...]`` [rad] about +z."""
    half = 0.5 * np.asarray(theta, dtype=np.float64)
    q = np.zeros(half.shape + (4,), dtype=np.float32)
    q[..., 2] = np.sin(half)
    q[..., 3] = np.cos(half)
    return q


def boxes3d(
    boxes: np.ndarray,
    z: np.ndarray,
    *,
    colors: Any = None,
    labels: Sequence[str] | None = None,
    class_ids: np.ndarray | None = None,
    fill_mode: Any = None,
) -> rr.Boxes3D:
    """One batched ``Boxes3D`` from 2D boxes.

    Args:
        boxes: float ``[N, 5]`` ``(x, y, l, w, theta)`` [m, rad].
        z: float ``[N, 2]`` ``(z_bottom, height)`` [m].
        colors, labels, class_ids, fill_mode: passed to ``rr.Boxes3D`` (one per box or one for
            all).
    """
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
        quaternions=yaw_quaternions(boxes[:, 4]),
        colors=colors,
        labels=labels,
        class_ids=class_ids,
        fill_mode=fill_mode,
    )


def strip_batch(points: np.ndarray, lengths: np.ndarray) -> pa.Array:
    """A Rerun ``LineStrip3D`` Arrow batch.

    Args:
        points: float ``[M, 3]``, the strips' points concatenated [m].
        lengths: int ``[N]`` points per strip, summing to ``M``.
    """
    dtype = rr.components.LineStrip3DBatch._ARROW_DATATYPE
    assert dtype is not None
    flat = pa.array(np.ascontiguousarray(points, dtype=np.float32).reshape(-1))
    values = pa.FixedSizeListArray.from_arrays(flat, type=dtype.value_type)
    offsets = np.zeros(lengths.shape[0] + 1, dtype=np.int32)
    np.cumsum(lengths, out=offsets[1:])
    return pa.ListArray.from_arrays(pa.array(offsets), values, type=dtype)


def future_strips(centres: np.ndarray, valid: np.ndarray, z: float) -> pa.Array:
    """Strips of ``N`` tracks; each stops at its track's first invalid step.

    Args:
        centres: float ``[T+1, N, 2]`` positions per step and track [m].
        valid: bool ``[T+1, N]``.
        z: height of every strip [m].

    Returns:
        A ``LineStrip3D`` batch (:func:`strip_batch`); tracks with fewer than two valid steps
        from step 0 get no strip.
    """
    run = np.cumprod(valid, axis=0).sum(axis=0)  # [N] valid prefix length
    keep = run >= 2
    c = np.swapaxes(centres, 0, 1)[keep]  # [n, T+1, 2]
    lengths = run[keep]
    take = np.arange(c.shape[1])[None, :] < lengths[:, None]  # [n, T+1]
    pts = np.empty((int(lengths.sum()), 3), dtype=np.float32)
    pts[:, :2] = c[take]
    pts[:, 2] = z
    return strip_batch(pts, lengths)


def future_strips_reference(centres: np.ndarray, valid: np.ndarray, z: float) -> list[np.ndarray]:
    """Plain-loop reference of :func:`future_strips` (for tests): a list of float32 ``[n_i, 3]``."""
    strips = []
    for i in range(centres.shape[1]):
        n = 0
        while n < centres.shape[0] and valid[n, i]:
            n += 1
        if n >= 2:
            strips.append(np.c_[centres[:n, i], np.full(n, z)].astype(np.float32))
    return strips


#: The ``ACTOR_CLASSES`` index that stands for each ``CLASS_GROUPS`` entry in the replays (its
#: colour and legend entry): vehicle -> car, pedestrian, cyclist.
GROUP_ACTOR_CLASS: tuple[int, ...] = tuple(
    ACTOR_CLASSES.index("car" if g == "vehicle" else g) for g in CLASS_GROUPS
)


def class_indices(value: Any, n: int, name: str) -> np.ndarray:
    """int64 ``[n]`` ``CLASS_GROUPS`` indices (-1 unknown); raises ValueError naming ``name``."""
    arr = as_numpy(value).reshape(-1)
    bad = arr.size and (arr.min() < -1 or arr.max() >= len(CLASS_GROUPS))
    if arr.shape != (n,) or bad or not np.array_equal(arr, np.round(arr)):
        raise ValueError(
            f"{name} must be [{n}] indices into CLASS_GROUPS {list(CLASS_GROUPS)} (or -1), "
            f"got {arr.tolist()[:8]}"
        )
    return arr.astype(np.int64)


def class_colors(
    groups: np.ndarray | None, default: tuple[int, int, int]
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(colors [K, 3] or [1, 3], class_ids [K] or None)`` of detections of ``CLASS_GROUPS``
    indices: the colour and ``ACTOR_CLASSES`` legend id of each group (``GROUP_ACTOR_CLASS``),
    ``default`` for -1; ``([default], None)`` without groups."""
    if groups is None:
        return np.array([default], np.uint8), None
    ids = np.array(GROUP_ACTOR_CLASS + (0,), np.int64)[np.where(groups >= 0, groups, -1)]
    table = np.array([CLASS_COLORS[i] for i in GROUP_ACTOR_CLASS] + [default], np.uint8)
    return table[np.where(groups >= 0, groups, len(GROUP_ACTOR_CLASS))], ids.astype(np.uint16)
