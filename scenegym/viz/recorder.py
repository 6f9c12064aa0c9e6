"""``RerunRecorder``: a Gymnasium wrapper recording each prediction-env episode to an ``.rrd`` file.

The replay holds what ``scenegym.viz.log_scene`` logs of the episode's scene, frame by frame as
the agent steps, plus the agent's detections and trajectories at the frame they answer, the
env's off-road flags, and the reward and metrics of each step.
"""

from __future__ import annotations

import numbers
import os
import types
from collections.abc import Mapping
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium
import rerun as rr

from scenegym.presets import get_preset
from scenegym.records import Detections
from scenegym.scene import Scene
from scenegym.viz.bev import log_bev
from scenegym.viz.points import DEFAULT_LIDAR_VOXEL
from scenegym.viz.predictions import log_predictions
from scenegym.viz.recording import Recording, new_recording, set_frame
from scenegym.viz.scene import log_frame, log_scene_static

__all__ = ["RerunRecorder"]


class RerunRecorder(gymnasium.Wrapper):
    """Record every episode of a ``scenegym/ScenePrediction-v0`` env to a Rerun file.

    At ``reset`` the episode's scene (``env.unwrapped.scene``) is logged as static data and its
    first frame. Each ``step`` logs, at the frame the action answers: the action as the env reads
    it (``Detections.from_action(action, max_detections, preset.t_future)``: in their class's
    colour and labelled with it when the action has ``classes``) under
    ``world/predictions/agent``, those at or above the env's ``reward_config.score_threshold``,
    with the off-road false positives of ``info["metrics"]["orfp_flags"]`` (bool ``[K, T_f]``)
    in red; the reward and the numeric entries of ``info`` and ``info["metrics"]``
    (``metrics/env/*``). Then the new frame and the observation's BEV tensors. An episode's file
    is written (atomically) when it ends, at the next ``reset`` or at ``close``.

    Args:
        env: the environment; its unwrapped env must expose ``max_detections`` (``K``),
            ``preset`` (a preset or its name) and, after ``reset``, ``scene`` (a ``Scene``) and
            ``frame`` (the frame of the last observation; else ``info["frame"]``).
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
        inner = env.unwrapped
        k = getattr(inner, "max_detections", None)
        preset = getattr(inner, "preset", None)
        if k is None or preset is None:
            raise ValueError(
                "RerunRecorder needs env.unwrapped.max_detections and env.unwrapped.preset "
                "(a scenegym/ScenePrediction-v0 env)"
            )
        self._preset = get_preset(preset)
        self._max_detections = int(k)
        self.app_id = app_id
        self.with_lidar = with_lidar
        self.with_bev = with_bev
        self.lidar_voxel = lidar_voxel
        self.episode = -1
        self.frame = -1  # the frame of the last observation
        self.rec: Recording | None = None
        self.written: list[Path] = []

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

    def _log_obs(self, scene: Scene, frame: int, obs: dict[str, Any]) -> None:
        assert self.rec is not None
        log_frame(self.rec, scene, frame, with_lidar=self.with_lidar, lidar_voxel=self.lidar_voxel)
        if self.with_bev:
            sample = types.SimpleNamespace(
                lidar=obs["lidar"], map=obs["map"], drivable=obs["drivable"]
            )
            log_bev(self.rec, sample, preset=self._preset)

    def _log_action(self, scene: Scene, frame: int, action: Any, info: dict[str, Any]) -> None:
        assert self.rec is not None
        det = Detections.from_action(action, self._max_detections, self._preset.t_future)
        metrics = info.get("metrics")
        flags = metrics.get("orfp_flags") if isinstance(metrics, Mapping) else None
        log_predictions(
            self.rec,
            frame,
            scene.ego_pose(frame),
            det,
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
        if isinstance(metrics, Mapping):
            values.update(metrics)
        for key, value in values.items():
            if isinstance(value, numbers.Real) and not isinstance(value, bool) and key != "reward":
                entity = f"metrics/env/{rr.escape_entity_path_part(str(key))}"
                self.rec.log(entity, rr.Scalars(float(value)))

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
