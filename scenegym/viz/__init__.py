"""Rerun replays: scenes, LiDAR, ground truth, BEV tensors, predictions and training curves.

All logging goes through ``log_*`` functions over hierarchical entities (``world/map/...``,
``world/ego``, ``world/lidar``, ``world/actors/gt``, ``world/actors/gt_future``,
``world/predictions/...``, ``bev/...``, ``metrics/...``) on the timelines ``frame`` (sequence)
and ``time`` (duration). Files are written atomically (a temporary name, then a rename).
"""

from __future__ import annotations

from scenegym.viz.cli import replay_scene_to_rrd
from scenegym.viz.log import (
    DEFAULT_LIDAR_VOXEL,
    lidar_to_world,
    log_bev,
    log_frame,
    log_map,
    log_predictions,
    log_scene,
    log_scene_static,
    voxel_downsample,
    voxel_downsample_reference,
)
from scenegym.viz.recorder import RerunRecorder
from scenegym.viz.recording import (
    FRAME_TIMELINE,
    TIME_TIMELINE,
    Recording,
    default_blueprint,
    new_recording,
    set_frame,
)
from scenegym.viz.scalars import STEP_TIMELINE, ScalarLogger

__all__ = [
    "DEFAULT_LIDAR_VOXEL",
    "FRAME_TIMELINE",
    "STEP_TIMELINE",
    "TIME_TIMELINE",
    "Recording",
    "RerunRecorder",
    "ScalarLogger",
    "default_blueprint",
    "lidar_to_world",
    "log_bev",
    "log_frame",
    "log_map",
    "log_predictions",
    "log_scene",
    "log_scene_static",
    "new_recording",
    "replay_scene_to_rrd",
    "set_frame",
    "voxel_downsample",
    "voxel_downsample_reference",
]
