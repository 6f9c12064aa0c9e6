"""A ``Scene`` in a replay: its static part once, then per frame the SDV, LiDAR and ground truth.

Static: ``world`` view coordinates (z up), class and material legends, the map
(:func:`scenegym.viz.map.log_map`), the SDV box ``world/ego/box`` (in the ego frame) and the
styles of the ``metrics/scene/*`` series. Per frame, on the ``frame`` and ``time`` timelines:
``world/ego`` (the SDV's Transform3D), ``world/lidar`` (the sweep in the world), ``world/actors/gt``
(one batched Boxes3D of the valid actors other than the SDV, labelled with class and id),
``world/actors/gt_future`` (their future centres as strips), the scalars
``metrics/scene/{ego_speed,actors,lidar_points}``, ``world/lights`` (the stop line of each
signalised approach, coloured by its light: green, yellow, red; scenes with traffic lights only)
and optionally the BEV images
(:func:`scenegym.viz.bev.log_bev`). All 3D entities are in the world frame, metres.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import rerun as rr

from scenegym.bev import featurize, traffic_light_arrays
from scenegym.geometry import boxes_world_to_frame
from scenegym.presets import Preset, get_preset
from scenegym.progress import progress as progress_bar
from scenegym.scene import ACTOR_CLASSES, MATERIALS, Scene
from scenegym.sensors import ground_lift
from scenegym.sweeps import SweepHistory
from scenegym.viz.bev import log_bev
from scenegym.viz.map import log_map
from scenegym.viz.palette import (
    CLASS_COLORS,
    EGO_COLOR,
    GT_FUTURE_COLOR,
    LIGHT_COLORS,
    MATERIAL_COLORS,
    PARKED_COLOR,
)
from scenegym.viz.points import COLOR_BY, DEFAULT_LIDAR_VOXEL, log_lidar
from scenegym.viz.recording import set_frame
from scenegym.viz.shapes import boxes3d, future_strips, yaw_quaternions

__all__ = ["log_frame", "log_lights", "log_scene", "log_scene_static", "stop_line_strips"]

_DEFAULT_EGO_SIZE = (4.5, 1.9)  # [m] (length, width) of an SDV whose box is never valid
_DEFAULT_T_FUTURE = 30  # future waypoints drawn for a scene of an unknown preset
_GT_FUTURE_Z = 0.1  # [m] height of the ground-truth strips
_LIGHT_Z = 0.15  # [m] height of the stop lines
_LIGHT_RADIUS = 0.2  # [m] half-thickness of the stop lines


def stop_line_strips(boxes: np.ndarray, z: float = _LIGHT_Z) -> np.ndarray:
    """float32 ``[N, 2, 3]``: the front edge (the stop line) of each stop-line strip box
    ``[N, 5]``, across the lane, at height ``z``."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
    front = b[:, :2] + 0.5 * b[:, 2:3] * np.stack([c, s], axis=-1)
    side = 0.5 * b[:, 3:4] * np.stack([-s, c], axis=-1)
    out = np.empty((b.shape[0], 2, 3), dtype=np.float32)
    out[:, 0, :2] = front + side
    out[:, 1, :2] = front - side
    out[:, :, 2] = z
    return out


def log_lights(rec: rr.RecordingStream, scene: Scene, frame: int) -> int:
    """Log ``world/lights`` at the current time: the stop lines of the signalised approaches,
    coloured by their light at ``frame`` (``LIGHT_COLORS``). Returns the number of stop lines
    logged (0, and nothing logged, for a scene without traffic lights)."""
    arrays = traffic_light_arrays(scene)
    if arrays is None or arrays[1].shape[0] == 0:
        return 0
    lights, boxes, arms = arrays
    states = lights[int(frame), arms]
    colors = np.asarray(LIGHT_COLORS, dtype=np.uint8)[states]
    rec.log(
        "world/lights",
        rr.LineStrips3D(stop_line_strips(boxes), colors=colors, radii=_LIGHT_RADIUS),
    )
    return int(boxes.shape[0])


def log_scene_static(
    rec: rr.RecordingStream, scene: Scene, *, meshes: bool = True, static: bool = True
) -> None:
    """Everything about a scene that does not change: axes, legends, map, SDV box, series styles.

    Args:
        rec: the recording.
        scene: the scene.
        meshes: log the filled map layers as meshes too.
        static: log the map and the SDV box as static data; False logs them at the current
            time, for a recording of several scenes one after the other on one timeline.
    """
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    legend = rr.AnnotationContext(
        [(i, name, CLASS_COLORS[i]) for i, name in enumerate(ACTOR_CLASSES)]
    )
    rec.log("world/actors", legend, static=True)
    rec.log("world/predictions", legend, static=True)
    rec.log(
        "world/map/structures",
        rr.AnnotationContext([(i, m, MATERIAL_COLORS[m]) for i, m in enumerate(MATERIALS)]),
        static=True,
    )
    log_map(rec, scene.map, meshes=meshes, static=static)
    ego = scene.ego_index
    size = scene.boxes[:, ego, 2:4]
    size = size[np.all(np.isfinite(size), axis=-1)]
    length, width = size[0] if size.size else _DEFAULT_EGO_SIZE
    ego_box = np.array([[0.0, 0.0, length, width, 0.0]])
    rec.log(
        "world/ego/box",
        boxes3d(ego_box, np.asarray(scene.z[ego : ego + 1]), colors=[EGO_COLOR], labels=["SDV"]),
        static=static,
    )
    for key, color in (("ego_speed", EGO_COLOR), ("actors", (200, 200, 200))):
        rec.log(f"metrics/scene/{key}", rr.SeriesLines(colors=[color], names=[key]), static=True)
    rec.log("metrics/scene/lidar_points", rr.SeriesLines(names=["lidar_points"]), static=True)


def _t_future(scene: Scene, t_future: int | None) -> int:
    if t_future is not None:
        if int(t_future) != t_future or t_future < 1:
            raise ValueError(f"t_future must be a positive integer, got {t_future!r}")
        return int(t_future)
    try:
        return get_preset(scene.preset).t_future
    except ValueError:
        return _DEFAULT_T_FUTURE


def _actor_labels(scene: Scene, idx: np.ndarray) -> list[str]:
    return [
        f"{ACTOR_CLASSES[int(scene.classes[a])]} #{int(scene.actor_ids[a])}"
        + (" (parked)" if scene.parked[a] else "")
        for a in idx
    ]


def _others(scene: Scene, frame: int) -> np.ndarray:
    """Indices of the actors valid at ``frame``, the SDV excluded."""
    sel = scene.valid[frame].copy()
    sel[scene.ego_index] = False
    return np.flatnonzero(sel)


def _gt_in_grid(scene: Scene, frame: int, preset: Preset) -> tuple[np.ndarray, np.ndarray]:
    """Ego-frame boxes ``[N, 5]`` and futures ``[N, T_f, 5]`` (NaN where invalid) of the actors
    other than the SDV whose centre lies in the grid at ``frame``."""
    pose = scene.ego_pose(frame)
    idx = _others(scene, frame)
    boxes = boxes_world_to_frame(scene.boxes[frame, idx], pose)
    g = preset.grid
    inside = (
        (boxes[:, 0] >= g.x_min)
        & (boxes[:, 0] < g.x_max)
        & (boxes[:, 1] >= g.y_min)
        & (boxes[:, 1] < g.y_max)
    )
    idx, boxes = idx[inside], boxes[inside]
    stop = min(frame + preset.t_future + 1, scene.n_frames)
    future = np.where(
        scene.valid[frame + 1 : stop, idx, None], scene.boxes[frame + 1 : stop, idx], np.nan
    )
    future = boxes_world_to_frame(future.reshape(-1, 5), pose).reshape(future.shape)
    return boxes, future.transpose(1, 0, 2)


def log_frame(
    rec: rr.RecordingStream,
    scene: Scene,
    frame: int,
    *,
    with_lidar: bool = True,
    color_by: str = "height",
    lidar_voxel: float | None = DEFAULT_LIDAR_VOXEL,
    t_future: int | None = None,
    lidar_points: np.ndarray | None = None,
    timeline_frame: int | None = None,
) -> dict[str, int]:
    """Log one frame: SDV pose, LiDAR, ground-truth boxes and futures, per-frame scalars.

    Sets the ``frame`` and ``time`` timelines to this frame.

    Args:
        rec: the recording.
        scene: the scene.
        frame: frame index in ``[0, F)``.
        with_lidar: log the sweep (needs ``scene.lidar_source`` unless ``lidar_points`` given).
        color_by: ``"height"`` or ``"intensity"``.
        lidar_voxel: thin the sweep to one point per voxel of this edge [m]; None or 0 keeps all.
        t_future: ground-truth future waypoints drawn per actor; the preset's ``T_f`` if None.
        lidar_points: float32 ``[P, 4]`` ego-frame sweep to log instead of ``scene.lidar(frame)``.
        timeline_frame: the ``frame`` timeline value to log at; ``frame`` if None (a recording
            of several scenes puts each after the previous one).

    Returns:
        Counts logged: ``{"actors": ..., "lidar_points": ...}``.
    """
    if color_by not in COLOR_BY:
        raise ValueError(f"color_by must be one of {list(COLOR_BY)}, got {color_by!r}")
    if lidar_voxel is not None and lidar_voxel < 0:
        raise ValueError(f"lidar_voxel must be None or >= 0, got {lidar_voxel!r}")
    if isinstance(frame, bool) or int(frame) != frame or not 0 <= frame < scene.n_frames:
        raise ValueError(f"frame must be an integer in [0, {scene.n_frames}), got {frame!r}")
    frame = int(frame)
    tf = _t_future(scene, t_future)
    set_frame(rec, frame if timeline_frame is None else timeline_frame, scene.dt)
    pose = scene.ego_pose(frame)
    rec.log(
        "world/ego",
        rr.Transform3D(
            translation=[pose[0], pose[1], 0.0],
            quaternion=rr.Quaternion(xyzw=yaw_quaternions(pose[2])),
        ),
    )
    n_points = 0
    if with_lidar:
        pts = scene.lidar(frame) if lidar_points is None else np.asarray(lidar_points)
        n_points = log_lidar(rec, pts, pose, color_by=color_by, lidar_voxel=lidar_voxel)

    idx = _others(scene, frame)
    colors = np.array([CLASS_COLORS[c] for c in scene.classes[idx]], dtype=np.uint8).reshape(-1, 3)
    colors[scene.parked[idx]] = PARKED_COLOR
    # Boxes on the ground under them, in the ego frame's heights (z = 0 under the SDV) as the
    # LiDAR points are: a car on a sidewalk's curb or up a slope sits on its returns.
    z = np.array(scene.z[idx], dtype=np.float64).reshape(-1, 2)
    z[:, 0] += ground_lift(scene, frame)[idx]
    rec.log(
        "world/actors/gt",
        boxes3d(
            scene.boxes[frame, idx],
            z,
            colors=colors,
            labels=_actor_labels(scene, idx),
            class_ids=scene.classes[idx].astype(np.uint16),
        ),
    )
    stop = min(frame + tf + 1, scene.n_frames)
    strips = future_strips(
        scene.boxes[frame:stop, idx, :2], scene.valid[frame:stop, idx], _GT_FUTURE_Z
    )
    rec.log("world/actors/gt_future", rr.LineStrips3D(strips, colors=[GT_FUTURE_COLOR]))

    log_lights(rec, scene, frame)
    speed = scene.speeds[frame, scene.ego_index]
    rec.log("metrics/scene/ego_speed", rr.Scalars(float(speed) if np.isfinite(speed) else 0.0))
    rec.log("metrics/scene/actors", rr.Scalars(float(idx.size)))
    if with_lidar:
        rec.log("metrics/scene/lidar_points", rr.Scalars(float(n_points)))
    return {"actors": int(idx.size), "lidar_points": n_points}


def log_scene(
    rec: rr.RecordingStream,
    scene: Scene,
    frames: Iterable[int] | None = None,
    with_lidar: bool = True,
    *,
    color_by: str = "height",
    lidar_voxel: float | None = DEFAULT_LIDAR_VOXEL,
    with_bev: bool = False,
    bev_every: int = 1,
    preset: str | Preset | None = None,
    meshes: bool = True,
    progress: bool = False,
) -> int:
    """Log a whole scene: the static part once, then every frame (or ``frames``).

    Args:
        rec: the recording.
        scene: the scene.
        frames: frame indices to log; all frames if None.
        with_lidar: log the LiDAR sweeps.
        color_by: LiDAR colouring, ``"height"`` or ``"intensity"``.
        lidar_voxel: LiDAR thinning voxel [m]; None or 0 keeps every return.
        with_bev: also featurize each frame (``scenegym.bev.featurize``) and log the BEV images
            with the ground-truth boxes (``bev/gt``).
        bev_every: with ``with_bev``, log the BEV of every this many frames (the viewer shows the
            latest one in between; 2 halves the cost of a replay's BEV).
        preset: preset of the BEV tensors; the scene's preset if None.
        meshes: log the filled map layers as meshes.
        progress: show a progress bar.

    Returns:
        The number of frames logged.
    """
    frame_list = list(range(scene.n_frames)) if frames is None else [int(f) for f in frames]
    for f in frame_list:
        if not 0 <= f < scene.n_frames:
            raise ValueError(f"frames must lie in [0, {scene.n_frames}), got {f}")
    if color_by not in COLOR_BY:
        raise ValueError(f"color_by must be one of {list(COLOR_BY)}, got {color_by!r}")
    if isinstance(bev_every, bool) or not isinstance(bev_every, int) or bev_every < 1:
        raise ValueError(f"bev_every must be a positive integer, got {bev_every!r}")
    pre: Preset | None = None
    history: SweepHistory | None = None
    if with_bev:
        pre = get_preset(preset if preset is not None else scene.preset)
        history = SweepHistory(pre.t_history)

    log_scene_static(rec, scene, meshes=meshes)
    it: Iterable[int] = frame_list
    if progress:
        it = progress_bar(frame_list, desc=f"rerun {scene.scenario}/{scene.seed}", unit="frame")
    for k, f in enumerate(it):
        sweeps = None if history is None else history.window(scene, f)
        log_frame(
            rec,
            scene,
            f,
            with_lidar=with_lidar,
            color_by=color_by,
            lidar_voxel=lidar_voxel,
            lidar_points=None if sweeps is None else sweeps[f],
        )
        if sweeps is not None and k % bev_every == 0:
            assert pre is not None
            sample = featurize(scene, f, pre, sweeps=sweeps)
            gt, gt_future = _gt_in_grid(scene, f, pre)
            log_bev(rec, sample, preset=pre, gt_boxes=gt, gt_future=gt_future)
    return len(frame_list)
