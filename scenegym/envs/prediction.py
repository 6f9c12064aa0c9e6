"""``scenegym/ScenePrediction-v0``: joint detection + motion prediction as a Gymnasium env.

An episode is one scene; a step is one frame. The observation is the BEV of the frame (LiDAR
occupancy of the last ``T_h`` sweeps, map raster, drivable mask); the action is a fixed-size set
of ``K`` scored detections with ``T_f``-waypoint trajectories in the frame's ego frame; the
reward scores the action against the frame's ground truth (``RewardConfig`` documents it).
"""

from __future__ import annotations

import copy
import math
import os
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from scenegym.bev import BEV_MAP_LAYERS, featurize
from scenegym.dataset.reader import open_dataset
from scenegym.envs.render import render_bev
from scenegym.envs.reward import RewardConfig, check_action, score_action
from scenegym.envs.scenes import clear_scene_cache, generated_scene, prefetch
from scenegym.envs.spaces import CompactBox
from scenegym.presets import Preset, get_preset
from scenegym.records import Detections, Targets
from scenegym.scenario import load_scenario
from scenegym.scene import CLASS_GROUPS, Scene
from scenegym.sweeps import SweepHistory
from scenegym.targets import (
    DEFAULT_DURATION_S,
    DEFAULT_EPISODE_STEPS,
    episode_steps,
    make_targets,
    sample_frames,
)
from scenegym.world import n_frames_for

__all__ = ["DEFAULT_EPISODE_STEPS", "ScenePredictionEnv", "clear_scene_cache", "episode_steps"]

ObsType = dict[str, Any]  # "lidar", "map", "drivable": uint8 arrays
ActType = dict[str, Any]  # "scores", "boxes", "trajectories" (real, read as float32), "classes"

MAX_LENGTH = 30.0  # [m] bound of a detection's length in the action space
MAX_WIDTH = 6.0  # [m]
TRAJ_MARGIN = 150.0  # [m] how far beyond the grid a waypoint may lie (3 s at 50 m/s)


class ScenePredictionEnv(gymnasium.Env[ObsType, ActType]):
    """Score detections and trajectories frame by frame on generated or stored scenes.

    Observation (``spaces.Dict``), all uint8 in ``{0, 1}`` on ``preset.grid`` (ego frame):
        ``lidar [V*T_h, n_x, n_y]`` (channel ``t*V + v``, t = 0 the current sweep),
        ``map [M, n_x, n_y]`` (``scenegym.bev.BEV_MAP_LAYERS``), ``drivable [n_x, n_y]``.

    Action (``spaces.Dict`` of float32 Boxes), ego frame of the observed frame:
        ``scores [K]`` in [0, 1], ``boxes [K, 5]`` ``(x, y, l, w, theta)``,
        ``trajectories [K, T_f, 5]`` the boxes at t = 1..T_f, and ``classes [K]`` (int64,
        ``spaces.MultiDiscrete``) each detection's class as an index into
        ``scenegym.scene.CLASS_GROUPS`` (vehicle, pedestrian, cyclist). Any real-valued arrays
        of these shapes are accepted and cast to float32 (numpy arrays of any integer or float
        dtype, nested lists, torch tensors on any device), classes as integers. ``classes`` may
        be left out (the actions of class-agnostic models): matching then ignores classes; with
        it a detection only matches ground truth of its group (a vehicle any vehicle kind). A
        malformed action (missing or extra key, non-numeric values, wrong shape, NaN or inf, a
        class outside ``CLASS_GROUPS``) raises ``ValueError`` naming the field
        (``scenegym.records.Detections.from_action``).

    Episode: frames ``T_h-1 .. F-1-T_f`` of one scene (those with a full history and future),
    ``episode_steps(F, preset)`` steps; ``terminated`` after the last. The env never truncates;
    ``gymnasium.make`` adds ``TimeLimit(DEFAULT_EPISODE_STEPS)``, the registered
    ``max_episode_steps`` (166: a default 20 s scene at the ``cpu`` preset), which never cuts
    a default episode short (its last step is both terminated and truncated). Episodes of longer
    scenes (``self.max_episode_steps`` above 166) need
    ``gymnasium.make(..., max_episode_steps=env.unwrapped.max_episode_steps)`` (or ``-1``);
    a reset after an episode cut at 166 steps warns once.

    Scenes: ``reset(seed=s)`` starts on scene ``s`` (generated with seed ``s``; with
    ``dataset``, stored scene ``s % n`` of ``n``) and seeds ``np_random`` with ``s``; a
    ``reset()`` without a seed draws the next scene from ``np_random`` (a generation seed in
    ``[0, 2**31 - 1)``, or a stored index), so ``reset(seed=s)`` followed by unseeded resets
    replays the same scenes every time. ``options={"scene": i}`` picks the scene instead (it
    wins over ``seed``, which still seeds ``np_random``). Every reset draws one number from
    ``np_random``, used or not.

    ``info`` (reset and step) holds ``gt`` for the observed frame: ``boxes [A_MAX, 5]``,
    ``future [A_MAX, T_f, 5]``, ``future_valid``, ``inside`` (I*), ``valid``, ``classes``, ``ids``,
    ``parked`` (padded, see ``scenegym.targets.make_targets``), plus ``scenario``,
    ``scene_seed``, ``scene_index`` (stored source, else -1) and ``frame``; a step adds
    ``metrics`` of the action it scored (``score_action``: l2, l2_3s, orfp_box, recall, counts,
    the reward terms, per-detection ``orfp_flags [K, T_f]``, ``matched_gt [K]`` and ``classes
    [K]`` (the action's, -1 without), and per class group ``n_gt_<c>``, ``n_matched_<c>``,
    ``recall_<c>``); ``gt["classes"][metrics["matched_gt"]]`` is the true class of each match
    (an ``ACTOR_CLASSES`` index: ``scenegym.scene.class_group`` gives its group).

    Args:
        scenario: scenario of procedural episodes (``scenegym.world.generate_scene``).
        preset: ``"cpu"`` or ``"paper"`` (or a ``Preset``).
        dataset: a dataset directory; episodes then replay its stored scenes instead.
        max_detections: ``K``.
        render_mode: None or ``"rgb_array"`` (a BEV picture: map, LiDAR, ground truth green,
            kept detections and their trajectories red).
        duration_s: length of generated scenes [s] (shorter scenes make quick tests).
        reward: scoring of an action; default ``RewardConfig()``.
        verify_dataset: check the shard checksums of ``dataset`` at construction (a corrupted
            shard raises ``scenegym.dataset.ChecksumError`` naming it).
        prefetch: generate the scenes of the next ``prefetch`` unseeded resets in the
            background (a worker subprocess; a thread inside a daemonic process such as an
            ``AsyncVectorEnv`` worker) so that those resets need not wait 5-10 s for generation.
            Prefetched scenes are the scenes those resets would generate (generation is
            deterministic): nothing but the time changes. Procedural episodes only. A script
            using it needs the ``if __name__ == "__main__":`` guard of multiprocessing.

    Attributes:
        max_episode_steps: steps of the longest episode (procedural: every episode; stored:
            the longest of the dataset's scenes).
        scenario: the scenario name (with ``dataset``, the manifest's; its TOML is not read).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: str = "urban",
        preset: str | Preset = "cpu",
        dataset: str | os.PathLike[str] | None = None,
        max_detections: int = 32,
        render_mode: str | None = None,
        duration_s: float = DEFAULT_DURATION_S,
        reward: RewardConfig | None = None,
        verify_dataset: bool = True,
        prefetch: int = 0,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        if isinstance(max_detections, bool) or not isinstance(max_detections, (int, np.integer)):
            raise ValueError(f"max_detections must be a positive integer, got {max_detections!r}")
        if max_detections < 1:
            raise ValueError(f"max_detections must be a positive integer, got {max_detections}")
        if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s)):
            raise ValueError(f"duration_s must be a finite number [s], got {duration_s!r}")
        if (
            isinstance(prefetch, bool)
            or not isinstance(prefetch, (int, np.integer))
            or prefetch < 0
        ):
            raise ValueError(f"prefetch must be a non-negative integer, got {prefetch!r}")
        self.preset = get_preset(preset)
        self.render_mode = render_mode
        self.max_detections = int(max_detections)
        self.duration_s = float(duration_s)
        self.reward_config = reward if reward is not None else RewardConfig()
        if not isinstance(self.reward_config, RewardConfig):
            raise ValueError(f"reward must be a RewardConfig, got {type(reward).__name__}")
        min_frames = self.preset.t_history + self.preset.t_future + 1
        if dataset is None and round(self.duration_s / self.preset.dt) < min_frames:
            raise ValueError(
                f"duration_s must give at least T_h + T_f + 1 = {min_frames} frames "
                f"(>= {min_frames * self.preset.dt:.1f} s), got {self.duration_s}"
            )
        self.prefetch = int(prefetch)
        self.dataset_dir = None if dataset is None else os.fspath(dataset)
        self._store: Any = None
        if self.dataset_dir is not None:
            # The manifest holds everything: the scenario's TOML (maybe a path relative to
            # where the dataset was generated) is not read again.
            self._store = open_dataset(self.dataset_dir, verify=verify_dataset)
            self.scenario = _stored_scenario_name(self._store)
            lengths = [episode_steps(f, self.preset) for f in self._store.scene_frames()]
            self.max_episode_steps = max(lengths)
        else:
            self.scenario = _check_scenario(scenario)
            self.max_episode_steps = episode_steps(n_frames_for(self.duration_s), self.preset)
        n_x, n_y = self.preset.grid.shape
        v_th = self.preset.n_z * self.preset.t_history
        self.observation_space = spaces.Dict(
            {
                "lidar": CompactBox(0, 1, (v_th, n_x, n_y), np.uint8),
                "map": CompactBox(0, 1, (len(BEV_MAP_LAYERS), n_x, n_y), np.uint8),
                "drivable": CompactBox(0, 1, (n_x, n_y), np.uint8),
            }
        )
        g, k, t_f = self.preset.grid, self.max_detections, self.preset.t_future
        box_lo = np.array([g.x_min, g.y_min, 0.0, 0.0, -math.pi], np.float32)
        box_hi = np.array([g.x_max, g.y_max, MAX_LENGTH, MAX_WIDTH, math.pi], np.float32)
        margin = np.array([TRAJ_MARGIN, TRAJ_MARGIN, 0, 0, 0], np.float32)
        self.action_space = spaces.Dict(
            {
                "scores": CompactBox(0.0, 1.0, (k,), np.float32),
                "boxes": CompactBox(box_lo, box_hi, (k, 5), np.float32),
                "trajectories": CompactBox(
                    box_lo - margin, box_hi + margin, (k, t_f, 5), np.float32
                ),
                "classes": spaces.MultiDiscrete(np.full(k, len(CLASS_GROUPS), np.int64)),
            }
        )
        self._scene: Scene | None = None
        self._scene_key: tuple[Any, ...] | None = None
        self._frames: range = range(0)
        self._frame = -1
        self._sweeps = SweepHistory(self.preset.t_history)
        self._obs_cache: tuple[int, Any] | None = None
        self._last_action: Detections | None = None
        self._prefetched: set[tuple[Any, ...]] = set()
        self._steps = 0  # steps of the current episode
        self._warned_time_limit = False

    # Pickling: scenes are regenerated (or re-read) from their key, exactly.
    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_scene"] = None
        state["_sweeps"] = SweepHistory(self.preset.t_history)
        state["_obs_cache"] = None
        state["_prefetched"] = set()
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self._scene_key is not None:
            self._scene = self._load_scene(self._scene_key)

    def _load_scene(self, key: tuple[Any, ...]) -> Scene:
        if key[0] == "stored":
            return self._store.scene(key[1])
        _, scenario, seed = key
        return generated_scene(scenario, seed, self.preset.name, self.duration_s)

    @property
    def frame(self) -> int:
        """The frame of the last observation (-1 before the first reset)."""
        return self._frame

    @property
    def scene(self) -> Scene | None:
        """The scene of the current episode (None before the first reset)."""
        return self._scene

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsType, dict[str, Any]]:
        """Start an episode on a new scene.

        Args:
            seed: the scene: generated with seed ``seed`` (procedural) or stored scene
                ``seed % n`` (with ``dataset``); it also seeds ``self.np_random``, from which
                the scenes of later unseeded resets are drawn.
            options: ``{"scenario": name}`` picks the scenario of this (procedural) episode;
                ``{"scene": i}`` picks stored scene ``i`` (with ``dataset``) or uses ``i`` as
                the generation seed (procedural), whatever ``seed``.
        """
        self._warn_if_time_limited()
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"scenario", "scene"}
        if unknown:
            raise ValueError(f"options may hold 'scenario' and 'scene', got {sorted(unknown)}")
        scenario = self.scenario
        if "scenario" in options:
            if self._store is None:
                scenario = _check_scenario(options["scenario"])
            elif options["scenario"] not in (self.scenario, self._store.config.scenario):
                raise ValueError(
                    f"options['scenario'] must be {self.scenario!r} for the stored dataset "
                    f"{self.dataset_dir!r}, got {options['scenario']!r}"
                )
        draw = int(self.np_random.integers(0, 2**31 - 1))
        if seed is not None:
            draw = int(seed)
        scene_opt = options.get("scene")
        if scene_opt is not None and (
            isinstance(scene_opt, bool) or not isinstance(scene_opt, (int, np.integer))
        ):
            raise ValueError(f"options['scene'] must be an integer, got {scene_opt!r}")
        if self._store is not None:
            n = len(self._store)
            index = draw % n if scene_opt is None else int(scene_opt)
            if not 0 <= index < n:
                raise ValueError(f"options['scene'] must be in [0, {n}), got {index}")
            key: tuple[Any, ...] = ("stored", index)
        else:
            if scene_opt is not None and int(scene_opt) < 0:
                raise ValueError(f"options['scene'] must be a non-negative seed, got {scene_opt}")
            key = ("procedural", scenario, draw if scene_opt is None else int(scene_opt))
        if key != self._scene_key or self._scene is None:
            self._scene = self._load_scene(key)
            self._scene_key = key
            self._sweeps.clear()
            self._obs_cache = None
        if self.prefetch and self._store is None:
            self._prefetch_next()
        t_h, t_f = self.preset.t_history, self.preset.t_future
        self._frames = sample_frames(self._scene.n_frames, t_h, t_f)
        if len(self._frames) == 0:
            raise ValueError(
                f"scene {key} has {self._scene.n_frames} frames; an episode needs at least "
                f"T_h + T_f + 1 = {t_h + t_f + 1}"
            )
        self._frame = self._frames[0]
        self._steps = 0
        self._last_action = None
        obs, drivable = self._observe(self._frame)
        return obs, self._info(self._frame, drivable)

    def _warn_if_time_limited(self) -> None:
        """Warn once when an episode was left after exactly the registered TimeLimit."""
        cut = (
            self._steps == DEFAULT_EPISODE_STEPS
            and self._scene is not None
            and self._frame <= self._frames[-1]
        )
        if cut and self.spec is not None and not self._warned_time_limit:
            self._warned_time_limit = True
            gymnasium.logger.warn(
                f"an episode was reset after {self._steps} steps, before its end: the TimeLimit "
                f"of max_episode_steps={DEFAULT_EPISODE_STEPS} that gymnasium.make adds "
                f"truncates the episodes of this env, which last up to {self.max_episode_steps} "
                f"steps; pass max_episode_steps={self.max_episode_steps} (or -1) to "
                "gymnasium.make"
            )

    def _prefetch_next(self) -> None:
        """Start generating the scenes of the next ``prefetch`` unseeded resets."""
        rng = copy.deepcopy(self.np_random)  # the draws those resets will make
        seeds = [int(rng.integers(0, 2**31 - 1)) for _ in range(self.prefetch)]
        keys = [(self.scenario, s, self.preset.name, self.duration_s) for s in seeds]
        prefetch(keys, self._prefetched)
        self._prefetched = set(keys)

    def step(self, action: ActType) -> tuple[ObsType, float, bool, bool, dict[str, Any]]:
        if self._scene is None or self._frame < 0:
            raise RuntimeError("call reset() before step()")
        if self._frame > self._frames[-1]:
            raise RuntimeError("the episode has terminated; call reset()")
        act = check_action(action, self.max_detections, self.preset.t_future)
        frame = self._frame
        _, drivable = self._observe(frame)
        targets = self._targets(frame, drivable)
        reward, metrics = score_action(act, targets, drivable, self.preset.grid, self.reward_config)
        self._last_action = act.copy()
        self._frame = frame + 1
        self._steps += 1
        terminated = self._frame > self._frames[-1]
        obs, drivable = self._observe(self._frame)
        info = self._info(self._frame, drivable)
        info["metrics"] = metrics
        return obs, reward, bool(terminated), False, info

    def _observe(self, frame: int) -> tuple[ObsType, np.ndarray]:
        assert self._scene is not None
        if self._obs_cache is not None and self._obs_cache[0] == frame:
            bev = self._obs_cache[1]
        else:
            sweeps = self._sweeps.window(self._scene, frame)
            bev = featurize(self._scene, frame, self.preset, sweeps=sweeps)
            self._obs_cache = (frame, bev)
        obs = {"lidar": bev.lidar.copy(), "map": bev.map.copy(), "drivable": bev.drivable.copy()}
        return obs, bev.drivable

    def _targets(self, frame: int, drivable: np.ndarray) -> Targets:
        assert self._scene is not None
        return make_targets(self._scene, frame, self.preset.grid, self.preset.t_future, drivable)

    def _info(self, frame: int, drivable: np.ndarray) -> dict[str, Any]:
        t = self._targets(frame, drivable)
        assert self._scene is not None and self._scene_key is not None
        return {
            "gt": dict(t),
            "scenario": str(self._scene.scenario),
            "scene_seed": int(self._scene.seed),
            "scene_index": int(self._scene_key[1]) if self._scene_key[0] == "stored" else -1,
            "frame": int(frame),
        }

    def render(self) -> np.ndarray | None:
        """An RGB BEV picture ``uint8 [H, W, 3]`` (x forward is up, y left is left)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called with render_mode=None; pass render_mode")
            return None
        if self._scene is None:
            raise RuntimeError("call reset() before render()")
        frame = min(self._frame, self._scene.n_frames - 1)
        obs, drivable = self._observe(frame)
        t = self._targets(frame, drivable)
        return render_bev(
            obs,
            self.preset,
            gt_boxes=t.boxes[t.valid],
            action=self._last_action,
            score_threshold=self.reward_config.score_threshold,
        )

    def close(self) -> None:
        self._scene = None
        self._sweeps.clear()
        self._obs_cache = None
        prefetch([], self._prefetched)
        self._prefetched = set()


def _stored_scenario_name(store: Any) -> str:
    """The scenario name of a stored dataset, from its manifest (as its scenes record it)."""
    config = store.manifest.get("scenario_config")
    name = config.get("name") if isinstance(config, dict) else None
    if name:
        return str(name)
    given = str(store.config.scenario)  # a name, or a TOML path: its stem is the name
    return os.path.splitext(os.path.basename(given))[0] if given.endswith(".toml") else given


def _check_scenario(name: Any) -> str:
    if not isinstance(name, str) or not name:
        raise ValueError(f"scenario must be a scenario name, got {name!r}")
    load_scenario(name)  # raises ValueError listing the known scenarios
    return name
