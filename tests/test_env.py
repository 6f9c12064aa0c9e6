"""``scenegym/ScenePrediction-v0`` on stored scenes (hand-built dataset) and generated ones."""

from __future__ import annotations

import dataclasses
import pickle
import types
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence

import scenegym  # noqa: F401  (registers the env)
from scenegym.dataset import GenerateConfig, generate_dataset
from scenegym.envs import ScenePredictionEnv, check_action, prediction, scenes
from scenegym.envs.prediction import DEFAULT_EPISODE_STEPS, clear_scene_cache
from scenegym.envs.reward import RewardConfig, score_action
from scenegym.records import Detections
from scenegym.scenario import scenario_names
from scenegym.scene import ACTOR_CLASSES, CLASS_GROUPS, Scene, class_group

ENV_ID = "scenegym/ScenePrediction-v0"
VEHICLE, PEDESTRIAN, CYCLIST = (CLASS_GROUPS.index(g) for g in ("vehicle", "pedestrian", "cyclist"))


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
    for key, space in env.action_space.items():
        if key == "classes":
            assert isinstance(space, gymnasium.spaces.MultiDiscrete)
            np.testing.assert_array_equal(space.nvec, [len(CLASS_GROUPS)] * 8)
            continue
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
        ("scores", lambda a: a["scores"][:-1].tolist(), "shape"),
        ("boxes", lambda a: a["boxes"].astype(np.complex64), "real numbers"),
        ("boxes", lambda a: a["boxes"] > 0, "real numbers"),
        ("scores", lambda a: ["high"] * 8, "real numbers"),
        ("trajectories", lambda a: [[0.0] * 5, [1.0]], "array of numbers"),
        (
            "boxes",
            lambda a: np.where(np.eye(8, 5, dtype=bool), np.nan, a["boxes"]).astype(np.float32),
            "finite",
        ),
        ("boxes", lambda a: np.where(np.eye(8, 5, dtype=bool), np.nan, a["boxes"]), "finite"),
        ("trajectories", lambda a: np.full_like(a["trajectories"], np.inf), "finite"),
        ("trajectories", lambda a: np.full(a["trajectories"].shape, 1e300), "float32 range"),
        ("trajectories", lambda a: a["trajectories"][:, :10], "shape"),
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


def test_action_classes_match_within_class_groups(stored_dir: Path) -> None:
    """A detection matches only ground truth of its class group (a vehicle any vehicle kind);
    an action without classes matches whatever the classes, as before."""
    torch = pytest.importorskip("torch")
    env = ScenePredictionEnv(dataset=stored_dir, max_detections=8)
    _, info = env.reset(seed=0, options={"scene": 0})
    good = perfect_action(env, info)
    gt = info["gt"]
    idx = np.flatnonzero(gt["valid"])[:8]
    n = len(idx)
    assert n >= 3 and (class_group(gt["classes"][idx]) == VEHICLE).all()
    vehicle = np.full(8, VEHICLE, np.int64)
    kinds = {
        "none": None,
        "vehicle": vehicle,
        "torch": torch.from_numpy(vehicle),
        "list": vehicle.tolist(),
        "pedestrian": np.full(8, PEDESTRIAN),
    }
    out = {}
    for name, classes in kinds.items():
        env.reset(seed=0, options={"scene": 0})
        action = dict(good) if classes is None else {**good, "classes": classes}
        _, reward, _, _, step_info = env.step(action)
        out[name] = (reward, step_info["metrics"])
    for name in ("none", "vehicle", "torch", "list"):
        assert out[name][0] == pytest.approx(0.0, abs=1e-5), name
        assert out[name][1]["recall_vehicle"] == 1.0, name
    m = out["vehicle"][1]
    assert m["n_gt_vehicle"] == m["n_matched_vehicle"] == m["n_gt"]
    assert m["n_gt_pedestrian"] == m["n_gt_cyclist"] == 0 and m["recall_pedestrian"] == 0.0
    np.testing.assert_array_equal(m["classes"], vehicle)
    np.testing.assert_array_equal(out["none"][1]["classes"], -1)
    # Every box called a pedestrian: nothing matches, the whole action is false positives.
    assert out["pedestrian"][1]["n_matched"] == 0
    assert out["pedestrian"][0] < out["vehicle"][0] - 1.0
    # Pedestrians and cyclists in the ground truth: matched within their group only.
    drivable = env._observe(env.frame)[1]
    targets = env._targets(env.frame, drivable)
    t_cls = np.asarray(targets.classes).copy()
    valid = np.flatnonzero(targets.valid)
    t_cls[valid[0]] = ACTOR_CLASSES.index("pedestrian")
    t_cls[valid[1]] = ACTOR_CLASSES.index("cyclist")
    targets = dataclasses.replace(targets, classes=t_cls)
    boxes = targets.boxes[valid[:3]].astype(np.float32)
    traj = np.repeat(boxes[:, None], env.preset.t_future, 1)
    grid, cfg = env.preset.grid, env.reward_config
    right = np.array([PEDESTRIAN, CYCLIST, VEHICLE])
    _, m = score_action(Detections(np.ones(3, np.float32), boxes, traj, right), targets,
                        drivable, grid, cfg)  # fmt: skip
    assert m["n_matched"] == 3 and m["recall_pedestrian"] == m["recall_cyclist"] == 1.0
    swapped = right[[1, 0, 2]]
    _, m = score_action(Detections(np.ones(3, np.float32), boxes, traj, swapped), targets,
                        drivable, grid, cfg)  # fmt: skip
    assert m["n_matched"] == 1 and m["n_gt_pedestrian"] == m["n_gt_cyclist"] == 1
    assert m["recall_pedestrian"] == m["recall_cyclist"] == 0.0
    _, m = score_action(Detections(np.ones(3, np.float32), boxes, traj), targets, drivable, grid,
                        cfg)  # fmt: skip
    assert m["n_matched"] == 3, "without classes, class-agnostic"
    # Malformed classes name the field.
    for bad in (np.zeros(8, np.float32), np.zeros(7, np.int64), np.full(8, 3), np.full(8, -1)):
        with pytest.raises(ValueError, match=r"action\['classes'\]"):
            env.step({**good, "classes": bad})
    with pytest.raises(ValueError, match="optionally 'classes'"):
        env.step({**good, "class": vehicle})


def test_actions_are_cast_to_float32(stored_dir: Path) -> None:
    """float64 and integer arrays, nested lists and torch tensors score as the float32 action."""
    torch = pytest.importorskip("torch")
    env = ScenePredictionEnv(dataset=stored_dir, max_detections=8)
    _, info = env.reset(seed=0, options={"scene": 0})
    good = perfect_action(env, info)
    variants = {
        "float64": {k: v.astype(np.float64) for k, v in good.items()},
        "lists": {k: v.tolist() for k, v in good.items()},
        "tuples": {**good, "scores": tuple(good["scores"].tolist())},
        "torch": {k: torch.from_numpy(v) for k, v in good.items()},
        "torch64_grad": {
            k: torch.tensor(v, dtype=torch.float64, requires_grad=True) for k, v in good.items()
        },
        "torch_bf16_scores": {**good, "scores": torch.from_numpy(good["scores"]).bfloat16()},
        "int_scores": {**good, "scores": good["scores"].astype(np.int64)},  # 0 / 1
    }
    env.reset(seed=0, options={"scene": 0})
    reference = env.step(good)
    for name, action in variants.items():
        env.reset(seed=0, options={"scene": 0})
        assert env.step(action)[1] == reference[1], name
        env.reset(seed=0, options={"scene": 0})
        assert_same_rollout([env.step(action)], [reference])
    # check_action hands back float32 numpy arrays; a float32 array is used as it is
    det = check_action(variants["torch64_grad"], 8, env.preset.t_future)
    assert all(type(v) is np.ndarray and v.dtype == np.float32 for v in det.values())
    assert check_action(good, 8, env.preset.t_future).boxes is good["boxes"]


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


def test_reset_seed_picks_the_scene(stored_dir: Path) -> None:
    """reset(seed=s) is scene s (stored: s % n); unseeded resets then draw the next scenes
    from np_random, the same sequence every time; options['scene'] wins over the seed."""
    env = ScenePredictionEnv(dataset=stored_dir, max_detections=4)
    for s in (0, 1, 2, 7):
        assert env.reset(seed=s)[1]["scene_index"] == s % 2
    assert env.reset(seed=1, options={"scene": 0})[1]["scene_index"] == 0
    sequences = []
    for _ in range(2):
        env = ScenePredictionEnv(dataset=stored_dir, max_detections=4)
        first = env.reset(seed=3)[1]["scene_index"]
        sequences.append([first] + [env.reset()[1]["scene_index"] for _ in range(8)])
    assert sequences[0] == sequences[1] and sequences[0][0] == 1
    assert set(sequences[0]) == {0, 1}  # the unseeded draws visit both scenes

    procedural = ScenePredictionEnv(scenario="roundabout", duration_s=SHORT_S, max_detections=4)
    _, info = procedural.reset(seed=5)
    assert info["scene_seed"] == 5 and info["scenario"] == "roundabout"
    _, info = procedural.reset(seed=5, options={"scene": 6})
    assert info["scene_seed"] == 6


def test_registered_max_episode_steps(stored_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The spec carries max_episode_steps (a default episode's length); episodes still end
    by `terminated`, and envs with longer episodes say what to pass to gymnasium.make."""
    assert gymnasium.spec(ENV_ID).max_episode_steps == DEFAULT_EPISODE_STEPS == 200 - 5 - 30 + 1
    default = gymnasium.make(ENV_ID, scenario="urban", preset="cpu")
    assert default.spec.max_episode_steps == DEFAULT_EPISODE_STEPS
    assert default.unwrapped.max_episode_steps == DEFAULT_EPISODE_STEPS
    assert ScenePredictionEnv(preset="paper").max_episode_steps == 200 - 10 - 30 + 1
    assert ScenePredictionEnv(duration_s=SHORT_S).max_episode_steps == 2
    env = gymnasium.make(ENV_ID, dataset=str(stored_dir), max_detections=4)
    assert env.unwrapped.max_episode_steps == 45 - 5 - 30 + 1  # the longer of 45, 41 frames
    env.reset(seed=0, options={"scene": 0})
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
    assert (steps, terminated, truncated) == (11, True, False)
    # Longer scenes than the registered limit: make(..., max_episode_steps=N) fits them, and
    # an episode cut by the registered TimeLimit makes the next reset say so (here a limit of
    # 5 steps stands for 166, so that the 11-step stored episodes stand for longer scenes).
    fitted = gymnasium.make(ENV_ID, duration_s=30.0, max_episode_steps=266)
    assert fitted.spec.max_episode_steps == 266 == fitted.unwrapped.max_episode_steps
    monkeypatch.setattr(prediction, "DEFAULT_EPISODE_STEPS", 5)
    cut = gymnasium.make(ENV_ID, dataset=str(stored_dir), max_detections=4, max_episode_steps=5)
    cut.reset(seed=0)
    for _ in range(5):
        _, _, terminated, truncated, _ = cut.step(cut.action_space.sample())
    assert (terminated, truncated) == (False, True)
    with pytest.warns(UserWarning, match="pass max_episode_steps=11"):
        cut.reset()
    with warnings.catch_warnings():  # once
        warnings.simplefilter("error")
        for _ in range(5):
            cut.step(cut.action_space.sample())
        cut.reset()


def test_spaces_pickle_small_and_equal() -> None:
    env = ScenePredictionEnv(scenario="urban", preset="cpu")
    env.observation_space.seed(4)
    env.action_space.seed(5)
    for space in (env.observation_space, env.action_space):
        data = pickle.dumps(space)
        assert len(data) < 4000, len(data)  # a plain Box: 7.7 MB for the observation space
        clone = pickle.loads(data)
        assert clone == space
        for name, box in space.items():
            if isinstance(box, gymnasium.spaces.MultiDiscrete):  # the action's classes
                np.testing.assert_array_equal(clone[name].nvec, box.nvec)
                continue
            assert isinstance(clone[name], gymnasium.spaces.Box)
            assert clone[name].low.flags.writeable and clone[name].low.shape == box.low.shape
            assert data_equivalence(clone[name].low, box.low, exact=True)
            assert data_equivalence(clone[name].high, box.high, exact=True)
            assert np.array_equal(clone[name].bounded_below, box.bounded_below)
            assert np.array_equal(clone[name].bounded_above, box.bounded_above)
        assert data_equivalence(clone.sample(), space.sample(), exact=True)  # same RNG state
    assert len(pickle.dumps(env)) < 100_000


def test_dataset_from_a_relative_scenario_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A dataset generated from a relative TOML path opens from any directory: the env reads
    the scenario from the manifest, not from the file."""
    work = tmp_path / "work"
    work.mkdir()
    toml = (Path(scenegym.__file__).parent / "scenarios" / "roundabout.toml").read_text()
    (work / "my_roads.toml").write_text(toml)
    monkeypatch.chdir(work)
    config = GenerateConfig("my_roads.toml", scenes=1, seed=0, duration_s=SHORT_S)
    generate_dataset("ds", config, progress=False)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    env = ScenePredictionEnv(dataset=work / "ds", max_detections=4)
    assert env.scenario == "my_roads"
    _, info = env.reset(seed=0)
    assert info["scenario"] == "my_roads" and info["scene_index"] == 0
    _, info = env.reset(options={"scenario": "my_roads"})
    _, info = env.reset(options={"scenario": "my_roads.toml"})  # the name it was generated with
    with pytest.raises(ValueError, match="my_roads"):
        env.reset(options={"scenario": "urban"})


def test_prefetch_replaces_a_worker_that_died_unnoticed(monkeypatch):
    """A prefetch worker killed before its results thread noticed (still marked alive, its
    pipe broken): the next prefetch starts another worker at once and asks it instead."""
    import time

    monkeypatch.setattr(scenes, "_WORKER", None)
    clear_scene_cache()
    key = ("roundabout", 3, "cpu", SHORT_S)
    scenes.prefetch([key], set())
    dead = scenes._WORKER
    assert dead is not None and dead.process is not None
    assert isinstance(scenes._PENDING[key].result(timeout=120), Scene)
    scenes._PENDING.pop(key)
    dead.process.kill()
    dead.process.join(timeout=30)
    for _ in range(100):  # the results thread sees the end of the pipe ...
        if not dead.alive:
            break
        time.sleep(0.05)
    dead.alive = True  # ... but as if the prefetch came first
    other = ("roundabout", 4, "cpu", SHORT_S)
    scenes.prefetch([other], set())
    assert scenes._WORKER is not None and scenes._WORKER is not dead
    assert scenes._WORKER.process.is_alive()
    assert isinstance(scenes._PENDING[other].result(timeout=120), Scene)
    clear_scene_cache()
    scenes._WORKER.tasks.close()


@pytest.mark.parametrize("worker", ["process", "thread"])
def test_prefetch_changes_nothing_but_the_time(
    worker: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """prefetch generates the next unseeded resets' scenes in the background; the rollout is
    exactly the one without it. The thread worker is the one of daemonic processes."""
    monkeypatch.setattr(scenes, "_WORKER", None)
    if worker == "thread":
        monkeypatch.setattr(
            scenes.multiprocessing,
            "current_process",
            lambda: types.SimpleNamespace(daemon=True),
        )
    rollouts = []
    for prefetch in (0, 2):
        clear_scene_cache()
        env = ScenePredictionEnv(
            scenario="roundabout", duration_s=SHORT_S, max_detections=4, prefetch=prefetch
        )
        env.action_space.seed(1)
        trace = [env.reset(seed=9)]
        if prefetch:
            pending = dict(scenes._PENDING)
            assert len(pending) == 2
            for future in pending.values():
                assert isinstance(future.result(timeout=120), Scene)  # done in the background
            worker_obj = scenes._WORKER
            assert worker_obj is not None and worker_obj.in_thread == (worker == "thread")
            if worker == "process":
                assert worker_obj.process.is_alive() and worker_obj.process.daemon
        for _ in range(2):
            terminated = False
            while not terminated:
                trace.append(env.step(env.action_space.sample()))
                terminated = trace[-1][2]
            trace.append(env.reset())
            if prefetch:  # the scene came from the background worker, not from generation here
                assert (env.scenario, trace[-1][1]["scene_seed"]) in {k[:2] for k in pending}
        rollouts.append(trace)
        if prefetch and worker == "process":  # a dead worker: the reset generates here
            asked = {k[1] for k in scenes._PENDING}
            worker_obj.process.kill()
            worker_obj.process.join(timeout=30)
            assert env.reset()[1]["scene_seed"] in asked
            assert scenes._WORKER is not worker_obj  # and a new worker took over
            assert scenes._WORKER is not None and scenes._WORKER.process.is_alive()
        env.close()
        assert not scenes._PENDING  # close cancels what it asked for
    assert_same_rollout(*rollouts)
    clear_scene_cache()
    if scenes._WORKER is not None:
        scenes._WORKER.tasks.close()  # the worker stops
