"""The MultiXNet-style network: BEV backbone, detection head with rotated NMS, rotated RoI
features and the trajectory head."""

from agents.model.backbone import BEVBackbone
from agents.model.detection import DetectionHead, build_targets, decode_boxes, detect, encode_boxes
from agents.model.multixnet import FirstStageSource, MultiXNet
from agents.model.roi import rotated_roi_features
from agents.model.rotated import box_iou_rotated, nms_rotated, nms_rotated_reference
from agents.model.trajectory import TrajectoryHead, actor_to_ego

__all__ = [
    "BEVBackbone",
    "DetectionHead",
    "FirstStageSource",
    "MultiXNet",
    "TrajectoryHead",
    "actor_to_ego",
    "box_iou_rotated",
    "build_targets",
    "decode_boxes",
    "detect",
    "encode_boxes",
    "nms_rotated",
    "nms_rotated_reference",
    "rotated_roi_features",
]
