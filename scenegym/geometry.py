"""Geometry shared by the world and the learner: the BEV grid, boxes, their IoU, and frames.

Conventions (DESIGN.md section 3): SI units; x forward, y left, z up; heading ``theta`` in
radians, counter-clockwise from +x, wrapped to (-pi, pi]. A 2D box is ``(x, y, l, w, theta)``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

__all__ = [
    "Grid",
    "box_corners",
    "box_iou_rotated",
    "wrap_angle",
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


_IOU_EPS = 1e-9  # [m] tolerance of the point-in-box and edge-intersection tests of the IoU


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _inside_convex(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """``points [P, K, 2]`` inside (or on) the CCW quadrilateral ``poly [P, 4, 2]`` -> ``[P, K]``."""
    edges = np.roll(poly, -1, axis=1) - poly  # [P, 4, 2]
    rel = points[:, :, None, :] - poly[:, None, :, :]  # [P, K, 4, 2]
    scale = np.linalg.norm(edges, axis=-1)[:, None, :]
    return (_cross(edges[:, None, :, :], rel) >= -_IOU_EPS * np.maximum(scale, 1.0)).all(axis=-1)


def _intersection_area(ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
    """Exact area of the intersection of convex CCW quadrilaterals ``[P, 4, 2]`` each -> ``[P]``.

    The intersection polygon's vertices are the corners of each box inside the other and the
    crossings of their edges; sorted by angle around their mean, the shoelace formula gives the
    area. Fixed 24 candidates per pair keep it vectorised.
    """
    p = ca.shape[0]
    in_a = _inside_convex(cb, ca)  # corners of b inside a
    in_b = _inside_convex(ca, cb)
    ea = np.roll(ca, -1, axis=1) - ca  # [P, 4, 2]
    eb = np.roll(cb, -1, axis=1) - cb
    r = ea[:, :, None, :]
    s = eb[:, None, :, :]
    qp = cb[:, None, :, :] - ca[:, :, None, :]  # [P, 4, 4, 2]
    denom = _cross(r, s)
    parallel = np.abs(denom) <= 1e-12 * np.linalg.norm(r, axis=-1) * np.linalg.norm(s, axis=-1)
    safe = np.where(parallel, 1.0, denom)
    t = _cross(qp, s) / safe
    u = _cross(qp, r) / safe
    eps = _IOU_EPS
    ok = ~parallel & (t >= -eps) & (t <= 1 + eps) & (u >= -eps) & (u <= 1 + eps)
    crossings = ca[:, :, None, :] + t[..., None] * r  # [P, 4, 4, 2]
    pts = np.concatenate([ca, cb, crossings.reshape(p, 16, 2)], axis=1)  # [P, 24, 2]
    keep = np.concatenate([in_b, in_a, ok.reshape(p, 16)], axis=1)
    count = keep.sum(axis=1)
    centre = (pts * keep[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    rel = pts - centre[:, None, :]
    angle = np.where(keep, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=1, kind="stable")
    rel = np.take_along_axis(rel, order[..., None], axis=1)
    kept = np.take_along_axis(keep, order, axis=1)
    rel = np.where(kept[..., None], rel, rel[:, :1, :])  # pad the tail with the first vertex
    area = 0.5 * _cross(rel, np.roll(rel, -1, axis=1)).sum(axis=1)
    return np.where(count >= 3, np.abs(area), 0.0)


def _pair_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU ``[P]`` of aligned float64 box pairs ``a, b [P, 5]``."""
    ca, cb = box_corners(a), box_corners(b)
    # box_corners is CCW for positive l and w; flip otherwise.
    ca = np.where((a[:, 2] * a[:, 3] < 0)[:, None, None], ca[:, ::-1], ca)
    cb = np.where((b[:, 2] * b[:, 3] < 0)[:, None, None], cb[:, ::-1], cb)
    inter = _intersection_area(ca, cb)
    union = np.abs(a[:, 2] * a[:, 3]) + np.abs(b[:, 2] * b[:, 3]) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def box_iou_rotated(a: Any, b: Any, *, pairwise: bool = True) -> Any:
    """Exact IoU of rotated BEV boxes (computed in float64).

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
        return np.clip(_pair_iou(da, db), 0.0, 1.0) if n else np.zeros(0)
    out = np.zeros((n, m))
    if n == 0 or m == 0:
        return out
    # Only pairs whose circumscribed circles overlap can intersect.
    rad_a = 0.5 * np.hypot(da[:, 2], da[:, 3])
    rad_b = 0.5 * np.hypot(db[:, 2], db[:, 3])
    dist = np.hypot(da[:, None, 0] - db[None, :, 0], da[:, None, 1] - db[None, :, 1])
    ia, ib = np.nonzero(dist <= rad_a[:, None] + rad_b[None, :] + _IOU_EPS)
    if ia.size:
        out[ia, ib] = _pair_iou(da[ia], db[ib])
    return np.clip(out, 0.0, 1.0)
