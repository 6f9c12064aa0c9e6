"""Waypoint regression losses: the paper's eq. 1 (``vanilla``) and the off-road upweighting of
Niedoba et al. (``offroad``), as the paper configures it."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from agents import metrics
from scenegym.geometry import Grid

__all__ = ["OFFROAD_WEIGHT", "vanilla", "offroad"]

OFFROAD_WEIGHT = 5.0
"""Factor on the x and y terms of off-road false-positive waypoints (Niedoba et al.)."""


def _check(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor | None, name: str):
    if not isinstance(pred, torch.Tensor) or pred.dim() != 3 or pred.shape[-1] != 5:
        shape = tuple(pred.shape) if isinstance(pred, torch.Tensor) else type(pred).__name__
        raise ValueError(f"{name}: pred must be a tensor [N, T, 5], got {shape}")
    if not isinstance(gt, torch.Tensor) or tuple(gt.shape) != tuple(pred.shape):
        shape = tuple(gt.shape) if isinstance(gt, torch.Tensor) else type(gt).__name__
        raise ValueError(f"{name}: gt must have the shape of pred {tuple(pred.shape)}, got {shape}")
    finite = torch.isfinite(gt).all(dim=-1)
    if valid is None:
        mask = finite
    else:
        if not isinstance(valid, torch.Tensor) or tuple(valid.shape) != tuple(pred.shape[:2]):
            shape = tuple(valid.shape) if isinstance(valid, torch.Tensor) else valid
            raise ValueError(
                f"{name}: valid must be a bool tensor [N, T]={list(pred.shape[:2])}, got {shape!r}"
            )
        mask = valid.to(device=pred.device, dtype=torch.bool) & finite
    # Invalid ground truth (often NaN) is replaced so that neither values nor gradients see it.
    gt = torch.where(mask[..., None], gt.to(pred.dtype), pred.detach())
    return gt, mask


def _terms(pred: torch.Tensor, gt: torch.Tensor, beta: float) -> torch.Tensor:
    """Smooth-L1 terms ``[N, T, 6]``: x, y, l, w, sin(theta), cos(theta)."""
    p = torch.cat([pred[..., :4], torch.sin(pred[..., 4:5]), torch.cos(pred[..., 4:5])], dim=-1)
    g = torch.cat([gt[..., :4], torch.sin(gt[..., 4:5]), torch.cos(gt[..., 4:5])], dim=-1)
    return F.smooth_l1_loss(p, g, reduction="none", beta=beta)


def vanilla(
    pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor | None = None, *, beta: float = 1.0
) -> torch.Tensor:
    """The paper's eq. 1 per waypoint: smooth-L1 on x, y, l, w, sin(theta), cos(theta), summed.

    Args:
        pred: ``[N, T, 5]`` predicted waypoints of the true-positive actors ``(x, y, l, w, theta)``.
        gt: ``[N, T, 5]`` their ground truth (NaN allowed where invalid).
        valid: ``[N, T]`` bool; None: where ``gt`` is finite. Invalid waypoints give 0.
        beta: smooth-L1 transition point [m].

    Returns:
        ``[N, T]`` loss per waypoint (sum the valid ones for the paper's total).
    """
    if not beta > 0:
        raise ValueError(f"vanilla: beta must be positive, got {beta!r}")
    gt, mask = _check(pred, gt, valid, "vanilla")
    return _terms(pred, gt, beta).sum(-1) * mask.to(pred.dtype)


def offroad(
    pred: torch.Tensor,
    gt: torch.Tensor,
    drivable: torch.Tensor,
    grid: Grid,
    valid: torch.Tensor | None = None,
    *,
    weight: float = OFFROAD_WEIGHT,
    policy: str = "center",
    batch_index: torch.Tensor | None = None,
    beta: float = 1.0,
) -> torch.Tensor:
    """Niedoba et al.'s scene-compliant loss as the paper configures it.

    :func:`vanilla`, with the x and y terms of off-road false-positive waypoints (predicted
    off-road while the ground truth is in-road, :func:`agents.metrics.orfp`) multiplied by
    ``weight``. The flags carry no gradient.

    Args:
        pred: ``[N, T, 5]`` predicted waypoints.
        gt: ``[N, T, 5]`` ground truth.
        drivable: ``[n_x, n_y]`` or ``[B, n_x, n_y]`` drivable mask.
        grid: the BEV grid of ``drivable``.
        valid: ``[N, T]`` bool; None: where ``gt`` is finite.
        weight: upweighting factor (5 in the paper), non-negative.
        policy: off-road policy of the flags, ``"center"`` (a point actor, as in Niedoba et al.)
            or ``"box"``.
        batch_index: ``[N]`` int, each actor's sample when ``drivable`` is ``[B, n_x, n_y]``.
        beta: smooth-L1 transition point [m].

    Returns:
        ``[N, T]`` loss per waypoint.
    """
    if not weight >= 0:
        raise ValueError(f"offroad: weight must be non-negative, got {weight!r}")
    if not beta > 0:
        raise ValueError(f"offroad: beta must be positive, got {beta!r}")
    gt, mask = _check(pred, gt, valid, "offroad")
    gt_eval = torch.where(mask[..., None], gt, torch.full_like(gt, float("nan")))
    flags = metrics.orfp(
        pred.detach(), gt_eval.detach(), drivable, grid, policy=policy, batch_index=batch_index
    )
    flags = flags.to(device=pred.device, dtype=pred.dtype)
    terms = _terms(pred, gt, beta)
    scale = torch.ones_like(terms)
    scale[..., :2] = 1.0 + (weight - 1.0) * flags[..., None]
    return (terms * scale).sum(-1) * mask.to(pred.dtype)
