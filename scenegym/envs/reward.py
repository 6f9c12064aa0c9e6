"""Scoring an action of ``ScenePredictionEnv`` against the ground truth of its frame."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from scenegym.geometry import Grid
from scenegym.metrics import l2, match_detections, orfp
from scenegym.records import Detections, Targets
from scenegym.scene import CLASS_GROUPS, class_group

__all__ = ["RewardConfig", "check_action", "score_action"]


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """How an action is scored.

    The reward of a step is::

        reward = -( l2_term + orfp_weight * orfp_term + fp_weight * fp_term )

        l2_term   = mean over ground-truth actors a of  min(l2_a, l2_cap) / l2_cap,
                    l2_a = mean centre error [m] over a's valid future waypoints of the detection
                    matched to a, and l2_a = l2_cap for an actor no detection matched
        orfp_term = BoxORFP rate: the fraction of the matched detections' valid future waypoints
                    that are off-road while their ground truth is in-road (scenegym.metrics.orfp)
        fp_term   = kept detections matched to no actor / max_detections

    so it lies in ``[-(1 + orfp_weight + fp_weight), 0]`` and is 0 for a perfect action. A frame
    without ground-truth actors has ``l2_term = 0``. Detections with ``score >= score_threshold``
    are kept and matched greedily by score at BEV IoU >= ``iou_threshold``
    (scenegym.metrics.match_detections). An action that gives each detection a class
    (``scenegym.scene.CLASS_GROUPS``: vehicle, pedestrian, cyclist) matches it only to ground
    truth of that group (a vehicle to any vehicle kind), as MultiXNet's per-class evaluation;
    one without classes is matched whatever the classes.

    Attributes:
        score_threshold: detections below it are ignored.
        iou_threshold: minimum BEV IoU of a match.
        l2_cap: l2 error at which an actor counts as missed [m].
        orfp_weight: weight of the ORFP term.
        fp_weight: weight of the false-positive term.
    """

    score_threshold: float = 0.5
    iou_threshold: float = 0.5
    l2_cap: float = 10.0
    orfp_weight: float = 1.0
    fp_weight: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"score_threshold must be in [0, 1], got {self.score_threshold}")
        if not 0.0 < self.iou_threshold <= 1.0:
            raise ValueError(f"iou_threshold must be in (0, 1], got {self.iou_threshold}")
        if not (math.isfinite(self.l2_cap) and self.l2_cap > 0):
            raise ValueError(f"l2_cap must be positive [m], got {self.l2_cap}")
        for name in ("orfp_weight", "fp_weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be non-negative, got {value}")


def check_action(action: Any, k: int, t_future: int) -> Detections:
    """Validate an action and return it as float32 :class:`Detections`.

    The action is a dict of arrays of real numbers (numpy arrays of any integer or float dtype,
    nested lists, torch tensors), cast to float32, and optionally ``classes [K]``: each
    detection's class as an integer index into ``scenegym.scene.CLASS_GROUPS``
    (``Detections.from_action``).

    Raises:
        ValueError: naming the field, for a missing/extra key, non-numeric values, a wrong
            shape, a NaN/inf value or a class outside ``CLASS_GROUPS``.
    """
    return Detections.from_action(action, k, t_future)


def _matched_slots(k: int, det_idx: np.ndarray, gt_idx: np.ndarray) -> np.ndarray:
    out = np.full(k, -1, np.int64)
    out[det_idx] = gt_idx
    return out


def _match(
    det: np.ndarray,
    scores: np.ndarray,
    gt: np.ndarray,
    det_group: np.ndarray | None,
    gt_group: np.ndarray,
    iou_threshold: float,
) -> np.ndarray:
    """``match_detections``, within each class group when ``det_group`` is given."""
    if det_group is None:
        return match_detections(det, scores, gt, iou_threshold=iou_threshold)
    # Greedy matching by score with the IoU across groups set to 0 is the greedy matching of
    # each group on its own: a detection only ever competes for its group's ground truth.
    match = np.full(det.shape[0], -1, np.int64)
    for g in range(len(CLASS_GROUPS)):
        d, t = np.flatnonzero(det_group == g), np.flatnonzero(gt_group == g)
        if d.size and t.size:
            m = match_detections(det[d], scores[d], gt[t], iou_threshold=iou_threshold)
            match[d] = np.where(m >= 0, t[np.maximum(m, 0)], -1)
    return match


def score_action(
    action: Detections,
    targets: Targets,
    drivable: np.ndarray,
    grid: Grid,
    config: RewardConfig,
) -> tuple[float, dict[str, Any]]:
    """Reward and metrics of validated detections against the targets of the same frame.

    Class-aware where ``action.classes`` is given (see ``RewardConfig``).

    Returns:
        ``(reward, metrics)``; metrics hold plain floats/ints/bools (no NaN: a metric without
        support is 0 with its ``*_valid`` flag False), plus ``orfp_flags`` bool ``[K, T_f]``
        (BoxORFP per waypoint of each matched detection; False elsewhere), ``matched_gt``
        int64 ``[K]`` (the ground-truth slot each detection matched, -1 for none), ``classes``
        int64 ``[K]`` (each detection's ``CLASS_GROUPS`` index, -1 for an action without
        classes) and, per ``CLASS_GROUPS`` name ``c``, ``n_gt_<c>``, ``n_matched_<c>`` (its
        ground truth matched) and ``recall_<c>``.
    """
    k = action.scores.shape[0]
    keep = np.flatnonzero(action.scores >= config.score_threshold)
    gt_index = np.flatnonzero(targets.valid)
    gt_boxes = targets.boxes[gt_index].astype(np.float64)
    gt_group = class_group(np.asarray(targets.classes)[gt_index])
    det = action.boxes[keep].astype(np.float64)
    classes = None if action.classes is None else np.asarray(action.classes, np.int64)
    det_group = None if classes is None else classes[keep]
    match = _match(det, action.scores[keep], gt_boxes, det_group, gt_group, config.iou_threshold)
    matched = np.flatnonzero(match >= 0)
    det_idx = keep[matched]
    gt_idx = gt_index[match[matched]]
    n_gt, n_kept, n_match = len(gt_index), len(keep), len(matched)
    metrics: dict[str, Any] = {
        "n_gt": int(n_gt),
        "n_detections": int(n_kept),
        "n_matched": int(n_match),
        "n_false_positives": int(n_kept - n_match),
        "recall": float(n_match / n_gt) if n_gt else 0.0,
        "precision": float(n_match / n_kept) if n_kept else 0.0,
    }
    hit_group = gt_group[match[matched]]
    for g, name in enumerate(CLASS_GROUPS):
        n_g, m_g = int((gt_group == g).sum()), int((hit_group == g).sum())
        metrics[f"n_gt_{name}"] = n_g
        metrics[f"n_matched_{name}"] = m_g
        metrics[f"recall_{name}"] = float(m_g / n_g) if n_g else 0.0
    metrics["classes"] = (
        np.full(k, -1, np.int64) if classes is None else np.asarray(classes, np.int64).copy()
    )
    pred = action.trajectories[det_idx].astype(np.float64)  # [n, T_f, 5]
    gt = targets.future[gt_idx].astype(np.float64)
    valid = targets.future_valid[gt_idx]
    t_f = pred.shape[1]
    horizon = min(30, t_f)
    per_actor = np.full(n_gt, config.l2_cap)
    l2_avg = l2_at = 0.0
    l2_valid = bool(valid.any())
    orfp_box = 0.0
    orfp_flags = np.zeros((k, t_f), np.bool_)
    if n_match:
        err = np.linalg.norm(pred[..., :2] - gt[..., :2], axis=-1)
        counts = valid.sum(axis=1)
        mean_err = np.where(
            counts > 0, (err * valid).sum(axis=1) / np.maximum(counts, 1), config.l2_cap
        )
        pos = np.searchsorted(gt_index, gt_idx)
        per_actor[pos] = np.minimum(mean_err, config.l2_cap)
        if l2_valid:
            avg, at = l2(pred, gt, valid, horizon=horizon)
            l2_avg = avg
            l2_at = at if math.isfinite(at) else 0.0
        gt_nan = np.where(valid[..., None], gt, np.nan)
        flags = np.asarray(orfp(pred, gt_nan, drivable, grid, policy="box")) & valid
        orfp_box = float(flags.sum() / max(valid.sum(), 1))
        orfp_flags[det_idx] = flags
    l2_term = float(per_actor.mean()) / config.l2_cap if n_gt else 0.0
    fp_term = (n_kept - n_match) / max(k, 1)
    reward = -(l2_term + config.orfp_weight * orfp_box + config.fp_weight * fp_term)
    metrics.update(
        {
            "l2": float(l2_avg),
            "l2_3s": float(l2_at),
            "l2_valid": l2_valid,
            "orfp_box": orfp_box,
            "l2_term": l2_term,
            "fp_term": float(fp_term),
            "reward": float(reward),
            "orfp_flags": orfp_flags,
            "matched_gt": _matched_slots(k, det_idx, gt_idx),
        }
    )
    return float(reward), metrics
