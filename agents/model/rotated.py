"""Rotated boxes: vectorized exact IoU and greedy rotated NMS, with plain reference versions.

A box is ``(x, y, l, w, theta)`` (DESIGN.md section 3). The intersection of two rectangles is a
convex polygon whose vertices are among the corners of either box that lie inside the other
and the pairwise edge intersections (at most 24 candidates); its area is the shoelace area of
the candidates sorted by angle around their mean.
"""

from __future__ import annotations

import torch

from scenegym.geometry import box_corners

__all__ = ["box_iou_rotated", "nms_rotated", "nms_rotated_reference", "box_area"]

_EPS = 1e-9


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    """Areas ``[...]`` [m^2] of boxes ``[..., 5]``."""
    return boxes[..., 2] * boxes[..., 3]


def _inside(points: torch.Tensor, corners: torch.Tensor) -> torch.Tensor:
    """Whether ``points [..., P, 2]`` lie inside the convex CCW quads ``corners [..., 4, 2]``."""
    a = corners  # [..., 4, 2]
    b = torch.roll(corners, -1, dims=-2)
    edge = b - a  # [..., 4, 2]
    rel = points[..., :, None, :] - a[..., None, :, :]  # [..., P, 4, 2]
    cross = edge[..., None, :, 0] * rel[..., 1] - edge[..., None, :, 1] * rel[..., 0]
    return (cross >= -1e-6).all(dim=-1)


def _intersection_area(ca: torch.Tensor, cb: torch.Tensor) -> torch.Tensor:
    """Areas ``[...]`` of the intersection of convex CCW quads ``ca, cb [..., 4, 2]``."""
    # Corners of one box inside the other.
    in_a = _inside(cb, ca)  # [..., 4] corners of b inside a
    in_b = _inside(ca, cb)  # [..., 4] corners of a inside b
    # Edge-edge intersections: a_i + s (a_{i+1} - a_i) = b_j + u (b_{j+1} - b_j), s, u in [0, 1].
    p = ca[..., :, None, :]
    r = (torch.roll(ca, -1, dims=-2) - ca)[..., :, None, :]
    q = cb[..., None, :, :]
    s_ = (torch.roll(cb, -1, dims=-2) - cb)[..., None, :, :]
    denom = r[..., 0] * s_[..., 1] - r[..., 1] * s_[..., 0]  # [..., 4, 4]
    qp = q - p
    safe = torch.where(denom.abs() < _EPS, torch.ones_like(denom), denom)
    t = (qp[..., 0] * s_[..., 1] - qp[..., 1] * s_[..., 0]) / safe
    u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / safe
    hit = (denom.abs() >= _EPS) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    cross_pts = p + t[..., None] * r  # [..., 4, 4, 2]
    shape = ca.shape[:-2]
    pts = torch.cat([ca, cb, cross_pts.reshape(*shape, 16, 2)], dim=-2)  # [..., 24, 2]
    mask = torch.cat([in_b, in_a, hit.reshape(*shape, 16)], dim=-1)  # [..., 24]
    count = mask.sum(-1)
    w = mask.to(pts.dtype)
    center = (pts * w[..., None]).sum(-2) / count.clamp(min=1)[..., None].to(pts.dtype)
    rel = pts - center[..., None, :]
    angle = torch.atan2(rel[..., 1], rel[..., 0])
    # Invalid candidates sort last; they are then replaced by the first valid vertex, which
    # adds zero-area slivers to the shoelace sum.
    angle = torch.where(mask, angle, torch.full_like(angle, 10.0))
    order = angle.argsort(dim=-1)
    sorted_pts = torch.gather(rel, -2, order[..., None].expand(*order.shape, 2))
    sorted_mask = torch.gather(mask, -1, order)
    first = sorted_pts[..., :1, :].expand_as(sorted_pts)
    sorted_pts = torch.where(sorted_mask[..., None], sorted_pts, first)
    nxt = torch.roll(sorted_pts, -1, dims=-2)
    area = 0.5 * (sorted_pts[..., 0] * nxt[..., 1] - sorted_pts[..., 1] * nxt[..., 0]).sum(-1)
    return torch.where(count >= 3, area.abs(), torch.zeros_like(area))


def box_iou_rotated(a: torch.Tensor, b: torch.Tensor, *, pairwise: bool = True) -> torch.Tensor:
    """Exact IoU of rotated boxes.

    Args:
        a: ``[N, 5]`` boxes ``(x, y, l, w, theta)``.
        b: ``[M, 5]`` boxes.
        pairwise: True for the ``[N, M]`` matrix; False for the ``[N]`` IoU of aligned pairs
            (``N == M``).

    Returns:
        IoU in [0, 1], ``[N, M]`` (or ``[N]``), in the dtype of ``a`` (computed in float64).
    """
    if a.shape[-1] != 5 or b.shape[-1] != 5 or a.dim() != 2 or b.dim() != 2:
        raise ValueError(
            f"a and b must be [N, 5] and [M, 5], got {tuple(a.shape)}, {tuple(b.shape)}"
        )
    da, db = a.double(), b.double()
    if pairwise:
        n, m = da.shape[0], db.shape[0]
        if n == 0 or m == 0:
            return a.new_zeros((n, m))
        ca = box_corners(da)[:, None].expand(n, m, 4, 2)
        cb = box_corners(db)[None, :].expand(n, m, 4, 2)
        area_a = box_area(da)[:, None]
        area_b = box_area(db)[None, :]
    else:
        if da.shape[0] != db.shape[0]:
            raise ValueError(f"pairwise=False needs N == M, got {da.shape[0]} and {db.shape[0]}")
        ca, cb = box_corners(da), box_corners(db)
        area_a, area_b = box_area(da), box_area(db)
    inter = _intersection_area(ca, cb)
    union = (area_a + area_b - inter).clamp(min=_EPS)
    return (inter / union).clamp(0.0, 1.0).to(a.dtype)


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
