"""The named loss terms of the model: the first-stage detection terms and the second-stage
trajectory terms (the vanilla loss plus lambda times a scene-compliance term).

The scene-compliance term of each loss kind comes from one registry, :data:`SCENE_TERMS`.
Every trajectory term is a mean over the valid waypoints of the batch (the paper sums over
actors and steps; a mean keeps lambda meaning the same ratio whatever the batch size).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import torch
import torch.nn.functional as F

from agents.config import LossConfig, truncation_value
from agents.losses.detection import box_regression_loss, sigmoid_focal_loss
from agents.losses.ellipse import ellipse_loss
from agents.losses.point_dtr import point_dtr
from agents.losses.regression import offroad, vanilla
from scenegym.geometry import Grid

__all__ = ["SCENE_TERMS", "SceneTerm", "TrajectoryBatch", "detection_terms", "trajectory_terms"]


@dataclasses.dataclass(frozen=True)
class TrajectoryBatch:
    """The second-stage predictions of a batch and what their losses compare them with."""

    pred: torch.Tensor
    """``[N, T, 5]`` predicted waypoints (ego frame)."""
    gt: torch.Tensor
    """``[N, T, 5]`` ground-truth waypoints."""
    valid: torch.Tensor
    """bool ``[N, T]`` where the ground truth exists."""
    gt_inside: torch.Tensor
    """``[N, T]`` the paper's I* (1 where the ground-truth box is on the road)."""
    drivable: torch.Tensor
    """``[B, n_x, n_y]`` drivable masks."""
    batch_index: torch.Tensor
    """int64 ``[N]`` sample of each actor."""
    grid: Grid
    """The BEV grid of ``drivable``."""


SceneTerm = Callable[[TrajectoryBatch, LossConfig, torch.Tensor], torch.Tensor]
"""``term(batch, loss, base)``: the weighted scene-compliance term (a scalar); ``base`` is the
per-waypoint vanilla loss ``[N, T]``."""


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(values.dtype)
    return (values * m).sum() / m.sum().clamp(min=1.0)


def _offroad_term(b: TrajectoryBatch, loss: LossConfig, base: torch.Tensor) -> torch.Tensor:
    """Niedoba et al.: the x, y terms of off-road false-positive waypoints upweighted by lambda;
    reported as the extra part beyond the vanilla loss."""
    up = offroad(
        b.pred, b.gt, b.drivable, b.grid, b.valid, weight=loss.lam_effective,
        batch_index=b.batch_index,
    )  # fmt: skip
    return _masked_mean(up - base, b.valid)


def _ellipse_term(b: TrajectoryBatch, loss: LossConfig, base: torch.Tensor) -> torch.Tensor:
    """lambda times the ellipse loss (Cui et al.)."""
    e = ellipse_loss(
        b.pred,
        b.drivable,
        b.grid,
        truncation=truncation_value(loss.truncation),
        gt_inside=b.gt_inside,
        batch_index=b.batch_index,
    )
    return loss.lam_effective * _masked_mean(e, b.valid)


def _point_dtr_term(b: TrajectoryBatch, loss: LossConfig, base: torch.Tensor) -> torch.Tensor:
    """lambda times the point DTR loss (Wang et al.)."""
    p = point_dtr(b.pred, b.drivable, b.grid, gt_inside=b.gt_inside, batch_index=b.batch_index)
    return loss.lam_effective * _masked_mean(p, b.valid)


SCENE_TERMS: dict[str, SceneTerm | None] = {
    "vanilla": None,
    "offroad": _offroad_term,
    "ellipse": _ellipse_term,
    "point_dtr": _point_dtr_term,
}
"""The scene-compliance term of each loss kind (:data:`agents.config.LOSS_KINDS`), added to the
vanilla loss under the kind's name; ``vanilla`` adds none."""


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
        loss: which scene-compliance term, its lambda and truncation.

    Returns:
        ``{"trajectory": vanilla}`` plus, for ``offroad``, ``ellipse`` and ``point_dtr``, the
        weighted extra term under that name.
    """
    scene = SCENE_TERMS[loss.kind]
    valid = valid.bool()
    if pred.shape[0] == 0:
        zero = pred.sum() * 0.0
        terms = {"trajectory": zero}
        if scene is not None:
            terms[loss.kind] = zero
        return terms
    base = vanilla(pred, gt, valid)  # [N, T]
    terms = {"trajectory": _masked_mean(base, valid)}
    if scene is not None:
        batch = TrajectoryBatch(pred, gt, valid, gt_inside, drivable, batch_index, grid)
        terms[loss.kind] = scene(batch, loss, base)
    return terms


def detection_terms(
    logits: torch.Tensor,
    codes: torch.Tensor,
    assigned: torch.Tensor,
    target_codes: torch.Tensor,
    *,
    focal_alpha: float,
    focal_gamma: float,
    box_weight: float,
    cell_classes: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Named, weighted first-stage loss terms, each normalised by the number of positive cells.

    Args:
        logits: ``[B, H, W, K]`` per-class objectness logits (``[B, H, W]``: one class).
        codes: ``[B, H, W, K, 6]`` per-class box codes (``[B, H, W, 6]``: one class).
        assigned: int64 ``[B, H, W]`` the ground-truth box of each cell, -1 for background.
        target_codes: ``[B, H, W, 6]`` the box codes of the assigned boxes.
        focal_alpha, focal_gamma: the focal loss's alpha and gamma.
        box_weight: weight of the box regression term.
        cell_classes: int64 ``[B, H, W]`` the class (``0..K-1``) of each positive cell's box;
            None: class 0.

    Returns:
        ``{"detection": focal loss over every class's logit (a positive cell is positive for its
        box's class only), "box": box_weight * box regression loss of that class's codes}``.
    """
    if logits.dim() == 3:
        logits, codes = logits[..., None], codes[..., None, :]
    pos = assigned >= 0
    n_pos = pos.sum().clamp(min=1).float()
    cls = torch.zeros_like(assigned) if cell_classes is None else cell_classes.long()
    cls = torch.where(pos, cls, torch.zeros_like(cls))
    target = F.one_hot(cls, logits.shape[-1]).to(logits.dtype) * pos[..., None].to(logits.dtype)
    focal = sigmoid_focal_loss(logits, target, focal_alpha, focal_gamma).sum() / n_pos
    chosen = codes.gather(3, cls[..., None, None].expand(*cls.shape, 1, codes.shape[-1]))[..., 0, :]
    box = box_regression_loss(chosen[pos], target_codes[pos]) / n_pos
    return {"detection": focal, "box": box_weight * box}
