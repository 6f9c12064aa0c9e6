"""The full MultiXNet-style model: backbone, first-stage detection, second-stage prediction.

Training mode (torchvision detection style): ``model(batch)`` returns a dict of named, weighted
loss terms whose sum is the training loss. Eval mode: ``model(batch)`` returns one
:class:`~scenegym.records.Detections` per sample with ``scores [K]``, ``boxes [K, 5]``,
``trajectories [K, T_f, 5]`` (ego frame) and ``classes [K]`` (``CLASS_GROUPS`` indices).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch
from torch import nn

from agents.config import LossConfig, ModelConfig
from agents.losses import detection_terms, trajectory_terms
from agents.losses.regression import vanilla
from agents.model.backbone import BEVBackbone
from agents.model.detection import DetectionHead, build_targets, detect
from agents.model.history import (
    HistoryEncoder,
    correlation_shifts,
    history_occupancy,
    history_roi,
)
from agents.model.roi import point_features, rotated_roi_features
from agents.model.trajectory import TrajectoryHead, actor_to_ego
from scenegym.geometry import Grid
from scenegym.metrics import match_detections
from scenegym.presets import get_preset
from scenegym.records import Detections
from scenegym.scene import ACTOR_CLASSES, CLASS_GROUPS, class_group

__all__ = ["FirstStageSource", "MultiXNet"]

#: Per-sample decoded detections: ``(scores [D], boxes [D, 5], labels [D])``.
Decoded = list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


class FirstStageSource(Protocol):
    """Where :meth:`MultiXNet.infer` takes a frozen first stage from instead of computing it
    (``agents.frozen.FirstStageStore``: the models of a comparison sharing one first stage).

    ``source(model, batch)`` returns what ``model.first_stage(batch)`` would, and
    ``source.decode(model, batch, logits, codes)`` what ``model.decode(logits, codes)`` would.
    """

    def __call__(
        self, model: MultiXNet, batch: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]: ...

    def decode(
        self,
        model: MultiXNet,
        batch: dict[str, torch.Tensor],
        logits: torch.Tensor,
        codes: torch.Tensor,
    ) -> Decoded: ...


class MultiXNet(nn.Module):
    """Joint detection + prediction network (Djuric et al. 2020, single-mode, as in the paper).

    Args:
        config: the network.
        loss: the second-stage loss (used in training mode only).

    Batch (DataLoader-collated training samples): ``lidar (B, V*T_h, n_x, n_y)``,
    ``map (B, M, n_x, n_y)``, ``drivable (B, n_x, n_y)``; in training mode also ``gt_boxes
    (B, A, 5)``, ``gt_valid (B, A)``, ``gt_future (B, A, T_f, 5)``, ``gt_future_valid (B, A, T_f)``,
    ``gt_inside (B, A, T_f)``.
    """

    class_of_actor: torch.Tensor
    group_of_label: torch.Tensor

    def __init__(self, config: ModelConfig | None = None, loss: LossConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or ModelConfig()
        self.loss_config = loss or LossConfig()
        preset = get_preset(config.preset)
        self.grid: Grid = preset.grid
        self.t_future = preset.t_future
        self.stride = config.output_stride
        self.backbone = BEVBackbone(
            config.in_channels,
            config.widths,
            config.blocks,
            config.fpn_channels,
            config.output_stride,
        )
        motion = 3 * self.t_future if config.first_stage_motion else 0
        self.det_head = DetectionHead(
            config.fpn_channels, config.prior_prob, motion, num_classes=len(config.classes)
        )
        # ACTOR_CLASSES index -> the model's class (-1: not detected, background).
        groups = class_group(np.arange(len(ACTOR_CLASSES)))
        label = [config.classes.index(g) if g in config.classes else -1 for g in CLASS_GROUPS]
        self.register_buffer(
            "class_of_actor", torch.tensor([label[g] for g in groups]), persistent=False
        )
        # The model's classes as CLASS_GROUPS indices (Detections.classes).
        self.register_buffer(
            "group_of_label",
            torch.tensor([CLASS_GROUPS.index(c) for c in config.classes]),
            persistent=False,
        )
        self.t_history = preset.t_history
        self.history: HistoryEncoder | None = None
        if config.history_roi:
            shifts: tuple[int, ...] = ()
            if config.history_correlation:
                shifts = correlation_shifts(
                    config.history_samples, config.history_front, config.history_back
                )
            self.history = HistoryEncoder(self.t_history, config.history_samples, shifts=shifts)
        self.traj_head = TrajectoryHead(
            config.fpn_channels,
            config.roi_samples,
            self.t_future,
            config.traj_hidden,
            config.traj_scale,
            prior=config.first_stage_motion,
            extra=0 if self.history is None else self.history.out_features,
        )

    def _inputs(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        lidar, raster = batch["lidar"], batch["map"]
        c = self.config
        if lidar.dim() != 4 or lidar.shape[1] != c.lidar_channels:
            raise ValueError(
                f"batch['lidar'] must be (B, {c.lidar_channels}, n_x, n_y), got {tuple(lidar.shape)}"
            )
        if raster.dim() != 4 or raster.shape[1] != c.map_channels:
            raise ValueError(
                f"batch['map'] must be (B, {c.map_channels}, n_x, n_y), got {tuple(raster.shape)}"
            )
        if (
            tuple(lidar.shape[-2:]) != self.grid.shape
            or tuple(raster.shape[-2:]) != self.grid.shape
        ):
            raise ValueError(
                f"batch rasters must be {self.grid.shape} (preset {c.preset!r}), got "
                f"{tuple(lidar.shape[-2:])} and {tuple(raster.shape[-2:])}"
            )
        x = torch.cat([lidar, raster], dim=1)
        first = next(self.parameters())
        if first.is_contiguous(memory_format=torch.channels_last) and first.dim() == 4:
            x = x.contiguous(memory_format=torch.channels_last)
        return x

    def _roi_features(
        self, feats: torch.Tensor, rois: torch.Tensor, batch_index: torch.Tensor
    ) -> torch.Tensor:
        c = self.config
        return rotated_roi_features(
            feats,
            rois,
            batch_index,
            self.grid,
            self.stride,
            c.roi_samples,
            front=c.roi_front,
            back=c.roi_back,
            half_width=c.roi_half_width,
        )

    def _local_motion(self, motion: torch.Tensor) -> torch.Tensor:
        """First-stage outputs ``(..., 3 T_f)`` -> local waypoints ``(..., T_f, 3)`` [m, m, rad]."""
        m = motion.float().reshape(*motion.shape[:-1], self.t_future, 3)
        return torch.cat([m[..., :2] * self.config.traj_scale, m[..., 2:]], dim=-1)

    def predict_trajectories(
        self,
        feats: torch.Tensor,
        rois: torch.Tensor,
        batch_index: torch.Tensor,
        motion: torch.Tensor | None = None,
        lidar: torch.Tensor | None = None,
        history: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Second stage: ``[K, T_f, 5]`` ego-frame waypoints for RoIs ``[K, 5]``.

        ``motion`` is the first-stage trajectory map ``(B, 3 T_f, H, W)``; read at each RoI
        centre it is the prior the second stage refines (required when the model has one).
        ``lidar`` is the input occupancy ``(B, V * T_h, n_x, n_y)``, or ``history`` its
        per-sweep occupancy ``(B, T_h, n_x, n_y)`` (:func:`history_occupancy`; one of them is
        required with ``history_roi``).
        """
        roi_feats = self._roi_features(feats, rois, batch_index)
        extra = None
        if self.history is not None:
            if history is None:
                if lidar is None:
                    raise ValueError(
                        "this model reads the LiDAR history (history_roi): pass lidar or history"
                    )
                history = history_occupancy(lidar, self.t_history, self.config.history_skip_bins)
            c = self.config
            windows = history_roi(
                history.to(roi_feats.dtype),
                rois,
                batch_index,
                self.grid,
                c.history_samples,
                front=c.history_front,
                back=c.history_back,
                half_width=c.history_half_width,
            )
            extra = self.history(windows)
        prior = None
        if self.config.first_stage_motion:
            if motion is None:
                raise ValueError("this model refines a first-stage trajectory: pass motion")
            at = point_features(motion, rois[:, :2].float(), batch_index, self.grid, self.stride)
            prior = self._local_motion(at)
        local = self.traj_head(roi_feats, rois, prior, extra)
        return actor_to_ego(rois.float(), local)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor] | list[Detections]:
        feats, logits, codes, motion = self.first_stage(batch)
        if self.training:
            return self._losses(batch, feats, logits, codes, motion)
        return self._detect(feats, logits, codes, motion, batch["lidar"])

    def first_stage(
        self, batch: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Backbone and detection head: ``feats (B, C, H, W)``, objectness ``logits
        (B, H, W, K)``, box ``codes (B, H, W, K, 6)`` and the first-stage trajectory map
        ``motion (B, 3 T_f, H, W)`` (None without ``first_stage_motion``), ``H, W`` the grid
        over ``output_stride``."""
        feats = self.backbone(self._inputs(batch))
        logits, codes, motion = self.det_head(feats)
        return feats, logits, codes, motion

    def decode(self, logits: torch.Tensor, codes: torch.Tensor) -> Decoded:
        """First-stage outputs -> per-sample ``(scores [D], boxes [D, 5], labels [D])`` after
        class-aware NMS (``labels`` index ``config.classes``)."""
        return self._decode(logits.float(), codes.float())

    @torch.no_grad()
    def infer(
        self,
        batch: dict[str, torch.Tensor],
        *,
        oracle: bool = False,
        first_stage: FirstStageSource | None = None,
    ) -> tuple[list[Detections], list[torch.Tensor] | None]:
        """Eval-mode detections, and with ``oracle`` the second stage run on the ground-truth
        boxes (``batch["gt_boxes"]`` where ``batch["gt_valid"]``): one ``[A_b, T_f, 5]`` per
        sample, in slot order. One backbone pass serves both. A ``first_stage`` source
        (:class:`FirstStageSource`) replaces :meth:`first_stage` and the detections' decoding
        (``agents.frozen.FirstStageStore``: models sharing a frozen first stage and its NMS
        output)."""
        decoded = None
        if first_stage is None:
            feats, logits, codes, motion = self.first_stage(batch)
        else:
            feats, logits, codes, motion = first_stage(self, batch)
            decoded = first_stage.decode(self, batch, logits, codes)
        dets = self._detect(feats, logits, codes, motion, batch["lidar"], decoded)
        if not oracle:
            return dets, None
        valid = batch["gt_valid"].bool()
        batch_index, actor = torch.nonzero(valid, as_tuple=True)
        rois = torch.nan_to_num(batch["gt_boxes"].float()[batch_index, actor])
        traj = self.predict_trajectories(feats, rois, batch_index, motion, batch["lidar"])
        traj = traj.float()
        counts = valid.sum(dim=1).tolist()
        return dets, list(torch.split(traj, counts))

    def _losses(
        self,
        batch: dict[str, torch.Tensor],
        feats: torch.Tensor,
        logits: torch.Tensor,
        codes: torch.Tensor,
        motion: torch.Tensor | None,
    ) -> dict[str, torch.Tensor]:
        c = self.config
        gt_boxes = batch["gt_boxes"].float()
        gt_labels = self.labels_of(batch)
        gt_valid = batch["gt_valid"].bool() & (gt_labels >= 0)
        gt_future = torch.nan_to_num(batch["gt_future"].float())
        future_valid = batch["gt_future_valid"].bool()
        logits = logits.float()
        codes = codes.float()
        assigned, target_codes = build_targets(
            gt_boxes, gt_valid, self.grid, self.stride, (logits.shape[1], logits.shape[2])
        )
        cell_classes = gt_labels.clamp(min=0).gather(1, assigned.clamp(min=0).flatten(1))
        detection = detection_terms(
            logits,
            codes,
            assigned,
            target_codes,
            focal_alpha=c.focal_alpha,
            focal_gamma=c.focal_gamma,
            box_weight=c.box_weight,
            cell_classes=cell_classes.view_as(assigned),
        )
        if motion is not None:
            detection["motion"] = c.motion_weight * self._motion_term(
                motion, assigned, gt_boxes, gt_future, future_valid
            )
        dets = None
        if c.roi_detections > 0:
            dets = self._decode(logits.detach(), codes.detach())
        return {**detection, **self.second_stage_losses(batch, feats, motion, dets)}

    def second_stage_losses(
        self,
        batch: dict[str, torch.Tensor],
        feats: torch.Tensor,
        motion: torch.Tensor | None,
        dets: Decoded | None,
    ) -> dict[str, torch.Tensor]:
        """The trajectory terms of a batch, from first-stage outputs (:meth:`first_stage`) and
        their decoded detections (:meth:`decode`; None: ground-truth RoIs only).

        Batch keys: ``gt_boxes``, ``gt_valid``, ``gt_future``, ``gt_future_valid``,
        ``gt_inside``, ``drivable`` (and ``gt_classes`` where present; ``history``
        ``(B, T_h, n_x, n_y)`` or ``lidar`` with ``history_roi``).
        """
        c = self.config
        gt_boxes = batch["gt_boxes"].float()
        gt_valid = batch["gt_valid"].bool() & (self.labels_of(batch) >= 0)
        gt_future = torch.nan_to_num(batch["gt_future"].float())
        future_valid = batch["gt_future_valid"].bool()

        # Second stage on the ground-truth actors with a future: each one's RoI is the model's
        # own matched detection (with probability roi_detections, where one matches) or its
        # jittered ground-truth box.
        use = gt_valid & future_valid.any(-1)
        batch_index, actor = torch.nonzero(use, as_tuple=True)
        rois = torch.nan_to_num(gt_boxes[batch_index, actor])
        if c.roi_jitter_xy > 0 or c.roi_jitter_theta > 0:
            noise = torch.randn(rois.shape[0], 3, device=rois.device)
            rois = rois.clone()
            rois[:, :2] += noise[:, :2] * c.roi_jitter_xy
            rois[:, 4] += noise[:, 2] * c.roi_jitter_theta
        if c.roi_detections > 0 and dets is not None and rois.shape[0] > 0:
            rois = self._detection_rois(dets, gt_boxes, use, batch_index, actor, rois)
        pred = self.predict_trajectories(
            feats, rois, batch_index, motion, batch.get("lidar"), batch.get("history")
        ).float()
        with torch.autocast(pred.device.type, enabled=False):  # the losses run in float32
            terms = trajectory_terms(
                pred,
                gt_future[batch_index, actor],
                future_valid[batch_index, actor],
                batch["gt_inside"].float()[batch_index, actor],
                batch["drivable"].float(),
                batch_index,
                self.grid,
                self.loss_config,
            )
        return terms

    def labels_of(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """int64 ``[B, A]``: the model's class of each ground-truth slot (``batch["gt_classes"]``,
        ``ACTOR_CLASSES`` indices; every slot a vehicle without it), -1 for a class it does not
        detect."""
        valid = batch["gt_valid"]
        if "gt_classes" not in batch:
            label = 0 if "vehicle" in self.config.classes else -1
            return torch.full(valid.shape, label, dtype=torch.long, device=valid.device)
        classes = batch["gt_classes"].long().clamp(0, len(ACTOR_CLASSES) - 1)
        return self.class_of_actor[classes]

    def _motion_term(
        self,
        motion: torch.Tensor,
        assigned: torch.Tensor,
        gt_boxes: torch.Tensor,
        gt_future: torch.Tensor,
        future_valid: torch.Tensor,
    ) -> torch.Tensor:
        """First-stage trajectory loss: at every positive cell, the vanilla waypoint loss of the
        cell's trajectory (in its actor's frame) against that actor's future, mean per valid
        waypoint."""
        b_idx, i_idx, j_idx = torch.nonzero(assigned >= 0, as_tuple=True)
        if b_idx.numel() == 0:
            return motion.float().sum() * 0.0
        a_idx = assigned[b_idx, i_idx, j_idx]
        local = self._local_motion(motion.permute(0, 2, 3, 1)[b_idx, i_idx, j_idx])
        ref = gt_boxes[b_idx, a_idx]
        pred = actor_to_ego(ref, local)
        valid = future_valid[b_idx, a_idx]
        with torch.autocast(pred.device.type, enabled=False):
            per = vanilla(pred.float(), gt_future[b_idx, a_idx], valid)
        return per.sum() / valid.sum().clamp(min=1)

    def _decode(self, logits: torch.Tensor, codes: torch.Tensor) -> Decoded:
        """First-stage outputs -> per-sample ``(scores, boxes, labels)`` after class-aware NMS,
        with the config's decoding settings (inference and the detection RoIs of training
        alike); ``labels`` index ``config.classes``."""
        c = self.config
        return detect(
            logits,
            codes,
            self.grid,
            self.stride,
            score_threshold=c.score_threshold,
            pre_nms_top_k=c.pre_nms_top_k,
            nms_iou=c.nms_iou,
            max_detections=c.max_detections,
        )

    @torch.no_grad()
    def _detection_rois(
        self,
        dets: Decoded,
        gt_boxes: torch.Tensor,
        use: torch.Tensor,
        batch_index: torch.Tensor,
        actor: torch.Tensor,
        rois: torch.Tensor,
    ) -> torch.Tensor:
        """Replace RoIs by the matched detections (IoU >= 0.5, greedy by score, any class) of
        their actors, each with probability ``roi_detections``."""
        c = self.config
        out = rois.clone()
        take = torch.rand(rois.shape[0], device=rois.device) < c.roi_detections
        row = {(int(b), int(a)): k for k, (b, a) in enumerate(zip(batch_index, actor))}
        for b, (scores, boxes, _) in enumerate(dets):
            slots = torch.nonzero(use[b], as_tuple=True)[0]
            if boxes.shape[0] == 0 or slots.numel() == 0:
                continue
            match = match_detections(boxes.cpu(), scores.cpu(), gt_boxes[b, slots].cpu())
            for d, m in enumerate(match.tolist()):
                if m >= 0:
                    k = row[(b, int(slots[m]))]
                    if take[k]:
                        out[k] = boxes[d].to(out.dtype)
        return out

    @torch.no_grad()
    def _detect(
        self,
        feats: torch.Tensor,
        logits: torch.Tensor,
        codes: torch.Tensor,
        motion: torch.Tensor | None,
        lidar: torch.Tensor | None = None,
        decoded: Decoded | None = None,
    ) -> list[Detections]:
        """Detections with their trajectories; ``decoded``: :meth:`decode`'s output of these
        ``logits`` and ``codes`` when the caller has it (None: decoded here)."""
        dets = self._decode(logits.float(), codes.float()) if decoded is None else decoded
        rois = torch.cat([b for _, b, _ in dets]) if dets else feats.new_zeros((0, 5))
        batch_index = torch.cat(
            [
                torch.full((b.shape[0],), i, dtype=torch.long, device=feats.device)
                for i, (_, b, _) in enumerate(dets)
            ]
        )
        traj = self.predict_trajectories(feats, rois, batch_index, motion, lidar).float()
        out: list[Detections] = []
        start = 0
        for scores, boxes, labels in dets:
            k = boxes.shape[0]
            groups = self.group_of_label[labels]
            out.append(Detections(scores, boxes, traj[start : start + k], groups))
            start += k
        return out
