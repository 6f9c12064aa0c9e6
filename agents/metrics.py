"""The paper's metrics, re-exported from :mod:`scenegym.metrics` (they need no torch)."""

from scenegym.metrics import (
    POLICIES,
    EvaluationResult,
    Evaluator,
    average_precision,
    bev_iou,
    l2,
    match_detections,
    offroad,
    orfp,
    orfp_ratios,
    recall_threshold,
)

__all__ = [
    "POLICIES",
    "offroad",
    "orfp",
    "l2",
    "orfp_ratios",
    "bev_iou",
    "match_detections",
    "average_precision",
    "recall_threshold",
    "EvaluationResult",
    "Evaluator",
]
