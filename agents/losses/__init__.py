"""Second-stage losses: the paper's vanilla smooth-L1 loss, the off-road upweighting baseline of
Niedoba et al., the ellipse loss (box-aware DTR) and Wang et al.'s point DTR.

Every loss returns per-waypoint values ``[N, T]``; the trainer masks, sums, normalises and weights
them (the paper's ``L = L_vanilla + lambda * L_ellipse``).
"""

from agents.losses.ellipse import (
    K_SIGMA,
    POINT_DTR_SIGMA,
    SIGMA_MIN_CELLS,
    TRUNCATION_SLACK,
    UNTRUNCATED_RADIUS,
    ellipse_loss,
    ellipse_loss_dense,
    point_dtr,
)
from agents.losses.regression import OFFROAD_WEIGHT, offroad, vanilla

__all__ = [
    "K_SIGMA",
    "OFFROAD_WEIGHT",
    "POINT_DTR_SIGMA",
    "SIGMA_MIN_CELLS",
    "TRUNCATION_SLACK",
    "UNTRUNCATED_RADIUS",
    "ellipse_loss",
    "ellipse_loss_dense",
    "offroad",
    "point_dtr",
    "vanilla",
]
