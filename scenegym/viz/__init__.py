"""Rerun replays of scenes, LiDAR, ground truth, BEV tensors, predictions and training curves.

Each ``log_*`` function writes one kind of entity: :mod:`~scenegym.viz.scene` a scene frame by
frame (``world/ego``, ``world/lidar``, ``world/actors/*``), :mod:`~scenegym.viz.map` the vector
map (``world/map/*``), :mod:`~scenegym.viz.bev` the BEV tensors (``bev/*``),
:mod:`~scenegym.viz.predictions` a model's detections (``world/predictions/*``) and
:mod:`~scenegym.viz.scalars` training curves (``metrics/*``), on the timelines ``frame``
(sequence) and ``time`` (duration), or ``step``. :mod:`~scenegym.viz.recording` writes files
atomically (a temporary name, then a rename); :class:`RerunRecorder` records env episodes.
"""

from __future__ import annotations

from scenegym.viz.bev import log_bev
from scenegym.viz.cli import replay_scene_to_rrd
from scenegym.viz.map import log_map
from scenegym.viz.points import (
    DEFAULT_LIDAR_VOXEL,
    lidar_to_world,
    voxel_downsample,
    voxel_downsample_reference,
)
from scenegym.viz.predictions import log_predictions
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
from scenegym.viz.scene import log_frame, log_scene, log_scene_static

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
