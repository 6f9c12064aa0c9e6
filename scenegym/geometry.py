"""Geometry shared by the world and the learner: the BEV grid, boxes, their IoU, and frames.

Conventions (DESIGN.md section 3): SI units; x forward, y left, z up; heading ``theta`` in
radians, counter-clockwise from +x, wrapped to (-pi, pi]. A 2D box is ``(x, y, l, w, theta)``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from scenegym.iou_kernels import iou_matrix, iou_pairs

__all__ = [
    "Grid",
    "box_corners",
    "box_iou_rotated",
    "wrap_angle",
    "wrap_angle_float",
    "world_to_frame",
    "frame_to_world",
    "boxes_world_to_frame",
]


@dataclasses.dataclass(frozen=True)
class Grid:
    """A BEV grid in the ego frame.

    Element ``[i, j]`` of a raster of shape ``(n_x, n_y)`` covers
    ``x in [x_min + i*cell, x_min + (i+1)*cell)`` and ``y in [y_min + j*cell, y_min + (j+1)*cell)``.

    Args:
        x_min, x_max: extent along x [m].
        y_min, y_max: extent along y [m].
        cell: cell size [m].
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    cell: float

    def __post_init__(self) -> None:
        for name in ("x_min", "x_max", "y_min", "y_max", "cell"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.floating, np.integer)
            ):
                raise ValueError(f"Grid.{name} must be a real number, got {value!r}")
            if not math.isfinite(float(value)):
                raise ValueError(f"Grid.{name} must be finite, got {value!r}")
        if self.cell <= 0:
            raise ValueError(f"Grid.cell must be positive, got {self.cell!r}")
        if self.x_max <= self.x_min:
            raise ValueError(
                f"Grid.x_max ({self.x_max}) must be greater than Grid.x_min ({self.x_min})"
            )
        if self.y_max <= self.y_min:
            raise ValueError(
                f"Grid.y_max ({self.y_max}) must be greater than Grid.y_min ({self.y_min})"
            )

    @property
    def n_x(self) -> int:
        """Number of cells along x."""
        return int(math.ceil((self.x_max - self.x_min) / self.cell - 1e-9))

    @property
    def n_y(self) -> int:
        """Number of cells along y."""
        return int(math.ceil((self.y_max - self.y_min) / self.cell - 1e-9))

    @property
    def shape(self) -> tuple[int, int]:
        """Raster shape ``(n_x, n_y)``."""
        return (self.n_x, self.n_y)

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell centres ``(xs [n_x], ys [n_y])`` in metres, float64."""
        xs = self.x_min + (np.arange(self.n_x, dtype=np.float64) + 0.5) * self.cell
        ys = self.y_min + (np.arange(self.n_y, dtype=np.float64) + 0.5) * self.cell
        return xs, ys

    def cell_index(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices of points.

        Args:
            x, y: arrays of coordinates [m], any shape (broadcast together).

        Returns:
            ``(i, j, inside)``: int64 indices (clipped into range) and a bool mask that is True
            where the point lies inside the grid.
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        fi = np.floor((x - self.x_min) / self.cell)
        fj = np.floor((y - self.y_min) / self.cell)
        inside = (fi >= 0) & (fi < self.n_x) & (fj >= 0) & (fj < self.n_y)
        inside &= np.isfinite(fi) & np.isfinite(fj)
        i = np.clip(np.nan_to_num(fi, nan=0.0), 0, self.n_x - 1).astype(np.int64)
        j = np.clip(np.nan_to_num(fj, nan=0.0), 0, self.n_y - 1).astype(np.int64)
        return i, j, inside


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def box_corners(boxes: Any) -> Any:
    """Corners of 2D boxes.

    Args:
        boxes: ``[..., 5]`` as ``(x, y, l, w, theta)``, numpy array or torch tensor.

    Returns:
        ``[..., 4, 2]`` corners, counter-clockwise starting at front-left
        (front-left, rear-left, rear-right, front-right), same type as the input.
    """
    if _is_torch(boxes):
        import torch

        if boxes.shape[-1] != 5:
            raise ValueError(f"boxes must have shape [..., 5], got {tuple(boxes.shape)}")
        x, y, length, width, theta = boxes.unbind(-1)
        c, s = torch.cos(theta), torch.sin(theta)
        sx = boxes.new_tensor([0.5, -0.5, -0.5, 0.5])
        sy = boxes.new_tensor([0.5, 0.5, -0.5, -0.5])
        dx = length[..., None] * sx
        dy = width[..., None] * sy
        cx = x[..., None] + c[..., None] * dx - s[..., None] * dy
        cy = y[..., None] + s[..., None] * dx + c[..., None] * dy
        return torch.stack([cx, cy], dim=-1)
    arr = np.asarray(boxes)
    if arr.shape[-1:] != (5,):
        raise ValueError(f"boxes must have shape [..., 5], got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        arr = arr.astype(np.float64)
    x, y, length, width, theta = np.moveaxis(arr, -1, 0)
    c, s = np.cos(theta), np.sin(theta)
    sx = np.array([0.5, -0.5, -0.5, 0.5], dtype=arr.dtype)
    sy = np.array([0.5, 0.5, -0.5, -0.5], dtype=arr.dtype)
    dx = length[..., None] * sx
    dy = width[..., None] * sy
    cx = x[..., None] + c[..., None] * dx - s[..., None] * dy
    cy = y[..., None] + s[..., None] * dx + c[..., None] * dy
    return np.stack([cx, cy], axis=-1)


def wrap_angle(theta: Any) -> Any:
    """Wrap angles [rad] to (-pi, pi]. Numpy or torch in, same out."""
    if _is_torch(theta):
        import torch

        wrapped = torch.remainder(theta + math.pi, 2 * math.pi) - math.pi
        return torch.where(wrapped <= -math.pi, wrapped + 2 * math.pi, wrapped)
    t = np.asarray(theta, dtype=np.float64)
    w = np.remainder(t + np.pi, 2 * np.pi) - np.pi
    return np.where(w <= -np.pi, w + 2 * np.pi, w)


def wrap_angle_float(theta: float) -> float:
    """:func:`wrap_angle` of one angle [rad], in plain float arithmetic (Python's float ``%`` is
    numpy's ``remainder``: the same result bit for bit, without numpy's per-call cost)."""
    w = (float(theta) + math.pi) % (2 * math.pi) - math.pi
    return w + 2 * math.pi if w <= -math.pi else w


def world_to_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Transform world points ``[..., 2]`` into the frame of ``pose = (x, y, theta)``."""
    pts = np.asarray(points, dtype=np.float64)
    x0, y0, th = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(th), math.sin(th)
    dx = pts[..., 0] - x0
    dy = pts[..., 1] - y0
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def frame_to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Transform points ``[..., 2]`` in the frame of ``pose = (x, y, theta)`` into the world."""
    pts = np.asarray(points, dtype=np.float64)
    x0, y0, th = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(th), math.sin(th)
    return np.stack(
        [x0 + c * pts[..., 0] - s * pts[..., 1], y0 + s * pts[..., 0] + c * pts[..., 1]], axis=-1
    )


def boxes_world_to_frame(boxes: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Transform world boxes ``[..., 5]`` into the frame of ``pose = (x, y, theta)``."""
    b = np.array(boxes, dtype=np.float64, copy=True)
    b[..., :2] = world_to_frame(b[..., :2], pose)
    b[..., 4] = wrap_angle(b[..., 4] - float(pose[2]))
    return b


_IOU_EPS = 1e-9  # [m] slack of the circumscribed-circle pre-filter of the IoU


def box_iou_rotated(a: Any, b: Any, *, pairwise: bool = True) -> Any:
    """Exact IoU of rotated BEV boxes, in float64 (the compiled polygon clipping of
    :mod:`scenegym.iou_kernels`; its reference is shapely's intersection, in the tests).

    Args:
        a: ``[N, 5]`` boxes ``(x, y, l, w, theta)``, numpy array or torch tensor.
        b: ``[M, 5]`` boxes, same type.
        pairwise: True for the ``[N, M]`` matrix of every pair; False for the ``[N]`` IoU of
            aligned pairs (``N == M``).

    Returns:
        IoU in [0, 1] (0 where both boxes have zero area), ``[N, M]`` or ``[N]``: float64 numpy
        for numpy input; for torch input a tensor in ``a``'s dtype and device (no gradient).
    """
    if _is_torch(a):
        import torch

        out = box_iou_rotated(
            a.detach().double().cpu().numpy(), b.detach().double().cpu().numpy(), pairwise=pairwise
        )
        return torch.from_numpy(out).to(device=a.device, dtype=a.dtype)
    da = np.asarray(a, dtype=np.float64)
    db = np.asarray(b, dtype=np.float64)
    if da.ndim != 2 or da.shape[1] != 5 or db.ndim != 2 or db.shape[1] != 5:
        raise ValueError(f"a and b must be [N, 5] and [M, 5], got {da.shape} and {db.shape}")
    n, m = da.shape[0], db.shape[0]
    if not pairwise:
        if n != m:
            raise ValueError(f"pairwise=False needs N == M, got {n} and {m}")
        return iou_pairs(np.ascontiguousarray(da), np.ascontiguousarray(db))
    if n == 0 or m == 0:
        return np.zeros((n, m))
    # Only pairs whose circumscribed circles overlap can intersect.
    return iou_matrix(np.ascontiguousarray(da), np.ascontiguousarray(db), _IOU_EPS)
