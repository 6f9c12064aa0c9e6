"""``agents evaluate``: score a checkpoint on a dataset split.

Detection AP at BEV IoU 0.5; the score threshold at which the model reaches 0.8 recall; and, on
the true positives at that threshold, l2 Avg and @3s, CtrORFP and BoxORFP Avg and @3s (the
paper's protocol, :class:`agents.metrics.Evaluator`). Prints a table and writes a JSON file.
A model that never reaches 0.8 recall is reported as such, without prediction metrics.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from agents.model import MultiXNet
from agents.train import build_model, config_from_dict, load_checkpoint, open_dataset
from scenegym import cli_support
from scenegym.metrics import Evaluator, match_detections, orfp
from scenegym.progress import progress as progress_bar
from scenegym.records import Detections
from scenegym.viz import log_predictions, new_recording

__all__ = ["EvalConfig", "evaluate", "evaluate_model", "format_table", "main", "METRIC_KEYS"]

#: The metrics of the paper's tables, in order, with their display names.
METRIC_KEYS: dict[str, str] = {
    "l2_avg": "l2 Avg [m]",
    "l2_3s": "l2 @3s [m]",
    "ctr_orfp_avg": "CtrORFP Avg [%]",
    "ctr_orfp_3s": "CtrORFP @3s [%]",
    "box_orfp_avg": "BoxORFP Avg [%]",
    "box_orfp_3s": "BoxORFP @3s [%]",
    "ap": "AP@0.5 [%]",
}
PERCENT = {"ctr_orfp_avg", "ctr_orfp_3s", "box_orfp_avg", "box_orfp_3s", "ap"}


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
    """Write predictions vs ground truth to this Rerun file (scenegym.viz.log_predictions)."""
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
) -> dict[str, Any]:
    """Run the model over a dataset and compute the paper's metrics.

    Args:
        model: a MultiXNet (switched to eval mode here).
        dataset: a ``SceneDataset`` (or any dataset of training samples).
        rrd: optional Rerun file of predictions vs ground truth for the first ``rrd_frames``.

    Returns:
        ``agents.metrics.EvaluationResult.as_dict()`` plus ``samples`` and ``seconds``.
    """
    device = torch.device(device)
    model.eval()
    grid = model.grid
    horizon = model.t_future
    evaluator = Evaluator(grid, iou_threshold=iou, target_recall=target_recall, horizon=horizon)
    rec = None
    if rrd:
        rec = new_recording("agents-evaluate", rrd)
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    t0 = time.perf_counter()
    seen = 0
    for batch in progress_bar(loader, desc="evaluate", disable=not progress):
        inputs = {k: v.to(device) for k, v in batch.items()}
        dets = model(inputs)
        for i, det in enumerate(dets):
            valid = batch["gt_valid"][i].bool()
            gt_boxes = batch["gt_boxes"][i][valid]
            gt_future = batch["gt_future"][i][valid]
            gt_fv = batch["gt_future_valid"][i][valid].bool()
            drivable = batch["drivable"][i]
            boxes = det.boxes.cpu()
            scores = det.scores.cpu()
            traj = det.trajectories.cpu()
            evaluator.add(boxes, scores, traj, gt_boxes, gt_future, drivable, gt_fv)
            if rec is not None and seen < rrd_frames:
                _log_frame(rec, dataset, batch, i, det, gt_boxes, gt_future, gt_fv, grid)
            seen += 1
    if rec is not None:
        rec.close()
    result = evaluator.result().as_dict()
    result["samples"] = seen
    result["seconds"] = time.perf_counter() - t0
    return result


def _log_frame(rec, dataset, batch, i, det, gt_boxes, gt_future, gt_fv, grid) -> None:
    """One frame to Rerun, in the world frame of the stored scene (the ego pose comes from it)."""
    boxes, scores, traj = det.boxes.cpu(), det.scores.cpu(), det.trajectories.cpu()
    frame = int(batch["frame"][i])
    pose = [0.0, 0.0, 0.0]
    base = getattr(dataset, "dataset", dataset)  # unwrap a Subset
    if hasattr(base, "scene"):
        scene = base.scene(int(batch["scene_index"][i]))
        b = scene.boxes[frame, scene.ego_index]
        pose = [float(b[0]), float(b[1]), float(b[4])]
    gt_f = torch.where(gt_fv[..., None], gt_future, torch.full_like(gt_future, float("nan")))
    # BoxORFP flags of each detection against the ground truth it matches (NaN: unmatched).
    match = torch.from_numpy(match_detections(boxes, scores, gt_boxes))
    gt_m = torch.full_like(traj, float("nan"))
    ok = match >= 0
    if ok.any():
        gt_m[ok] = gt_f[match[ok]]
    flags = torch.as_tensor(orfp(traj, gt_m, batch["drivable"][i], grid, policy="box"))
    log_predictions(
        rec,
        frame,
        np.asarray(pose),
        Detections(scores.numpy(), boxes.numpy(), traj.numpy()),
        gt_boxes.numpy(),
        gt_f.numpy(),
        flags.numpy().astype(bool),
    )


def _fmt(key: str, value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    return f"{100 * value:.3f}" if key in PERCENT else f"{value:.3f}"


def format_table(result: dict[str, Any]) -> str:
    """A two-column text table of one evaluation."""
    rows = [(name, _fmt(key, result.get(key))) for key, name in METRIC_KEYS.items()]
    thr = result.get("score_threshold")
    rows += [
        ("score threshold @0.8 recall", "not reached" if thr is None else f"{thr:.4f}"),
        ("max recall [%]", f"{100 * result.get('max_recall', 0.0):.1f}"),
        ("true positives", str(result.get("num_tp", 0))),
        ("ground-truth actors", str(result.get("num_gt", 0))),
        ("samples", str(result.get("samples", 0))),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [f"{'metric':<{width}}  value", f"{'-' * width}  -----"]
    lines += [f"{a:<{width}}  {b}" for a, b in rows]
    if not result.get("reached_recall", False):
        lines.append(
            f"note: the model never reaches {result.get('target_recall', 0.8):.0%} recall at IoU "
            f"{result.get('iou_threshold', 0.5)} (max {result.get('max_recall', 0.0):.1%}); "
            "prediction metrics are not computed"
        )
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
