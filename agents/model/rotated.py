"""Greedy rotated non-maximum suppression, with a plain reference version.

A box is ``(x, y, l, w, theta)``. The exact rotated IoU is ``scenegym.geometry.box_iou_rotated``
(numpy or torch in, same out), re-exported here.
"""

from __future__ import annotations

import numpy as np
import torch

from scenegym.geometry import box_corners, box_iou_rotated
from scenegym.iou_kernels import nms_kernel

__all__ = ["box_iou_rotated", "nms_rotated", "nms_rotated_reference", "box_area"]


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    """Areas ``[...]`` [m^2] of boxes ``[..., 5]``."""
    return boxes[..., 2] * boxes[..., 3]


def nms_rotated(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    iou_threshold: float,
    max_keep: int | None = None,
) -> torch.Tensor:
    """Greedy rotated non-maximum suppression (compiled: :func:`scenegym.iou_kernels.nms_kernel`).

    Args:
        boxes: ``[K, 5]`` boxes.
        scores: ``[K]`` scores.
        iou_threshold: a box is suppressed by a higher-scoring kept box with IoU above this.
        max_keep: stop after this many kept boxes (the first ``max_keep`` of the full result);
            None: no limit.

    Returns:
        int64 indices ``[K']`` of the kept boxes, by decreasing score (ties: lower index first).
    """
    if max_keep is not None and max_keep < 1:
        raise ValueError(f"max_keep must be >= 1 or None, got {max_keep}")
    if boxes.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    order = scores.argsort(descending=True, stable=True)
    b = boxes[order].detach().double().cpu().numpy()
    limit = b.shape[0] if max_keep is None else int(max_keep)
    kept = nms_kernel(np.ascontiguousarray(b), float(iou_threshold), limit)
    return order[torch.from_numpy(kept).to(order.device)]


def nms_rotated_reference(
    boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float
) -> torch.Tensor:
    """Plain reference of :func:`nms_rotated` (shapely polygons, one pair at a time)."""
    from shapely.geometry import Polygon

    order = sorted(range(boxes.shape[0]), key=lambda i: (-float(scores[i]), i))
    polys = [Polygon(c) for c in box_corners(boxes.detach().double().cpu().numpy())]
    kept: list[int] = []
    for i in order:
        ok = True
        for j in kept:
            inter = polys[i].intersection(polys[j]).area
            union = polys[i].area + polys[j].area - inter
            if union > 0 and inter / union > iou_threshold:
                ok = False
                break
        if ok:
            kept.append(i)
    return torch.tensor(kept, dtype=torch.long)
