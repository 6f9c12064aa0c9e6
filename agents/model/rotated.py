"""Greedy rotated non-maximum suppression, with a plain reference version.

A box is ``(x, y, l, w, theta)``. The exact rotated IoU is ``scenegym.geometry.box_iou_rotated``
(numpy or torch in, same out), re-exported here.
"""

from __future__ import annotations

import torch

from scenegym.geometry import box_corners, box_iou_rotated

__all__ = ["box_iou_rotated", "nms_rotated", "nms_rotated_reference", "box_area"]


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    """Areas ``[...]`` [m^2] of boxes ``[..., 5]``."""
    return boxes[..., 2] * boxes[..., 3]


def _centre_distance_possible(boxes: torch.Tensor) -> torch.Tensor:
    """``[K, K]`` True where two boxes' circumscribed circles overlap (a cheap pre-filter)."""
    radius = 0.5 * torch.hypot(boxes[:, 2], boxes[:, 3])
    dist = torch.cdist(boxes[:, :2], boxes[:, :2])
    return dist < radius[:, None] + radius[None, :]


def nms_rotated(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy rotated non-maximum suppression.

    Args:
        boxes: ``[K, 5]`` boxes.
        scores: ``[K]`` scores.
        iou_threshold: a box is suppressed by a higher-scoring kept box with IoU above this.

    Returns:
        int64 indices ``[K']`` of the kept boxes, by decreasing score.
    """
    if boxes.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    order = scores.argsort(descending=True, stable=True)
    b = boxes[order].detach()
    near = _centre_distance_possible(b)
    iou = torch.zeros(b.shape[0], b.shape[0], dtype=torch.float64, device=b.device)
    ii, jj = torch.nonzero(torch.triu(near, diagonal=1), as_tuple=True)
    if ii.numel():
        iou[ii, jj] = box_iou_rotated(b[ii], b[jj], pairwise=False).double()
    over = (iou > iou_threshold).cpu()
    keep = torch.ones(b.shape[0], dtype=torch.bool)
    # Greedy pass in score order: a box survives unless a kept, better box overlaps it.
    for i in range(b.shape[0]):
        if keep[i]:
            keep[i + 1 :] &= ~over[i, i + 1 :]
    return order[keep.to(order.device)]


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
