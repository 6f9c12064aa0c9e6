"""``RerunRecorder``: a Gymnasium wrapper that records each episode to an ``.rrd`` file."""

from __future__ import annotations

import numbers
import os
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
import rerun as rr

from scenegym.scene import Scene
from scenegym.viz.log import (
    DEFAULT_LIDAR_VOXEL,
    log_bev,
    log_frame,
    log_predictions,
    log_scene_static,
)
from scenegym.viz.recording import Recording, new_recording, set_frame

__all__ = ["RerunRecorder"]

_BOX_KEYS = ("boxes", "pred_boxes", "detections")
_TRAJ_KEYS = ("trajectories", "pred_traj", "waypoints")
_ORFP_KEYS = ("orfp_flags", "orfp")


def _first(mapping: Any, keys: tuple[str, ...]) -> Any:
    if not isinstance(mapping, dict):
        return None
    for k in keys:
        if k in mapping:
            return mapping[k]
    return None


class RerunRecorder(gymnasium.Wrapper):
    """Record every episode of a ``scenegym/ScenePrediction-v0`` env to a Rerun file.

    At ``reset`` the episode's scene (``env.unwrapped.scene``) is logged as static data and its
    first frame; each ``step`` logs the new frame, the observation's BEV tensors, the action's
    detections and trajectories (``world/predictions/agent``, those at or above the env's
    ``reward_config.score_threshold``; off-road false positives in red where ``info`` or
    ``info["metrics"]`` holds ``orfp_flags [K, T_f]``) and the reward and numeric info and
    ``info["metrics"]`` entries (``metrics/env/*``). An episode's file is written (atomically) when it ends, at the next
    ``reset`` or at ``close``.

    Args:
        env: the environment; its unwrapped env must expose ``scene`` (a ``Scene``), and the
            frame of each observation must be ``env.unwrapped.frame`` or ``info["frame"]``.
        path: the ``.rrd`` file. With a ``{episode}`` field (``"ep{episode:03d}.rrd"``) each
            episode gets its own file; without one, each episode replaces the previous file.
        app_id: the Rerun application id.
        with_lidar: log the LiDAR sweeps.
        with_bev: log the observation's BEV tensors (``bev/*``).
        lidar_voxel: LiDAR thinning voxel [m]; None keeps every return.
    """

    def __init__(
        self,
        env: gymnasium.Env,
        path: str | os.PathLike[str],
        *,
        app_id: str = "scenegym-env",
        with_lidar: bool = True,
        with_bev: bool = True,
        lidar_voxel: float | None = DEFAULT_LIDAR_VOXEL,
    ) -> None:
        super().__init__(env)
        self.path_pattern = str(path)
        if not self.path_pattern.endswith(".rrd"):
            raise ValueError(f"path must end in '.rrd', got {self.path_pattern!r}")
        self.app_id = app_id
        self.with_lidar = with_lidar
        self.with_bev = with_bev
        self.lidar_voxel = lidar_voxel
        self.episode = -1
        self.frame = -1  # the frame of the last observation
        self.rec: Recording | None = None
        self.written: list[Path] = []

    # -- helpers --
    def _scene(self) -> Scene:
        scene = getattr(self.env.unwrapped, "scene", None)
        if not isinstance(scene, Scene):
            raise ValueError(
                "RerunRecorder needs env.unwrapped.scene to be a scenegym Scene after reset, "
                f"got {type(scene).__name__}"
            )
        return scene

    def _frame(self, info: dict[str, Any]) -> int:
        frame = getattr(self.env.unwrapped, "frame", None)
        if frame is None:
            frame = info.get("frame")
        if frame is None:
            raise ValueError("RerunRecorder needs env.unwrapped.frame or info['frame']")
        return int(frame)

    def _finish(self) -> None:
        if self.rec is not None:
            self.written.append(self.rec.close())
            self.rec = None

    def _log_obs(self, scene: Scene, frame: int, obs: Any) -> None:
        assert self.rec is not None
        log_frame(self.rec, scene, frame, with_lidar=self.with_lidar, lidar_voxel=self.lidar_voxel)
        if self.with_bev and isinstance(obs, dict) and {"lidar", "map", "drivable"} <= set(obs):
            sample = type("Bev", (), {k: obs[k] for k in ("lidar", "map", "drivable")})
            preset = getattr(self.env.unwrapped, "preset", scene.preset)
            log_bev(self.rec, sample, preset=preset)

    def _log_action(self, scene: Scene, frame: int, action: Any, info: dict[str, Any]) -> None:
        assert self.rec is not None
        boxes = _first(action, _BOX_KEYS)
        traj = _first(action, _TRAJ_KEYS)
        scores = _first(action, ("scores",))
        if boxes is None or traj is None or scores is None:
            return
        boxes, traj, scores = np.asarray(boxes), np.asarray(traj), np.asarray(scores)
        flags = _first(info, _ORFP_KEYS)
        if flags is None:
            flags = _first(info.get("metrics"), _ORFP_KEYS)
        flags = np.asarray(flags, bool) if flags is not None else None
        if flags is not None and flags.shape != traj.shape[:2]:
            flags = None
        valid = _first(action, ("valid", "mask"))
        if valid is not None:
            keep = np.asarray(valid, bool).reshape(-1)
            boxes, traj, scores = boxes[keep], traj[keep], scores[keep]
            flags = flags[keep] if flags is not None else None
        log_predictions(
            self.rec,
            frame,
            scene.ego_pose(frame),
            boxes,
            traj,
            scores,
            orfp_flags=flags,
            name="agent",
            dt=scene.dt,
            score_threshold=self._score_threshold(),
        )

    def _score_threshold(self) -> float | None:
        config = getattr(self.env.unwrapped, "reward_config", None)
        value = getattr(config, "score_threshold", None)
        return None if value is None else float(value)

    def _log_scalars(self, frame: int, reward: SupportsFloat, info: dict[str, Any]) -> None:
        assert self.rec is not None
        set_frame(self.rec, frame, self._scene().dt)
        self.rec.log("metrics/env/reward", rr.Scalars(float(reward)))
        # Numbers at the top of info and in info["metrics"] (the env's score of the action).
        values = {k: v for k, v in info.items() if k not in ("frame", "metrics")}
        metrics = info.get("metrics")
        if isinstance(metrics, dict):
            values.update(metrics)
        for key, value in values.items():
            if isinstance(value, numbers.Real) and not isinstance(value, bool) and key != "reward":
                entity = f"metrics/env/{rr.escape_entity_path_part(str(key))}"
                self.rec.log(entity, rr.Scalars(float(value)))

    # -- gymnasium API --
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        self._finish()
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode += 1
        path = self.path_pattern.format(episode=self.episode)
        scene = self._scene()
        self.rec = new_recording(
            self.app_id, path, recording_id=f"{scene.scenario}-{scene.seed}-ep{self.episode}"
        )
        log_scene_static(self.rec, scene)
        self.frame = self._frame(info)
        self._log_obs(scene, self.frame, obs)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        if self.rec is None:
            raise ValueError("RerunRecorder.step called before reset")
        scene = self._scene()
        obs, reward, terminated, truncated, info = self.env.step(action)
        # The action answers the frame it was computed on: log it there.
        self._log_action(scene, self.frame, action, info)
        self._log_scalars(self.frame, reward, info)
        self.frame = self._frame(info)
        if not (terminated or truncated):
            self._log_obs(scene, self.frame, obs)
        else:
            self._finish()
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        self._finish()
        super().close()
