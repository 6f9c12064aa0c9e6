"""First-stage losses: the sigmoid focal loss on the objectness logits and the smooth-L1 box
regression loss on the positive cells."""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["BOX_BETA", "box_regression_loss", "sigmoid_focal_loss"]

BOX_BETA = 1.0 / 9
"""Smooth-L1 transition point of the box regression loss (in box-code units)."""


def sigmoid_focal_loss(
    logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> torch.Tensor:
    """Element-wise sigmoid focal loss (Lin et al.), same shape as ``logits``.

    Args:
        logits: objectness logits, any shape.
        targets: 0/1 targets, the shape of ``logits``.
        alpha: weight of the positive class in ``[0, 1]``; negative: no class weighting.
        gamma: focusing exponent.
    """
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    loss = ce * (1 - p_t) ** gamma
    if alpha >= 0:
        loss = loss * (alpha * targets + (1 - alpha) * (1 - targets))
    return loss


def box_regression_loss(
    codes: torch.Tensor, targets: torch.Tensor, *, beta: float = BOX_BETA
) -> torch.Tensor:
    """Summed smooth-L1 loss between predicted and target box codes ``[K, 6]`` (a scalar)."""
    return F.smooth_l1_loss(codes, targets, beta=beta, reduction="sum")
