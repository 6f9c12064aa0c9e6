"""Second-stage objective: the vanilla trajectory loss plus lambda times a scene-compliance term.

The loss functions themselves live in :mod:`agents.losses`; this module only selects, masks and
normalises them. Every term is a mean over the valid waypoints of the batch (the paper sums over
actors and steps; a mean keeps lambda meaning the same ratio whatever the batch size).
"""

from __future__ import annotations

import torch

from agents.config import LossConfig, truncation_value
from scenegym.geometry import Grid

__all__ = ["trajectory_terms"]


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(values.dtype)
    return (values * m).sum() / m.sum().clamp(min=1.0)


def trajectory_terms(
    pred: torch.Tensor,
    gt: torch.Tensor,
    valid: torch.Tensor,
    gt_inside: torch.Tensor,
    drivable: torch.Tensor,
    batch_index: torch.Tensor,
    grid: Grid,
    loss: LossConfig,
) -> dict[str, torch.Tensor]:
    """Named, weighted second-stage loss terms.

    Args:
        pred: ``[N, T, 5]`` predicted waypoints (ego frame).
        gt: ``[N, T, 5]`` ground-truth waypoints.
        valid: bool ``[N, T]`` where the ground truth exists.
        gt_inside: ``[N, T]`` the paper's I* (1 where the ground-truth box is on the road).
        drivable: ``[B, n_x, n_y]`` drivable masks.
        batch_index: int64 ``[N]`` sample of each actor.
        grid: the BEV grid.
        loss: which scene-compliance term, its weight and truncation.

    Returns:
        ``{"trajectory": vanilla}`` plus, for ``offroad``, ``ellipse`` and ``point_dtr``, the
        weighted extra term under that name.
    """
    from agents import losses

    valid = valid.bool()
    lam = loss.weight
    if pred.shape[0] == 0:
        zero = pred.sum() * 0.0
        terms = {"trajectory": zero}
        if loss.kind != "vanilla":
            terms[loss.kind] = zero
        return terms
    base = losses.vanilla(pred, gt, valid)  # [N, T]
    terms = {"trajectory": _masked_mean(base, valid)}
    if loss.kind == "offroad":
        # Niedoba et al.: x, y terms of off-road false-positive waypoints upweighted by lambda;
        # reported as the extra part beyond the vanilla loss.
        up = losses.offroad(pred, gt, drivable, grid, valid, weight=lam, batch_index=batch_index)
        terms["offroad"] = _masked_mean(up - base, valid)
    elif loss.kind == "ellipse":
        e = losses.ellipse_loss(
            pred,
            drivable,
            grid,
            truncation=truncation_value(loss.truncation),
            gt_inside=gt_inside,
            batch_index=batch_index,
        )
        terms["ellipse"] = lam * _masked_mean(e, valid)
    elif loss.kind == "point_dtr":
        p = losses.point_dtr(pred, drivable, grid, gt_inside=gt_inside, batch_index=batch_index)
        terms["point_dtr"] = lam * _masked_mean(p, valid)
    return terms
