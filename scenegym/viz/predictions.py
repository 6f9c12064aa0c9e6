"""Detections and predicted trajectories of a model against the ground truth, in the world frame.

One call logs one frame under ``world/predictions/<name>/{boxes,trajectories,orfp}`` (boxes
labelled with their score, or with their class and score in the class's colour when the
detections have classes, trajectories as strips from the current box through the waypoints,
off-road false-positive waypoints as red footprints), the ground truth under
``world/predictions/gt/{boxes,future}``, and the scalars ``metrics/<name>/{detections,orfp_rate}``.
Inputs are in the ego frame of the frame (x forward, y left, metres; boxes ``(x, y, l, w, theta)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import rerun as rr

from scenegym.geometry import frame_to_world
from scenegym.records import Detections
from scenegym.scene import ACTOR_CLASSES, CLASS_GROUPS
from scenegym.viz.palette import GT_FUTURE_COLOR, ORFP_COLOR, prediction_color
from scenegym.viz.recording import set_frame
from scenegym.viz.shapes import as_numpy, boxes3d, class_colors, class_indices, future_strips

__all__ = ["log_predictions"]

_ORFP_HEIGHT = 0.2  # [m] of the off-road footprints
_TRAJ_Z = 0.15  # [m] height of the predicted strips
_GT_FUTURE_Z = 0.12  # [m] height of the ground-truth strips


def _boxes_to_world(boxes: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Boxes ``[..., 5]`` moved from the frame of ``pose = (x, y, theta)`` into the world (f64)."""
    out = np.array(boxes, dtype=np.float64, copy=True)
    out[..., :2] = frame_to_world(out[..., :2], pose)
    out[..., 4] += float(pose[2])
    return out


def _slab(n: int, height: float) -> np.ndarray:
    """``(z_bottom, height)`` ``[n, 2]`` of boxes standing on the ground."""
    return np.tile([[0.0, height]], (n, 1))


def _actor_classes(value: Any, n: int) -> np.ndarray:
    arr = as_numpy(value).reshape(-1)
    if arr.shape != (n,) or (arr.size and (arr.min() < -1 or arr.max() >= len(ACTOR_CLASSES))):
        raise ValueError(f"gt_classes must be [{n}] indices into ACTOR_CLASSES (or -1)")
    return arr.astype(np.int64)


def log_predictions(
    rec: rr.RecordingStream,
    frame: int,
    ego_pose: Any,
    detections: Detections,
    gt_boxes: Any = None,
    gt_future: Any = None,
    orfp_flags: Any = None,
    *,
    name: str = "model",
    dt: float = 0.1,
    box_height: float = 1.6,
    score_threshold: float | None = None,
    labels: Sequence[str] | None = None,
    gt_labels: Sequence[str] | None = None,
    gt_classes: Any = None,
) -> dict[str, float]:
    """Log one frame of detections and predicted trajectories against the ground truth.

    Arrays may be numpy arrays or torch tensors (``detections`` may hold either).

    Args:
        rec: the recording.
        frame: frame index (sets the ``frame`` and ``time`` timelines).
        ego_pose: ``(x, y, theta)`` of the SDV, world frame [m, rad].
        detections: ``K`` detections, ego frame [m, rad]: ``scores [K]`` in [0, 1], ``boxes
            [K, 5]`` and ``trajectories [K, T_f, 5]`` (the boxes at t = 1..T_f), and optionally
            ``classes [K]`` (``CLASS_GROUPS`` indices): boxes then in their class's colour
            (``CLASS_COLORS`` of ``GROUP_ACTOR_CLASS``, with its ``class_ids`` in the legend of
            ``world/predictions``), labelled with it; trajectories keep the model's colour.
        gt_boxes: ``[N, 5]`` ground-truth current boxes, ego frame; non-finite rows are skipped.
        gt_future: ``[N, T_f', 5]`` ground-truth future boxes, ego frame; a non-finite waypoint
            ends its strip.
        orfp_flags: bool ``[K, T_f]``, True where the waypoint is an off-road false positive.
        name: model name; entities go under ``world/predictions/<name>``.
        dt: time step [s].
        box_height: height of the drawn boxes [m].
        score_threshold: if given, only detections with ``score >= score_threshold`` are drawn
            (and counted).
        labels: ``K`` labels of the detections (e.g. class, id and score); if None, the class
            name and score (detections with classes) or the score.
        gt_labels: ``N`` labels of the ground-truth boxes (e.g. class and id); if None, the
            class names (with ``gt_classes``) or none.
        gt_classes: int ``[N]`` ``ACTOR_CLASSES`` indices of the ground-truth boxes: their
            ``class_ids``.

    Returns:
        ``{"detections": K drawn, "orfp_rate": mean flag of those drawn (NaN without waypoints)}``.

    Raises:
        ValueError: naming the argument, for a bad ``name`` or a wrong shape.
    """
    if not isinstance(name, str) or not name or "/" in name or name == "gt":
        raise ValueError(
            f"name must be a non-empty string without '/' other than 'gt', got {name!r}"
        )
    pose = as_numpy(ego_pose).reshape(-1)
    if pose.shape != (3,):
        raise ValueError(f"ego_pose must be (x, y, theta), got shape {list(pose.shape)}")
    if not isinstance(detections, Detections):
        raise ValueError(
            f"detections must be a scenegym.records.Detections, got {type(detections).__name__}"
        )
    sc = as_numpy(detections.scores).reshape(-1)
    boxes = as_numpy(detections.boxes)
    traj = as_numpy(detections.trajectories)
    k = sc.shape[0]
    if boxes.shape != (k, 5):
        raise ValueError(f"detections.boxes must be [K={k}, 5], got {list(boxes.shape)}")
    if traj.ndim != 3 or traj.shape[0] != k or traj.shape[2] != 5:
        raise ValueError(f"detections.trajectories must be [K={k}, T_f, 5], got {list(traj.shape)}")
    t_f = traj.shape[1]
    flags = np.zeros((k, t_f), bool) if orfp_flags is None else as_numpy(orfp_flags, bool)
    if flags.shape != (k, t_f):
        raise ValueError(f"orfp_flags must be [K={k}, T_f={t_f}], got {list(flags.shape)}")
    gf = None if gt_future is None else as_numpy(gt_future)
    if gf is not None and (gf.ndim != 3 or gf.shape[2] != 5):
        raise ValueError(f"gt_future must be [N, T_f, 5], got {list(gf.shape)}")
    given = getattr(detections, "classes", None)
    cls = None if given is None else class_indices(given, k, "detections.classes")
    if labels is None:
        text = [
            f"{s:.2f}" if cls is None or cls[i] < 0 else f"{CLASS_GROUPS[cls[i]]} {s:.2f}"
            for i, s in enumerate(sc)
        ]
    else:
        text = [str(t) for t in labels]
    if len(text) != k:
        raise ValueError(f"labels must name the K={k} detections, got {len(text)}")
    if score_threshold is not None:
        keep = sc >= score_threshold
        boxes, traj, sc, flags = boxes[keep], traj[keep], sc[keep], flags[keep]
        text = [t for t, kept in zip(text, keep) if kept]
        cls = None if cls is None else cls[keep]

    set_frame(rec, frame, dt)
    base = f"world/predictions/{name}"
    color = prediction_color(name)
    wb = _boxes_to_world(boxes, pose)
    box_colors, class_ids = class_colors(cls, color)
    rec.log(
        f"{base}/boxes",
        boxes3d(
            wb, _slab(wb.shape[0], box_height), colors=box_colors, labels=text, class_ids=class_ids
        ),
    )
    wt = _boxes_to_world(traj, pose)  # [K, T_f, 5]
    centres = np.concatenate([wb[:, None, :2], wt[:, :, :2]], axis=1).transpose(1, 0, 2)
    ok = np.all(np.isfinite(centres), axis=-1)
    rec.log(
        f"{base}/trajectories", rr.LineStrips3D(future_strips(centres, ok, _TRAJ_Z), colors=[color])
    )
    off = wt[flags]
    rec.log(
        f"{base}/orfp",
        boxes3d(off, _slab(off.shape[0], _ORFP_HEIGHT), colors=[ORFP_COLOR], fill_mode="Solid"),
    )
    if gt_boxes is not None:
        gb = as_numpy(gt_boxes).reshape(-1, 5)
        finite = np.all(np.isfinite(gb), axis=-1)
        if gt_labels is not None and len(gt_labels) != gb.shape[0]:
            raise ValueError(f"gt_labels must name the {gb.shape[0]} ground-truth boxes")
        gcls = None if gt_classes is None else _actor_classes(gt_classes, gb.shape[0])
        if gt_labels is None and gcls is not None:
            gt_labels = [ACTOR_CLASSES[c] if c >= 0 else "" for c in gcls]
        gw = _boxes_to_world(gb[finite], pose)
        glabels = None if gt_labels is None else [str(t) for t, f in zip(gt_labels, finite) if f]
        gids = None if gcls is None else np.maximum(gcls[finite], 0).astype(np.uint16)
        rec.log(
            "world/predictions/gt/boxes",
            boxes3d(
                gw, _slab(gw.shape[0], box_height), colors=[GT_FUTURE_COLOR], labels=glabels,
                class_ids=gids,
            ),
        )  # fmt: skip
    if gf is not None:
        gfw = _boxes_to_world(gf, pose)[..., :2].transpose(1, 0, 2)  # [T_f', N, 2]
        ok = np.all(np.isfinite(gfw), axis=-1)
        rec.log(
            "world/predictions/gt/future",
            rr.LineStrips3D(future_strips(gfw, ok, _GT_FUTURE_Z), colors=[GT_FUTURE_COLOR]),
        )
    rate = float(flags.mean()) if flags.size else float("nan")
    rec.log(f"metrics/{name}/detections", rr.Scalars(float(boxes.shape[0])))
    rec.log(f"metrics/{name}/orfp_rate", rr.Scalars(rate))  # NaN (a gap) without waypoints
    return {"detections": float(boxes.shape[0]), "orfp_rate": rate}
