"""``agents evaluate``: score a checkpoint on a dataset split.

Detection AP at BEV IoU 0.5; the score threshold at which the model reaches 0.8 recall; and, on
the true positives at that threshold, l2 Avg and @3s, CtrORFP and BoxORFP Avg and @3s (the
paper's protocol) with the vector-map compliance metrics (DAC, off-road trajectories, distance to
the road edge), beside the constant-velocity and constant-turn-rate baselines from the true track
on the same actors, the ``moving`` subset and the oracle (the second stage on the ground-truth
boxes): :class:`scenegym.evaluation.Evaluator`. Prints a table and writes a JSON file. A model
that never reaches 0.8 recall is reported as such, without prediction metrics.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
import types
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from agents.model import FirstStageSource, MultiXNet
from agents.train import build_model, config_from_dict, load_checkpoint, open_dataset
from scenegym import cli_support
from scenegym.compliance import VectorMap
from scenegym.evaluation import FROM_DETECTION, METRICS, Evaluator
from scenegym.metrics import match_detections, orfp
from scenegym.presets import get_preset
from scenegym.progress import progress as progress_bar
from scenegym.records import Detections
from scenegym.scene import ACTOR_CLASSES, CLASS_GROUPS, class_group
from scenegym.viz import (
    Recording,
    default_blueprint,
    log_bev,
    log_frame,
    log_predictions,
    log_scene_static,
    new_recording,
    set_frame,
)
from scenegym.viz.bev import log_bev_predictions
from scenegym.viz.recording import prediction_plots, scene_plots

__all__ = [
    "EvalConfig",
    "METRIC_KEYS",
    "PredictionReplay",
    "evaluate",
    "evaluate_model",
    "format_table",
    "main",
    "write_prediction_replay",
]

#: The metrics of the paper's tables, in order, with their display names.
METRIC_KEYS: dict[str, str] = {
    "l2_avg": "l2 Avg [m]",
    "l2_3s": "l2 @3s [m]",
    "ctr_orfp_avg": "CtrORFP Avg [%]",
    "ctr_orfp_3s": "CtrORFP @3s [%]",
    "box_orfp_avg": "BoxORFP Avg [%]",
    "box_orfp_3s": "BoxORFP @3s [%]",
    "dac_3s": "DAC @3s [%]",
    "offroad_traj": "OffRoad traj [%]",
    "edge_dist_3s": "Edge dist @3s [m]",
    "ap": "AP@0.5 [%]",
}
assert tuple(METRIC_KEYS) == (*METRICS, "ap"), "display names of scenegym.evaluation.METRICS"
PERCENT = {
    "ctr_orfp_avg",
    "ctr_orfp_3s",
    "box_orfp_avg",
    "box_orfp_3s",
    "dac_3s",
    "offroad_traj",
    "ap",
}


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Evaluate a checkpoint (``agents evaluate``)."""

    ckpt: str
    """Checkpoint written by 'agents train' (OUT/checkpoint.pt, or its directory)."""
    data: str
    """Dataset directory written by 'scenegym generate'."""
    split: str = "val"
    """Dataset split: 'train', 'val' or 'all'."""
    out: str | None = None
    """Write the metrics to this JSON file."""
    rrd: str | None = None
    """Write a Rerun replay: the scenes (map, LiDAR, ground truth), the BEV inputs and the
    predictions with their off-road waypoints (agents.evaluate.PredictionReplay)."""
    rrd_frames: int = 200
    """Frames logged to --rrd (the first ones of the split)."""
    batch_size: int = 4
    """Samples per forward pass."""
    device: str = "cpu"
    """'cpu' or 'cuda'."""
    max_samples: int = 0
    """Evaluate only the first this many samples; 0 = all."""
    target_recall: float = 0.8
    """Recall that fixes the score threshold (0.8 in the paper)."""
    iou: float = 0.5
    """BEV IoU of a true positive (0.5 in the paper)."""

    def __post_init__(self) -> None:
        if self.device not in ("cpu", "cuda"):
            raise ValueError(
                f"EvalConfig.device must be one of ['cpu', 'cuda'], got {self.device!r}"
            )
        if self.batch_size < 1 or self.rrd_frames < 0 or self.max_samples < 0:
            raise ValueError("EvalConfig.batch_size must be >= 1; rrd_frames, max_samples >= 0")
        if not 0 < self.target_recall <= 1 or not 0 < self.iou <= 1:
            raise ValueError("EvalConfig.target_recall and iou must be in (0, 1]")
        if self.rrd is not None and not self.rrd.endswith(".rrd"):
            raise ValueError(f"--rrd must end in .rrd, got {self.rrd!r}")


def _ckpt_path(path: str) -> Path:
    p = Path(path)
    return p / "checkpoint.pt" if p.is_dir() else p


def load_model(ckpt: str, device: torch.device) -> tuple[MultiXNet, dict[str, Any]]:
    """Rebuild the trained model from a checkpoint (eval mode)."""
    state = load_checkpoint(_ckpt_path(ckpt), map_location=device)
    cfg = config_from_dict(state["config"])
    model = build_model(cfg.model, cfg.loss_config, device, cfg.channels_last)
    model.load_state_dict(state["model"])
    model.eval()
    return model, state


@torch.no_grad()
def evaluate_model(
    model: MultiXNet,
    dataset: Any,
    *,
    batch_size: int = 4,
    device: torch.device | str = "cpu",
    iou: float = 0.5,
    target_recall: float = 0.8,
    rrd: str | None = None,
    rrd_frames: int = 200,
    progress: bool = True,
    oracle: bool = True,
    records: str | os.PathLike[str] | None = None,
    first_stage: FirstStageSource | None = None,
) -> dict[str, Any]:
    """Run the model over a dataset and compute the metrics (:class:`scenegym.evaluation.Evaluator`).

    The paper's protocol on the true positives at 0.8 recall, the kinematic baselines on the same
    actors, the ``moving`` subset, the vector-map compliance metrics (when the dataset holds its
    scenes) and, with ``oracle``, the second stage on the ground-truth boxes.

    Args:
        model: a MultiXNet (switched to eval mode here).
        dataset: a ``SceneDataset`` (or any dataset of training samples).
        rrd: optional Rerun file of the first ``rrd_frames`` samples: their scenes, the model's
            inputs and its predictions against the ground truth (:class:`PredictionReplay`).
        oracle: also run the second stage from the ground-truth boxes (the ``oracle`` metrics).
        records: write the per-actor metric terms (``Evaluator.records``) to this ``.npz``.
        first_stage: where the first stage's outputs come from (``agents.model.FirstStageSource``;
            ``agents.frozen.FirstStageStore``: shared by models with the same frozen first
            stage, computed and decoded once per sample for all of them).

    Returns:
        ``EvaluationResult.as_dict()`` plus ``samples`` and ``seconds``.
    """
    device = torch.device(device)
    model.eval()
    grid = model.grid
    horizon = model.t_future
    base = _base_dataset(dataset)
    dt = _scene_dt(base)
    evaluator = Evaluator(
        grid, iou_threshold=iou, target_recall=target_recall, horizon=horizon, dt=dt
    )
    # Per class (MultiXNet's vehicle / pedestrian / cyclist): detection and l2 of that class's
    # detections on that class's actors. The main evaluator is the vehicle one (the paper's).
    per_class = {
        name: evaluator
        if name == "vehicle"
        else Evaluator(grid, iou_threshold=iou, target_recall=target_recall, horizon=horizon, dt=dt)
        for name in CLASS_GROUPS
    }
    replay = PredictionReplay(rrd, ["model"]) if rrd else None
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    maps: dict[int, VectorMap] = {}
    t0 = time.perf_counter()
    seen = 0
    for batch in progress_bar(loader, desc="evaluate", disable=not progress):
        inputs = {k: v.to(device) for k, v in batch.items()}
        if hasattr(model, "infer"):
            dets, oracle_traj = model.infer(inputs, oracle=oracle, first_stage=first_stage)
        else:  # any module that returns Detections per sample
            dets, oracle_traj = model(inputs), None
        for i, det in enumerate(dets):
            scene_index = int(batch["scene_index"][i])
            vmap = _vector_map(base, scene_index, int(batch["frame"][i]), maps)
            det_group, gt_group = _class_groups(det, batch, i)
            for g, name in enumerate(CLASS_GROUPS):
                valid = batch["gt_valid"][i].bool() & (gt_group == g)
                keep = det_group == g
                full = name == "vehicle"  # the paper's protocol, with every extra
                per_class[name].add(
                    det.boxes.cpu()[keep],
                    det.scores.cpu()[keep],
                    det.trajectories.cpu()[keep],
                    batch["gt_boxes"][i][valid],
                    batch["gt_future"][i][valid],
                    batch["drivable"][i],
                    batch["gt_future_valid"][i][valid].bool(),
                    gt_velocity=batch["gt_velocity"][i][valid],
                    gt_yaw_rate=batch["gt_yaw_rate"][i][valid],
                    vector_map=vmap if full else None,
                    oracle_traj=(
                        oracle_traj[i].cpu()[valid[batch["gt_valid"][i].bool()]]
                        if full and oracle_traj is not None
                        else None
                    ),
                    scene=scene_index,
                )
            if replay is not None and seen < rrd_frames:
                replay.log(dataset, batch, i, {"model": det}, grid)
            seen += 1
    if replay is not None:
        replay.close()
    result = evaluator.result().as_dict()
    result["per_class"] = {name: _class_summary(ev) for name, ev in per_class.items()}
    result["samples"] = seen
    result["seconds"] = time.perf_counter() - t0
    if records is not None:
        _write_npz_atomic(records, evaluator.records())
    return result


def gt_manoeuvres(
    dataset: Any, grid: Any, horizon: int, *, batch_size: int = 4, progress: bool = True
) -> np.ndarray:
    """int64 ``[G]``: the manoeuvre (``scenegym.evaluation.MANOEUVRES``) of every ground-truth
    vehicle :func:`evaluate_model` evaluates on ``dataset``, in its row order: the
    ``gt_manoeuvre`` of its records, for records written before they held it."""
    base = _base_dataset(dataset)
    evaluator = Evaluator(grid, horizon=horizon, dt=_scene_dt(base))
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    maps: dict[int, VectorMap] = {}
    out: list[np.ndarray] = [np.zeros(0, np.int64)]
    for batch in progress_bar(loader, desc="manoeuvres", disable=not progress):
        for i in range(int(batch["gt_valid"].shape[0])):
            vmap = _vector_map(base, int(batch["scene_index"][i]), int(batch["frame"][i]), maps)
            valid = batch["gt_valid"][i].bool() & (_gt_groups(batch, i) == 0)
            out.append(
                evaluator.gt_manoeuvres(
                    batch["gt_boxes"][i][valid],
                    batch["gt_future"][i][valid],
                    batch["gt_future_valid"][i][valid].bool(),
                    batch["drivable"][i],
                    vmap,
                )
            )
    return np.concatenate(out)


def _gt_groups(batch: dict[str, Any], i: int) -> torch.Tensor:
    """``CLASS_GROUPS`` indices of sample ``i``'s ground-truth slots ``[A]`` (all vehicles
    without classes)."""
    if "gt_classes" in batch:
        return torch.from_numpy(class_group(batch["gt_classes"][i].numpy()))
    return torch.zeros(batch["gt_valid"][i].shape, dtype=torch.long)


def _class_groups(det: Any, batch: dict[str, Any], i: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``CLASS_GROUPS`` indices of sample ``i``'s detections ``[K]`` (all vehicles when the
    model gives no classes) and of its ground-truth slots ``[A]``."""
    k = int(det.scores.shape[0])
    det_group = (
        torch.zeros(k, dtype=torch.long)
        if getattr(det, "classes", None) is None
        else torch.as_tensor(det.classes).cpu().long()
    )
    return det_group, _gt_groups(batch, i)


#: Keys of each class's summary in ``result["per_class"]``.
CLASS_SUMMARY_KEYS = ("ap", "max_recall", "reached_recall", "score_threshold", "num_gt", "num_tp")


def _class_summary(evaluator: Evaluator) -> dict[str, Any]:
    """One class's detection (AP, the 0.8-recall operating point) and l2 at it, with the
    constant-velocity l2 on the same actors."""
    r = evaluator.result()
    out = {key: getattr(r, key) for key in CLASS_SUMMARY_KEYS}
    out["l2_avg"], out["l2_3s"] = r.l2_avg, r.l2_3s
    cv = (r.baselines or {}).get("constant_velocity") or {}
    out["constant_velocity_l2_3s"] = cv.get("l2_3s")
    return out


def _scene_dt(base: Any) -> float:
    """[s] between frames of the dataset's scenes (0.1 when it holds no scenes)."""
    index = getattr(base, "index", None)
    if hasattr(base, "scene") and index:
        return float(base.scene(int(index[0][0])).dt)
    return 0.1


def _vector_map(base: Any, scene_index: int, frame: int, cache: dict[int, VectorMap]) -> Any:
    """The drivable surface of a stored scene seen from ``frame``'s ego pose (None when the
    dataset does not hold scenes)."""
    if not hasattr(base, "scene"):
        return None
    scene = base.scene(scene_index)
    if scene_index not in cache:
        cache.clear()  # samples come scene by scene
        cache[scene_index] = VectorMap(scene.drivable)
    return cache[scene_index].at(scene.ego_pose(frame))


def _write_npz_atomic(path: str | os.PathLike[str], arrays: dict[str, np.ndarray]) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp{os.getpid()}.npz")
    try:
        np.savez_compressed(tmp, allow_pickle=False, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _base_dataset(dataset: Any) -> Any:
    """The dataset under ``Subset`` (``.dataset``) and ``CachedDataset`` (``.base``) wrappers."""
    for _ in range(8):
        if hasattr(dataset, "scene"):
            return dataset
        inner = getattr(dataset, "dataset", None) or getattr(dataset, "base", None)
        if inner is None:
            return dataset
        dataset = inner
    return dataset


def _label(classes: Any, ids: Any, j: int) -> str:
    return f"{ACTOR_CLASSES[int(classes[j])]} #{int(ids[j])}"


class PredictionReplay:
    """A Rerun replay of one or more models' predictions over the scenes they were run on.

    Per sample: the scene (its map once per scene, then the frame's SDV, LiDAR, ground truth:
    ``scenegym.viz.log_scene_static`` / ``log_frame``), the model's inputs (``bev/*``) and, per
    model ``name``, its detections and trajectories with the off-road false-positive waypoints
    in red (``world/predictions/<name>/*`` and ``bev/predictions/<name>/*``), labelled with
    the class and id of the ground truth each matches and its score. Scenes follow one another
    on the ``frame`` timeline (scene ``k`` starts after the frames of scene ``k - 1``).

    Args:
        path: the ``.rrd`` file, written when :meth:`close` is called.
        names: the model names, one layer each (``world/predictions/<name>``).
        app_id: the Rerun application id.
    """

    def __init__(
        self, path: str | os.PathLike[str], names: list[str], *, app_id: str = "agents-evaluate"
    ) -> None:
        self.path, self.names, self.app_id = path, list(names), app_id
        self.rec: Recording | None = None
        self.scene_key: int | None = None
        self.offset = 0
        self.next_offset = 0
        self.samples = 0

    def _open(self, focus: Any, bev: bool) -> Recording:
        plots = scene_plots() + prediction_plots(self.names)
        bp = default_blueprint(focus=focus, plots=plots, bev=bev)
        return new_recording(self.app_id, self.path, blueprint=bp)

    def log(
        self, dataset: Any, batch: dict[str, Any], i: int, dets: dict[str, Detections], grid: Any
    ) -> None:
        """Log sample ``i`` of ``batch`` (from ``dataset``) with each model's detections."""
        base = _base_dataset(dataset)
        frame = int(batch["frame"][i])
        scene = base.scene(int(batch["scene_index"][i])) if hasattr(base, "scene") else None
        preset = get_preset(getattr(base, "preset", None) or (scene.preset if scene else "cpu"))
        pose = np.zeros(3) if scene is None else scene.ego_pose(frame)
        if self.rec is None:
            self.rec = self._open(pose if scene is not None else None, bev=True)
        rec = self.rec
        t = frame
        if scene is not None:
            key = int(batch["scene_index"][i])
            if key != self.scene_key:
                self.scene_key = key
                self.offset = self.next_offset
                self.next_offset = self.offset + scene.n_frames
                set_frame(rec, self.offset + frame, scene.dt)
                log_scene_static(rec, scene, static=False)
            t = self.offset + frame
            log_frame(rec, scene, frame, timeline_frame=t)
        set_frame(rec, t)
        valid = batch["gt_valid"][i].bool()
        gt_boxes = batch["gt_boxes"][i][valid]
        gt_future = batch["gt_future"][i][valid]
        gt_fv = batch["gt_future_valid"][i][valid].bool()
        classes, ids = batch["gt_classes"][i][valid], batch["gt_ids"][i][valid]
        gt_labels = [_label(classes, ids, j) for j in range(gt_boxes.shape[0])]
        gt_f = torch.where(gt_fv[..., None], gt_future, torch.full_like(gt_future, float("nan")))
        inputs = types.SimpleNamespace(
            lidar=batch["lidar"][i], map=batch["map"][i], drivable=batch["drivable"][i]
        )
        log_bev(rec, inputs, preset=preset, gt_boxes=gt_boxes.numpy(), gt_future=gt_f.numpy())
        for name, det in dets.items():
            boxes, scores = det.boxes.cpu(), det.scores.cpu()
            traj = det.trajectories.cpu()
            # BoxORFP flags of each detection against the ground truth it matches (NaN: none).
            match = torch.from_numpy(match_detections(boxes, scores, gt_boxes))
            gt_m = torch.full_like(traj, float("nan"))
            ok = match >= 0
            if ok.any():
                gt_m[ok] = gt_f[match[ok]]
            flags = np.asarray(orfp(traj, gt_m, batch["drivable"][i], grid, policy="box"), bool)
            labels = [
                (_label(classes, ids, int(m)) if m >= 0 else "unmatched") + f" {float(sc):.2f}"
                for m, sc in zip(match.tolist(), scores)
            ]
            record = Detections(scores.numpy(), boxes.numpy(), traj.numpy())
            log_predictions(
                rec,
                t,
                pose,
                record,
                gt_boxes.numpy(),
                gt_f.numpy(),
                flags,
                name=name,
                labels=labels,
                gt_labels=gt_labels,
            )
            log_bev_predictions(
                rec, record, preset=preset, name=name, orfp_flags=flags, labels=labels
            )
        self.samples += 1

    def close(self) -> None:
        """Write the file (nothing if no sample was logged)."""
        if self.rec is not None:
            self.rec.close()


@torch.no_grad()
def write_prediction_replay(
    models: dict[str, Any],
    dataset: Any,
    path: str | os.PathLike[str],
    *,
    frames: int = 200,
    batch_size: int = 4,
    device: torch.device | str = "cpu",
    app_id: str = "agents-compare",
) -> int:
    """Run several models over the first ``frames`` samples of ``dataset`` into one replay.

    Each model's predictions are a layer ``world/predictions/<name>`` (and
    ``bev/predictions/<name>``) over the same scene entities (:class:`PredictionReplay`).

    Returns:
        The number of samples logged.
    """
    device = torch.device(device)
    for m in models.values():
        m.eval()
    grid = next(iter(models.values())).grid
    replay = PredictionReplay(path, list(models), app_id=app_id)
    subset = Subset(dataset, range(min(frames, len(dataset))))
    loader = DataLoader(subset, batch_size=batch_size, shuffle=False, num_workers=0)
    for batch in loader:
        inputs = {k: v.to(device) for k, v in batch.items()}
        outs = {name: m(inputs) for name, m in models.items()}
        for i in range(batch["frame"].shape[0]):
            replay.log(dataset, batch, i, {name: out[i] for name, out in outs.items()}, grid)
    replay.close()
    return replay.samples


def _fmt(key: str, value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    return f"{100 * value:.3f}" if key in PERCENT else f"{value:.3f}"


def _aligned(rows: list[list[str]]) -> list[str]:
    """Rows of cells as left-aligned text columns, a rule under the first."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return lines


def format_table(result: dict[str, Any]) -> str:
    """A text table of one evaluation: the model beside the kinematic baselines on the same
    true positives, the oracle (ground-truth RoIs), and the same on the ``moving`` subset; then
    the model and constant velocity per ground-truth manoeuvre."""
    base = result.get("baselines") or {}
    moving = (result.get("subsets") or {}).get("moving") or {}
    columns: list[tuple[str, dict[str, Any]]] = [("model", result)]
    columns += [(name.replace("_", " "), base[name]) for name in base]
    if result.get("oracle"):
        columns.append(("oracle RoIs", result["oracle"]))
    if moving:
        columns.append((f"moving ({moving.get('num_tp', 0)})", moving.get("model") or {}))
        if "constant_velocity" in moving:
            columns.append(("moving const. vel.", moving["constant_velocity"]))
        if FROM_DETECTION in moving:
            columns.append(("moving cv from det.", moving[FROM_DETECTION]))
    header = ["metric", *(name for name, _ in columns)]
    rows = [header]
    for key, label in METRIC_KEYS.items():
        cells = [label]
        for name, values in columns:
            cells.append(_fmt(key, values.get(key)) if key != "ap" or name == "model" else "")
        rows.append(cells)
    lines = _aligned(rows)
    by_man = (result.get("subsets") or {}).get("by_manoeuvre") or {}
    if by_man:
        keys = ("l2_3s", "ctr_orfp_3s", "box_orfp_3s")
        man_rows = [["manoeuvre (3 s, truth)", "TPs", *(METRIC_KEYS[k] for k in keys)]]
        man_rows[0].append("const. vel. " + METRIC_KEYS["l2_3s"])
        for name, sub in by_man.items():
            model, cv = sub.get("model") or {}, sub.get("constant_velocity") or {}
            man_rows.append(
                [name, str(sub.get("num_tp", 0)), *(_fmt(k, model.get(k)) for k in keys)]
                + [_fmt("l2_3s", cv.get("l2_3s"))]
            )
        lines += ["", *_aligned(man_rows)]
    thr = result.get("score_threshold")
    extra = [
        ("score threshold @0.8 recall", "not reached" if thr is None else f"{thr:.4f}"),
        ("max recall [%]", f"{100 * result.get('max_recall', 0.0):.1f}"),
        ("true positives", str(result.get("num_tp", 0))),
        ("ground-truth actors", str(result.get("num_gt", 0))),
        ("samples", str(result.get("samples", 0))),
    ]
    width = max(len(a) for a, _ in extra)
    lines += [""] + [f"{a:<{width}}  {b}" for a, b in extra]
    if not result.get("reached_recall", False):
        lines.append(
            f"note: the model never reaches {result.get('target_recall', 0.8):.0%} recall at IoU "
            f"{result.get('iou_threshold', 0.5)} (max {result.get('max_recall', 0.0):.1%}); "
            "prediction metrics are not computed"
        )
    per_class = result.get("per_class") or {}
    if per_class:
        lines += ["", _class_table(per_class)]
    return "\n".join(lines)


def _class_table(per_class: dict[str, dict[str, Any]]) -> str:
    """Per class: AP, max recall, the 0.8-recall threshold and l2 there (the table above is on
    vehicles, as the paper's)."""
    rows = [["class", "AP [%]", "max recall [%]", "thr @0.8", "actors", "l2 @3s", "cv l2 @3s"]]
    for name, m in per_class.items():
        thr = m.get("score_threshold")
        rows.append(
            [
                name,
                _fmt("ap", m.get("ap")) if m.get("num_gt") else "n/a",
                f"{100 * (m.get('max_recall') or 0.0):.1f}",
                "not reached" if thr is None else f"{thr:.4f}",
                str(m.get("num_gt", 0)),
                _fmt("l2_3s", m.get("l2_3s")),
                _fmt("l2_3s", m.get("constant_velocity_l2_3s")),
            ]
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> None:
    """JSON to a temporary name in the same directory, then rename."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(json.dumps(obj, indent=2, allow_nan=True) + "\n")
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def evaluate(cfg: EvalConfig, *, progress: bool = True) -> dict[str, Any]:
    """Evaluate ``cfg.ckpt`` on ``cfg.data``/``cfg.split``; writes ``cfg.out`` if given.

    Raises:
        FileNotFoundError, ValueError: a bad checkpoint or dataset, or an output (``cfg.out``,
            ``cfg.rrd``) that cannot be written, checked before anything is evaluated
            (``scenegym.cli_support.OutputPathError``).
    """
    if cfg.out:
        cli_support.check_output_path(cfg.out, label="--out")
    if cfg.rrd:
        cli_support.check_output_path(cfg.rrd, label="--rrd")
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' requested but torch.cuda.is_available() is False")
    device = torch.device(cfg.device)
    model, state = load_model(cfg.ckpt, device)
    dataset = open_dataset(cfg.data, cfg.split)
    if cfg.max_samples:
        dataset = Subset(dataset, range(min(cfg.max_samples, len(dataset))))
    result = evaluate_model(
        model,
        dataset,
        batch_size=cfg.batch_size,
        device=device,
        iou=cfg.iou,
        target_recall=cfg.target_recall,
        rrd=cfg.rrd,
        rrd_frames=cfg.rrd_frames,
        progress=progress,
    )
    result.update(
        ckpt=str(_ckpt_path(cfg.ckpt)),
        data=str(cfg.data),
        split=cfg.split,
        step=int(state["step"]),
        loss=state["config"]["loss"],
        truncation=state["config"]["truncation"],
        lam=state["config"]["lam"],
    )
    if cfg.out:
        write_json_atomic(cfg.out, result)
    return result


@cli_support.returns_exit_code
def main(argv: list[str] | None = None) -> int:
    """``agents evaluate``: 0 on success, 2 on bad input."""
    cfg = cli_support.parse(
        EvalConfig, argv, prog="agents evaluate", description=(__doc__ or "").split("\n\n")[0]
    )
    try:
        result = evaluate(cfg)
    except (FileNotFoundError, ValueError) as e:
        print(f"agents evaluate: error: {e}", file=sys.stderr)
        return 2
    print(format_table(result))
    if cfg.out:
        print(f"wrote {cfg.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
