"""First stage: per-cell objectness and box regression, its targets and decoding (its losses
are in :mod:`agents.losses.detection`).

Box encoding at a feature cell with centre ``(cx, cy)`` and size ``s = stride * cell`` [m]:
``((x - cx) / s, (y - cy) / s, log l, log w, sin theta, cos theta)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from agents.model.rotated import nms_rotated
from scenegym.geometry import Grid

__all__ = [
    "DetectionHead",
    "feature_cell_centers",
    "build_targets",
    "encode_boxes",
    "decode_boxes",
    "detect",
]

BOX_CODE = 6  # (dx, dy, log l, log w, sin, cos)


class DetectionHead(nn.Module):
    """Per class: an objectness logit and 6 box parameters per cell (MultiXNet's per-class
    heads on a shared tower), and (optionally) a first-stage trajectory per cell.

    The first-stage trajectory (MultiXNet's stage one) is ``motion_channels = 3 T_f`` values per
    cell: ``(dx, dy, dtheta)`` per future step in the frame of the actor the cell belongs to,
    in units of the trajectory scale for ``dx, dy``; it is shared by the classes.

    Shapes: ``(B, C, H, W)`` -> logits ``(B, H, W, K)``, box codes ``(B, H, W, K, 6)``, motion
    ``(B, 3 T_f, H, W)`` (channels first: the second stage samples it like a feature map) or
    None, for ``K = num_classes``.
    """

    def __init__(
        self,
        channels: int,
        prior_prob: float = 0.01,
        motion_channels: int = 0,
        num_classes: int = 1,
    ) -> None:
        super().__init__()
        if num_classes < 1:
            raise ValueError(f"num_classes must be >= 1, got {num_classes}")
        self.num_classes = num_classes
        self.tower = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1), nn.ReLU(inplace=True)
        )
        self.cls = nn.Conv2d(channels, num_classes, 3, padding=1)
        self.box = nn.Conv2d(channels, num_classes * BOX_CODE, 3, padding=1)
        nn.init.normal_(self.cls.weight, std=0.01)
        assert self.cls.bias is not None and self.box.bias is not None
        nn.init.constant_(self.cls.bias, -math.log((1 - prior_prob) / prior_prob))
        nn.init.normal_(self.box.weight, std=0.01)
        nn.init.zeros_(self.box.bias)
        self.motion: nn.Module | None = None
        if motion_channels:
            self.motion = nn.Sequential(
                nn.Conv2d(channels, channels, 3, padding=1),
                nn.ReLU(inplace=True),
                nn.Conv2d(channels, motion_channels, 1),
            )
            last = self.motion[-1]
            assert isinstance(last, nn.Conv2d) and last.bias is not None
            nn.init.normal_(last.weight, std=1e-3)
            nn.init.zeros_(last.bias)

    def forward(
        self, feats: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        h = self.tower(feats)
        logits = self.cls(h).permute(0, 2, 3, 1)
        b, hh, ww, k = logits.shape
        codes = self.box(h).permute(0, 2, 3, 1).reshape(b, hh, ww, k, BOX_CODE)
        motion = self.motion(feats) if self.motion is not None else None
        return logits, codes, motion


def feature_cell_centers(
    grid: Grid, stride: int, shape: tuple[int, int], device: torch.device | str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Centres ``(xs [H], ys [W])`` [m] of the cells of a stride-``stride`` feature map."""
    size = stride * grid.cell
    xs = grid.x_min + (torch.arange(shape[0], device=device, dtype=torch.float32) + 0.5) * size
    ys = grid.y_min + (torch.arange(shape[1], device=device, dtype=torch.float32) + 0.5) * size
    return xs, ys


def encode_boxes(
    boxes: torch.Tensor, cx: torch.Tensor, cy: torch.Tensor, size: float
) -> torch.Tensor:
    """Boxes ``[..., 5]`` at cells with centres ``cx, cy [...]`` -> codes ``[..., 6]``."""
    return torch.stack(
        [
            (boxes[..., 0] - cx) / size,
            (boxes[..., 1] - cy) / size,
            boxes[..., 2].clamp(min=1e-3).log(),
            boxes[..., 3].clamp(min=1e-3).log(),
            boxes[..., 4].sin(),
            boxes[..., 4].cos(),
        ],
        dim=-1,
    )


def decode_boxes(
    codes: torch.Tensor, cx: torch.Tensor, cy: torch.Tensor, size: float
) -> torch.Tensor:
    """Inverse of :func:`encode_boxes`: codes ``[..., 6]`` -> boxes ``[..., 5]``."""
    return torch.stack(
        [
            cx + codes[..., 0] * size,
            cy + codes[..., 1] * size,
            codes[..., 2].clamp(-5.0, 5.0).exp(),
            codes[..., 3].clamp(-5.0, 5.0).exp(),
            torch.atan2(codes[..., 4], codes[..., 5]),
        ],
        dim=-1,
    )


@torch.no_grad()
def build_targets(
    gt_boxes: torch.Tensor, gt_valid: torch.Tensor, grid: Grid, stride: int, shape: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Assign ground-truth boxes to feature cells.

    A cell is positive for a box when its centre lies inside the box, or when it holds the box
    centre (so that thin boxes get at least one cell); a cell claimed by several boxes goes to
    the nearest centre.

    Args:
        gt_boxes: ``[B, A, 5]`` boxes in the ego frame.
        gt_valid: ``[B, A]`` bool.
        grid: the BEV grid.
        stride: feature stride.
        shape: ``(H, W)`` of the feature map.

    Returns:
        ``assigned`` int64 ``[B, H, W]`` (the box index, -1 for background) and the box codes
        ``[B, H, W, 6]`` (zeros on background).
    """
    b, a = gt_valid.shape
    h, w = shape
    device = gt_boxes.device
    xs, ys = feature_cell_centers(grid, stride, shape, device)
    cx = xs[:, None].expand(h, w).reshape(-1)
    cy = ys[None, :].expand(h, w).reshape(-1)
    boxes = torch.nan_to_num(gt_boxes.float())
    dx = cx[None, None] - boxes[..., 0:1]  # [B, A, HW]
    dy = cy[None, None] - boxes[..., 1:2]
    c, s = boxes[..., 4:5].cos(), boxes[..., 4:5].sin()
    u = c * dx + s * dy
    v = -s * dx + c * dy
    inside = (u.abs() <= boxes[..., 2:3] / 2) & (v.abs() <= boxes[..., 3:4] / 2)
    size = stride * grid.cell
    ci = torch.floor((boxes[..., 0] - grid.x_min) / size).long()
    cj = torch.floor((boxes[..., 1] - grid.y_min) / size).long()
    in_map = (ci >= 0) & (ci < h) & (cj >= 0) & (cj < w)
    centre_cell = (ci * w + cj).clamp(0, h * w - 1)
    inside.scatter_(
        2, centre_cell[..., None], (in_map[..., None]) | inside.gather(2, centre_cell[..., None])
    )
    inside &= gt_valid[..., None]
    dist = dx * dx + dy * dy
    dist = torch.where(inside, dist, torch.full_like(dist, float("inf")))
    best_d, best = dist.min(dim=1)  # [B, HW]
    assigned = torch.where(torch.isfinite(best_d), best, torch.full_like(best, -1))
    matched = boxes.gather(1, best.clamp(min=0)[..., None].expand(b, h * w, 5))
    codes = encode_boxes(matched, cx[None], cy[None], size)
    codes = torch.where((assigned >= 0)[..., None], codes, torch.zeros_like(codes))
    return assigned.reshape(b, h, w), codes.reshape(b, h, w, BOX_CODE)


def _per_class(logits: torch.Tensor, codes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Single-class ``[B, H, W]`` / ``[B, H, W, 6]`` outputs as ``K = 1`` per-class outputs."""
    if logits.dim() == 3:
        logits = logits[..., None]
    if codes.dim() == 4:
        codes = codes[..., None, :]
    if logits.dim() != 4 or codes.shape != logits.shape + (BOX_CODE,):
        raise ValueError(
            f"logits must be [B, H, W, K] and codes [B, H, W, K, {BOX_CODE}], got "
            f"{tuple(logits.shape)} and {tuple(codes.shape)}"
        )
    return logits, codes


@torch.no_grad()
def detect(
    logits: torch.Tensor,
    codes: torch.Tensor,
    grid: Grid,
    stride: int,
    *,
    score_threshold: float,
    pre_nms_top_k: int,
    nms_iou: float,
    max_detections: int,
) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Decode the first-stage outputs into detections, class by class (class-aware NMS).

    Args:
        logits: ``[B, H, W, K]`` per-class objectness logits (``[B, H, W]``: one class).
        codes: ``[B, H, W, K, 6]`` per-class box codes (``[B, H, W, 6]``: one class).

    Returns:
        Per sample ``(scores [D], boxes [D, 5], labels [D])`` by decreasing score: each class's
        ``pre_nms_top_k`` best cells above ``score_threshold``, rotated NMS within the class,
        then the ``max_detections`` best of all classes. ``labels`` index the model's classes.
    """
    logits, codes = _per_class(logits, codes)
    b, h, w, n_cls = logits.shape
    xs, ys = feature_cell_centers(grid, stride, (h, w), logits.device)
    cx = xs[:, None].expand(h, w).reshape(-1)
    cy = ys[None, :].expand(h, w).reshape(-1)
    size = stride * grid.cell
    out = []
    for i in range(b):
        all_s, all_b, all_l = [], [], []
        for k in range(n_cls):
            scores = torch.sigmoid(logits[i, ..., k].float()).reshape(-1)
            top_s, top_i = scores.topk(min(pre_nms_top_k, scores.numel()))
            keep = top_s > score_threshold
            top_s, top_i = top_s[keep], top_i[keep]
            boxes = decode_boxes(
                codes[i, :, :, k].float().reshape(-1, BOX_CODE)[top_i], cx[top_i], cy[top_i], size
            )
            kept = nms_rotated(boxes, top_s, nms_iou, max_keep=max_detections)
            all_s.append(top_s[kept])
            all_b.append(boxes[kept])
            all_l.append(torch.full((kept.numel(),), k, dtype=torch.long, device=logits.device))
        scores, boxes, labels = torch.cat(all_s), torch.cat(all_b), torch.cat(all_l)
        order = torch.argsort(scores, descending=True, stable=True)[:max_detections]
        out.append((scores[order], boxes[order], labels[order]))
    return out
