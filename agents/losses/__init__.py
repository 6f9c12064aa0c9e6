"""The losses of the learner, in one place.

* First stage (:mod:`.detection`): the sigmoid focal loss and the box regression loss.
* Second stage, per waypoint ``[N, T]``: the paper's vanilla smooth-L1 loss and the off-road
  upweighting baseline of Niedoba et al. (:mod:`.regression`), the ellipse loss (box-aware DTR,
  :mod:`.ellipse`) and Wang et al.'s point DTR (:mod:`.point_dtr`).
* :mod:`.terms` assembles them into the model's named, weighted loss terms (the paper's
  ``L = L_vanilla + lambda * L_ellipse``); :data:`SCENE_TERMS` maps each loss kind to its
  scene-compliance term.
"""

from agents.losses.detection import BOX_BETA, box_regression_loss, sigmoid_focal_loss
from agents.losses.ellipse import (
    BACKENDS,
    K_SIGMA,
    SIGMA_MIN_CELLS,
    TRUNCATION_SLACK,
    UNTRUNCATED_RADIUS,
    ellipse_loss,
    ellipse_loss_dense,
    window_cells,
)
from agents.losses.point_dtr import POINT_DTR_SIGMA, point_dtr
from agents.losses.regression import OFFROAD_WEIGHT, offroad, vanilla
from agents.losses.terms import SCENE_TERMS, detection_terms, trajectory_terms

__all__ = [
    "BACKENDS",
    "BOX_BETA",
    "K_SIGMA",
    "OFFROAD_WEIGHT",
    "POINT_DTR_SIGMA",
    "SCENE_TERMS",
    "SIGMA_MIN_CELLS",
    "TRUNCATION_SLACK",
    "UNTRUNCATED_RADIUS",
    "box_regression_loss",
    "detection_terms",
    "ellipse_loss",
    "ellipse_loss_dense",
    "offroad",
    "point_dtr",
    "sigmoid_focal_loss",
    "trajectory_terms",
    "vanilla",
    "window_cells",
]
