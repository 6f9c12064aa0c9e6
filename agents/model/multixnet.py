"""The full MultiXNet-style model: backbone, first-stage detection, second-stage prediction.

Training mode (torchvision detection style): ``model(batch)`` returns a dict of named, weighted
loss terms whose sum is the training loss. Eval mode: ``model(batch)`` returns one dict per
sample with ``scores [K]``, ``boxes [K, 5]`` and ``trajectories [K, T_f, 5]`` (ego frame).
"""

from __future__ import annotations

import torch
from torch import nn

from agents.config import LossConfig, ModelConfig
from agents.losses import detection_terms, trajectory_terms
from agents.model.backbone import BEVBackbone
from agents.model.detection import DetectionHead, build_targets, detect
from agents.model.roi import rotated_roi_features
from agents.model.trajectory import TrajectoryHead, actor_to_ego
from scenegym.geometry import Grid
from scenegym.presets import get_preset
from scenegym.records import Detections

__all__ = ["MultiXNet"]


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
        self.det_head = DetectionHead(config.fpn_channels, config.prior_prob)
        self.traj_head = TrajectoryHead(
            config.fpn_channels,
            config.roi_samples,
            self.t_future,
            config.traj_hidden,
            config.traj_scale,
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

    def predict_trajectories(
        self, feats: torch.Tensor, rois: torch.Tensor, batch_index: torch.Tensor
    ) -> torch.Tensor:
        """Second stage: ``[K, T_f, 5]`` ego-frame waypoints for RoIs ``[K, 5]``."""
        roi_feats = self._roi_features(feats, rois, batch_index)
        local = self.traj_head(roi_feats, rois)
        return actor_to_ego(rois.float(), local)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor] | list[Detections]:
        feats = self.backbone(self._inputs(batch))
        logits, codes = self.det_head(feats)
        if self.training:
            return self._losses(batch, feats, logits, codes)
        return self._detect(feats, logits, codes)

    def _losses(
        self,
        batch: dict[str, torch.Tensor],
        feats: torch.Tensor,
        logits: torch.Tensor,
        codes: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        c = self.config
        gt_boxes = batch["gt_boxes"].float()
        gt_valid = batch["gt_valid"].bool()
        logits = logits.float()
        codes = codes.float()
        assigned, target_codes = build_targets(
            gt_boxes, gt_valid, self.grid, self.stride, (logits.shape[-2], logits.shape[-1])
        )
        detection = detection_terms(
            logits,
            codes,
            assigned,
            target_codes,
            focal_alpha=c.focal_alpha,
            focal_gamma=c.focal_gamma,
            box_weight=c.box_weight,
        )

        # Second stage on the ground-truth actors (jittered), which are the matched detections.
        future_valid = batch["gt_future_valid"].bool()
        use = gt_valid & future_valid.any(-1)
        batch_index, actor = torch.nonzero(use, as_tuple=True)
        rois = torch.nan_to_num(gt_boxes[batch_index, actor])
        if self.training and (c.roi_jitter_xy > 0 or c.roi_jitter_theta > 0):
            noise = torch.randn(rois.shape[0], 3, device=rois.device)
            rois = rois.clone()
            rois[:, :2] += noise[:, :2] * c.roi_jitter_xy
            rois[:, 4] += noise[:, 2] * c.roi_jitter_theta
        pred = self.predict_trajectories(feats, rois, batch_index).float()
        with torch.autocast(pred.device.type, enabled=False):  # the losses run in float32
            terms = trajectory_terms(
                pred,
                torch.nan_to_num(batch["gt_future"].float()[batch_index, actor]),
                future_valid[batch_index, actor],
                batch["gt_inside"].float()[batch_index, actor],
                batch["drivable"].float(),
                batch_index,
                self.grid,
                self.loss_config,
            )
        return {**detection, **terms}

    @torch.no_grad()
    def _detect(
        self, feats: torch.Tensor, logits: torch.Tensor, codes: torch.Tensor
    ) -> list[Detections]:
        c = self.config
        dets = detect(
            logits.float(),
            codes.float(),
            self.grid,
            self.stride,
            score_threshold=c.score_threshold,
            pre_nms_top_k=c.pre_nms_top_k,
            nms_iou=c.nms_iou,
            max_detections=c.max_detections,
        )
        rois = torch.cat([b for _, b in dets]) if dets else feats.new_zeros((0, 5))
        batch_index = torch.cat(
            [
                torch.full((b.shape[0],), i, dtype=torch.long, device=feats.device)
                for i, (_, b) in enumerate(dets)
            ]
        )
        traj = self.predict_trajectories(feats, rois, batch_index).float()
        out: list[Detections] = []
        start = 0
        for scores, boxes in dets:
            k = boxes.shape[0]
            out.append(Detections(scores, boxes, traj[start : start + k]))
            start += k
        return out
