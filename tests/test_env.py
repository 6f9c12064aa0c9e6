"""``scenegym/ScenePrediction-v0`` on stored scenes (hand-built dataset) and generated ones."""

from __future__ import annotations

import pickle
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence

import scenegym  # noqa: F401  (registers the env)
from scenegym.envs import ScenePredictionEnv
from scenegym.envs.prediction import clear_scene_cache
from scenegym.envs.reward import RewardConfig
from scenegym.scenario import scenario_names
from scenegym.scene import Scene

ENV_ID = "scenegym/ScenePrediction-v0"


@pytest.fixture(scope="module")
def stored_dir(
    tmp_path_factory: pytest.TempPathFactory,
    hand_scene: Callable[..., Scene],
    write_hand_dataset: Callable[..., Path],
) -> Path:
    scenes = [hand_scene(0), hand_scene(1, n_frames=41, n_actors=4)]
    return write_hand_dataset(tmp_path_factory.mktemp("envds") / "ds", scenes)


def perfect_action(env: ScenePredictionEnv, info: dict) -> dict[str, np.ndarray]:
    """Detections equal to the ground truth, trajectories equal to the ground-truth futures."""
    k = env.max_detections
    gt = info["gt"]
    idx = np.flatnonzero(gt["valid"])[:k]
    action = {
        "scores": np.zeros(k, np.float32),
        "boxes": np.zeros((k, 5), np.float32),
        "trajectories": np.zeros((k, env.preset.t_future, 5), np.float32),
    }
    n = len(idx)
    action["scores"][:n] = 1.0
    action["boxes"][:n] = gt["boxes"][idx]
    fut = np.where(gt["future_valid"][idx][..., None], gt["future"][idx], gt["boxes"][idx][:, None])
    action["trajectories"][:n] = fut
    return action


def assert_same_rollout(a: list[tuple], b: list[tuple]) -> None:
    """Two rollouts (lists of ``reset`` / ``step`` results) are equal exactly, entry by entry:
    observations, rewards, terminated / truncated and infos."""
    assert len(a) == len(b)
    for t, (x, y) in enumerate(zip(a, b, strict=True)):
        assert len(x) == len(y), f"entry {t}"
        for k, (u, v) in enumerate(zip(x, y, strict=True)):
            assert data_equivalence(u, v, exact=True), f"entry {t}, field {k} differs"


def test_check_env_stored(stored_dir: Path) -> None:
    env = gymnasium.make(ENV_ID, dataset=str(stored_dir), max_detections=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_spaces_and_episode(stored_dir: Path) -> None:
    env = ScenePredictionEnv(dataset=stored_dir, max_detections=8)
    obs, info = env.reset(seed=0, options={"scene": 0})
    assert env.observation_space.contains(obs)
    assert obs["lidar"].shape == (8 * 5, 200, 200) and obs["lidar"].dtype == np.uint8
    for space in env.action_space.values():
        assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert info["frame"] == 4 and info["scene_index"] == 0
    steps, terminated = 0, False
    while not terminated:
        obs, reward, terminated, truncated, info = env.step(perfect_action(env, info))
        assert not truncated and isinstance(reward, float)
        # the perfect action: everything matched, no error, nothing off-road
        assert reward == pytest.approx(0.0, abs=1e-5)
        assert info["metrics"]["recall"] == 1.0 and info["metrics"]["orfp_box"] == 0.0
        steps += 1
    assert steps == 45 - 5 - 30 + 1
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())


def test_reward_orders_actions(stored_dir: Path) -> None:
    env = ScenePredictionEnv(dataset=stored_dir, max_detections=8)
    _, info = env.reset(seed=0, options={"scene": 0})
    good = perfect_action(env, info)
    shifted = {k: v.copy() for k, v in good.items()}
    shifted["trajectories"][..., 1] += 4.0  # 4 m sideways: off the road for many waypoints
    empty = {k: np.zeros_like(v) for k, v in good.items()}
    rewards = []
    for action in (good, shifted, empty):
        env.reset(seed=0, options={"scene": 0})
        _, r, _, _, info2 = env.step(action)
        rewards.append(r)
    assert rewards[0] > rewards[1] > rewards[2] >= -(1 + 1 + 0.1)
    env.reset(seed=0, options={"scene": 0})
    _, _, _, _, info2 = env.step(shifted)
    m = info2["metrics"]
    assert m["l2"] == pytest.approx(4.0, abs=1e-4) and m["orfp_box"] > 0
    assert m["reward"] == pytest.approx(-(m["l2_term"] + m["orfp_box"] + 0.1 * m["fp_term"]))


@pytest.mark.parametrize(
    ("field", "mutate", "match"),
    [
        ("scores", lambda a: a["scores"][:-1], "shape"),
        ("boxes", lambda a: a["boxes"].astype(np.float64), "float32"),
        (
            "boxes",
            lambda a: np.where(np.eye(8, 5, dtype=bool), np.nan, a["boxes"]).astype(np.float32),
            "finite",
        ),
        ("trajectories", lambda a: np.full_like(a["trajectories"], np.inf), "finite"),
        ("trajectories", lambda a: a["trajectories"][:, :10], "shape"),
        ("scores", lambda a: a["scores"].tolist(), "numpy array"),
    ],
)
def test_malformed_action(stored_dir: Path, field, mutate, match) -> None:
    env = ScenePredictionEnv(dataset=stored_dir, max_detections=8)
    env.reset(seed=1)
    action = env.action_space.sample()
    action[field] = mutate(action)
    with pytest.raises(ValueError, match=rf"action\['{field}'\].*{match}"):
        env.step(action)
    # nothing broke: a good action still steps
    env.step(env.action_space.sample())
    bad = env.action_space.sample()
    del bad["boxes"]
    with pytest.raises(ValueError, match="keys"):
        env.step(bad)


def test_bad_arguments(stored_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="render_mode"):
        ScenePredictionEnv(dataset=stored_dir, render_mode="human")
    with pytest.raises(ValueError, match="max_detections"):
        ScenePredictionEnv(dataset=stored_dir, max_detections=0)
    with pytest.raises(FileNotFoundError):
        ScenePredictionEnv(dataset=tmp_path / "missing")
    env = ScenePredictionEnv(dataset=stored_dir)
    with pytest.raises(ValueError, match="scene"):
        env.reset(options={"scene": 5})
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"level": 2})
    with pytest.raises(ValueError, match="RewardConfig|score_threshold"):
        RewardConfig(score_threshold=2.0)


def test_pickle_and_render(stored_dir: Path) -> None:
    env = ScenePredictionEnv(dataset=stored_dir, render_mode="rgb_array", max_detections=8)
    obs, info = env.reset(seed=3)
    env.step(perfect_action(env, info))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.shape[0] >= 200
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 3  # road, LiDAR, boxes
    clone = pickle.loads(pickle.dumps(env))
    action = env.action_space.sample()
    assert_same_rollout([env.step(action)], [clone.step(action)])


def test_two_envs_same_rollout_stored(stored_dir: Path) -> None:
    rollouts = []
    for _ in range(2):
        env = ScenePredictionEnv(dataset=stored_dir, max_detections=4)
        env.action_space.seed(5)
        trace = [env.reset(seed=11)]
        for _ in range(25):
            trace.append(env.step(env.action_space.sample()))
            if trace[-1][2]:
                trace.append(env.reset())
        rollouts.append(trace)
    assert_same_rollout(*rollouts)


SHORT_S = 3.6  # 36 frames: T_h + T_f + 1, two steps per episode


@pytest.mark.parametrize("scenario", scenario_names())
def test_check_env_procedural(scenario: str) -> None:
    """The procedural source (scenes generated on the fly) passes check_env, every scenario."""
    env = gymnasium.make(ENV_ID, scenario=scenario, duration_s=SHORT_S, max_detections=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    assert info["scenario"] == scenario and env.observation_space.contains(obs)
    env.close()


def test_two_envs_same_50_step_rollout() -> None:
    rollouts = []
    for _ in range(2):
        clear_scene_cache()  # each env generates its own scenes
        env = gymnasium.make(ENV_ID, scenario="urban", duration_s=6.0, max_detections=4)
        env.action_space.seed(3)
        trace = [env.reset(seed=42)]
        for _ in range(50):
            trace.append(env.step(env.action_space.sample()))
            if trace[-1][2] or trace[-1][3]:
                trace.append(env.reset())
        rollouts.append(trace)
        env.close()
    assert_same_rollout(*rollouts)


def test_procedural_options_and_pickle() -> None:
    env = ScenePredictionEnv(scenario="urban", duration_s=SHORT_S, max_detections=4)
    _, info = env.reset(seed=0, options={"scenario": "highway", "scene": 7})
    assert info["scenario"] == "highway" and info["scene_seed"] == 7
    with pytest.raises(ValueError, match="mars"):
        env.reset(options={"scenario": "mars"})
    with pytest.raises(ValueError, match="scenario"):
        ScenePredictionEnv(scenario="mars")
    _, info = env.reset(seed=1)
    assert info["scenario"] == "urban"
    action = env.action_space.sample()
    clone = pickle.loads(pickle.dumps(env))
    assert_same_rollout([env.step(action)], [clone.step(action)])


def test_async_vector_env_shared_memory() -> None:
    fns = [
        lambda: gymnasium.make(ENV_ID, scenario="urban", duration_s=SHORT_S, max_detections=4)
        for _ in range(2)
    ]
    envs = gymnasium.vector.AsyncVectorEnv(fns, shared_memory=True)
    try:
        obs, infos = envs.reset(seed=[0, 1])
        assert obs["lidar"].shape == (2, 40, 200, 200) and obs["lidar"].dtype == np.uint8
        for _ in range(4):  # crosses an episode end (autoreset)
            obs, rewards, term, trunc, infos = envs.step(envs.action_space.sample())
            assert rewards.shape == (2,) and np.all(np.isfinite(rewards))
        assert envs.observation_space.contains(obs)
    finally:
        envs.close()


def test_render_procedural() -> None:
    env = gymnasium.make(ENV_ID, scenario="roundabout", duration_s=SHORT_S, render_mode="rgb_array")
    env.reset(seed=2)
    img = env.render()
    n_x, n_y = env.unwrapped.preset.grid.shape
    assert img.dtype == np.uint8 and img.shape == (n_x * 2, n_y * 2, 3)
    env.close()
