"""A BEV picture of an observation, its ground truth and an action (OpenCV drawing)."""

from __future__ import annotations

import cv2
import numpy as np

from scenegym.geometry import box_corners
from scenegym.presets import Preset
from scenegym.records import Detections

__all__ = ["render_bev"]

_BACKGROUND = np.array([30, 30, 30], np.uint8)
_DRIVABLE = np.array([80, 80, 80], np.uint8)
_MAP = np.array([150, 150, 110], np.uint8)
_LIDAR = np.array([235, 235, 235], np.uint8)
_GT = (60, 200, 60)
_PRED = (230, 60, 60)


def _scale(preset: Preset) -> int:
    """Pixels per cell: pictures of at least about 400 px."""
    return max(1, int(round(400 / max(preset.grid.shape))))


def _to_pixels(xy: np.ndarray, preset: Preset, s: int) -> np.ndarray:
    """Ego-frame points ``[..., 2]`` [m] -> pixel ``(col, row)``; x forward is up, y left is left."""
    g = preset.grid
    col = (g.y_max - xy[..., 1]) / g.cell * s
    row = (g.x_max - xy[..., 0]) / g.cell * s
    return np.stack([col, row], axis=-1)


def render_bev(
    obs: dict[str, np.ndarray],
    preset: Preset,
    *,
    gt_boxes: np.ndarray | None = None,
    action: Detections | None = None,
    score_threshold: float = 0.5,
) -> np.ndarray:
    """Draw an observation.

    Args:
        obs: the env observation (``lidar``, ``map``, ``drivable``).
        preset: its preset (grid, height bins).
        gt_boxes: ``[N, 5]`` ground-truth boxes, ego frame (green).
        action: the last action; detections with ``score >= score_threshold`` and their
            trajectories are drawn in red.
        score_threshold: which detections are drawn.

    Returns:
        uint8 ``[n_x * s, n_y * s, 3]`` RGB with ``s`` pixels per cell.
    """
    n_x, n_y = preset.grid.shape
    s = _scale(preset)
    img = np.broadcast_to(_BACKGROUND, (n_x, n_y, 3)).copy()
    img[obs["drivable"] > 0] = _DRIVABLE
    img[obs["map"].max(axis=0) > 0] = _MAP
    current = obs["lidar"][: preset.n_z].max(axis=0) > 0  # channels t = 0
    img[current] = _LIDAR
    # Raster [i, j] is x_min + i*cell, y_min + j*cell: flip both axes for x up, y left.
    img = np.ascontiguousarray(img[::-1, ::-1])
    if s > 1:
        img = np.repeat(np.repeat(img, s, axis=0), s, axis=1)
    shift = 4
    if gt_boxes is not None and len(gt_boxes):
        pts = _to_pixels(box_corners(np.asarray(gt_boxes, np.float64)), preset, s)
        polys = [np.round(p * (1 << shift)).astype(np.int32) for p in pts]
        cv2.polylines(img, polys, True, _GT, 1, cv2.LINE_AA, shift)
    if action is not None:
        keep = action.scores >= score_threshold
        boxes = np.asarray(action.boxes[keep], np.float64)
        trajs = np.asarray(action.trajectories[keep], np.float64)
        if len(boxes):
            pts = _to_pixels(box_corners(boxes), preset, s)
            polys = [np.round(p * (1 << shift)).astype(np.int32) for p in pts]
            cv2.polylines(img, polys, True, _PRED, 1, cv2.LINE_AA, shift)
            lines = _to_pixels(
                np.concatenate([boxes[:, None, :2], trajs[..., :2]], axis=1), preset, s
            )
            polys = [np.round(p * (1 << shift)).astype(np.int32) for p in lines]
            cv2.polylines(img, polys, False, _PRED, 1, cv2.LINE_AA, shift)
    return img
