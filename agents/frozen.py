"""Second-stage training on a frozen first stage: its outputs computed once per sample.

With ``TrainConfig.freeze_first_stage`` the backbone and the detection head keep the weights of
``--init`` (a pretraining run): their outputs for a training sample never change, so
:class:`FirstStageCache` computes them once (in eval mode, in index order, a fixed chunk at a
time: the same bytes whatever the run or its resumption) and a training step costs the RoI
head alone. Every loss of a comparison then trains its trajectory head on the same features and
the same detections, so detection differences cannot leak into the compliance comparison.

Per sample the cache holds the FPN features ``(C, H, W)`` and the first-stage trajectory map
``(3 T_f, H, W)`` in float16 (about 0.7 MB for the cpu preset) and the decoded detections.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch.utils.data import Dataset

from agents.model import MultiXNet
from agents.model.history import history_occupancy
from scenegym.progress import progress as progress_bar

__all__ = ["FIRST_STAGE_KEYS", "FirstStageCache", "SecondStageView", "freeze_first_stage"]

#: Batch keys the second stage reads (no rasters but the drivable mask).
FIRST_STAGE_KEYS = (
    "gt_boxes",
    "gt_valid",
    "gt_future",
    "gt_future_valid",
    "gt_inside",
    "gt_classes",
    "drivable",
)
_CHUNK = 4


def freeze_first_stage(model: MultiXNet) -> list[torch.nn.Parameter]:
    """Freeze the backbone and the detection head (no gradients, eval-mode batch norm from
    the next ``model.train()`` on: call :meth:`MultiXNet.train` then this); returns the
    parameters left to train (the trajectory head's)."""
    for module in (model.backbone, model.det_head):
        module.eval()
        for p in module.parameters():
            p.requires_grad_(False)
    return [p for p in model.parameters() if p.requires_grad]


class FirstStageCache:
    """First-stage outputs of every sample of a dataset for one set of first-stage weights.

    Args:
        model: the model whose backbone and detection head are used (their current weights).
        dataset: the training samples (``dataset[i]`` a dict of tensors, as the trainer reads).
        device: where the first stage runs; the cache lives on the CPU.
        progress: show a progress bar.
    """

    def __init__(
        self, model: MultiXNet, dataset: Any, device: torch.device, progress: bool = True
    ) -> None:
        self.n = len(dataset)
        self.feats: list[torch.Tensor] = []
        self.motion: list[torch.Tensor | None] = []
        self.dets: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        was_training = model.training
        model.eval()
        chunks = range(0, self.n, _CHUNK)
        with torch.no_grad():
            for start in progress_bar(chunks, desc="first stage", disable=not progress):
                idx = range(start, min(start + _CHUNK, self.n))
                batch = _collate([dataset[i] for i in idx], ("lidar", "map"), device)
                feats, logits, codes, motion = model.first_stage(batch)
                for k, det in enumerate(model.decode(logits, codes)):
                    self.feats.append(feats[k].half().cpu())
                    self.motion.append(None if motion is None else motion[k].half().cpu())
                    self.dets.append(tuple(t.cpu() for t in det))  # type: ignore[arg-type]
        model.train(was_training)

    def __len__(self) -> int:
        return self.n

    def gather(
        self, index: Sequence[int], device: torch.device
    ) -> tuple[
        torch.Tensor, torch.Tensor | None, list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
    ]:
        """``feats (B, C, H, W)`` and ``motion (B, 3 T_f, H, W)`` (float32, or None) and the
        detections of the samples ``index``, on ``device``."""
        feats = torch.stack([self.feats[i] for i in index]).to(device).float()
        motion = None
        if self.motion and self.motion[0] is not None:
            motion = torch.stack([self.motion[i] for i in index]).to(device).float()  # type: ignore[misc]
        dets = [tuple(t.to(device) for t in self.dets[i]) for i in index]
        return feats, motion, dets  # type: ignore[return-value]


class SecondStageView(Dataset):
    """A dataset's samples with only the second stage's keys (``FIRST_STAGE_KEYS``) and their
    index (``"index"``, int64 scalar): what a frozen-first-stage step loads.

    With ``t_history`` (a ``history_roi`` model) each sample also carries ``history``
    ``(T_h, n_x, n_y)``, the per-sweep occupancy of its ``lidar`` above ``skip_bins`` height bins
    (:func:`~agents.model.history.history_occupancy`; a ``CachedDataset`` keeps it as packed
    bits after the first read): a step never unpacks the full ``(V * T_h, n_x, n_y)`` raster.
    """

    def __init__(self, base: Any, t_history: int | None = None, skip_bins: int = 0) -> None:
        self.base = base
        self.t_history = t_history
        self.skip_bins = skip_bins

    def __len__(self) -> int:
        return len(self.base)

    def _read(self, i: int, keys: Sequence[str]) -> dict[str, torch.Tensor]:
        if hasattr(self.base, "item"):  # CachedDataset: unpack only these rasters
            return self.base.item(i, keys)
        return {k: v for k, v in self.base[i].items() if k in keys}

    def _occupancy(self, i: int, t_history: int) -> torch.Tensor:
        if hasattr(self.base, "history"):  # CachedDataset: kept as packed bits, shared by runs
            return self.base.history(i, t_history, self.skip_bins)
        lidar = self.base[i]["lidar"][None].float()
        return history_occupancy(lidar, t_history, self.skip_bins)[0]

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        out = self._read(i, FIRST_STAGE_KEYS)
        if self.t_history is not None:
            out["history"] = self._occupancy(i, self.t_history)
        out["index"] = torch.tensor(i, dtype=torch.long)
        return out


def _collate(
    items: list[dict[str, torch.Tensor]], keys: Sequence[str], device: torch.device
) -> dict[str, torch.Tensor]:
    return {k: torch.stack([it[k] for it in items]).to(device) for k in keys}


class FirstStageStore:
    """Shares one frozen first stage between the evaluations of several models (an
    ``agents.model.FirstStageSource``).

    ``store(model, batch)`` returns ``model.first_stage(batch)``: computed on the first call
    for a batch's samples (keyed by ``scene_index`` and ``frame``) and kept, in float32 on the
    CPU, so later models read it back bit for bit (their evaluations equal their own
    ``evaluate_model`` runs when the batches are the same). Every model must carry the first
    stage the store was filled with: another one is a ``ValueError``.

    ``store.decode(model, batch, logits, codes)`` likewise keeps the decoded detections
    (``model.decode``: the NMS, about half of an evaluation's time) per sample and decoding
    setting, so a comparison decodes each sample once per first stage, not once per model.
    """

    def __init__(self) -> None:
        self.outputs: dict[tuple[int, int], tuple[torch.Tensor, ...]] = {}
        self.detections: dict[tuple, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        self.reference: dict[str, torch.Tensor] | None = None
        self._checked: set[int] = set()

    def __len__(self) -> int:
        return len(self.outputs)

    def _check(self, model: MultiXNet) -> None:
        if id(model) in self._checked:
            return
        state = {
            k: v.detach().cpu().clone()
            for k, v in model.state_dict().items()
            if k.startswith(("backbone.", "det_head."))
        }
        if self.reference is None:
            self.reference = state
        elif set(state) != set(self.reference) or any(
            not torch.equal(v, self.reference[k]) for k, v in state.items()
        ):
            raise ValueError(
                "FirstStageStore: this model's backbone/detection head differ from the ones the "
                "store was filled with (use one store per frozen first stage)"
            )
        self._checked.add(id(model))

    @staticmethod
    def _keys(batch: dict[str, torch.Tensor]) -> list[tuple[int, int]]:
        return list(
            zip(batch["scene_index"].reshape(-1).tolist(), batch["frame"].reshape(-1).tolist())
        )

    def decode(
        self,
        model: MultiXNet,
        batch: dict[str, torch.Tensor],
        logits: torch.Tensor,
        codes: torch.Tensor,
    ) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """``model.decode(logits, codes)`` of ``batch`` (the outputs this store gave for it),
        decoded on the first call per sample and decoding setting and kept on the CPU."""
        self._check(model)
        c = model.config
        setting = (c.score_threshold, c.pre_nms_top_k, c.nms_iou, c.max_detections)
        keys = [(*k, *setting) for k in self._keys(batch)]
        if not all(k in self.detections for k in keys):
            dets = model.decode(logits, codes)
            for k, det in zip(keys, dets):
                self.detections[k] = tuple(t.detach().cpu().clone() for t in det)  # type: ignore[assignment]
            return dets
        return [tuple(t.to(logits.device) for t in self.detections[k]) for k in keys]  # type: ignore[misc]

    def __call__(
        self, model: MultiXNet, batch: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        self._check(model)
        keys = self._keys(batch)
        if not all(k in self.outputs for k in keys):
            out = model.first_stage(batch)
            for i, k in enumerate(keys):
                self.outputs[k] = tuple(
                    torch.empty(0) if t is None else t[i].detach().cpu().clone() for t in out
                )
            return out
        device = batch["gt_boxes"].device if "gt_boxes" in batch else torch.device("cpu")
        parts = [self.outputs[k] for k in keys]
        stacked = [torch.stack([p[j] for p in parts]).to(device) for j in range(4)]
        motion = None if stacked[3].numel() == 0 else stacked[3]
        return stacked[0], stacked[1], stacked[2], motion
