"""Typed records: validation names the field, mapping views, collation into a batch dict."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from scenegym.records import Detections, Targets, TrainingSample


def _targets(a: int = 4, t: int = 3, *, torch_out: bool = False) -> Targets:
    arrays = {
        "boxes": np.zeros((a, 5), np.float32),
        "future": np.zeros((a, t, 5), np.float32),
        "future_valid": np.zeros((a, t), np.bool_),
        "inside": np.zeros((a, t), np.float32),
        "valid": np.zeros(a, np.bool_),
        "classes": np.zeros(a, np.int64),
        "ids": np.zeros(a, np.int64),
        "parked": np.zeros(a, np.bool_),
        "velocity": np.zeros((a, 2), np.float32),
        "yaw_rate": np.zeros(a, np.float32),
    }
    arrays["valid"][:2] = True
    if torch_out:
        return Targets(**{k: torch.from_numpy(v) for k, v in arrays.items()}, n_actors=2)
    return Targets(**arrays, n_actors=2)


def test_targets_validate_names_the_field() -> None:
    t = _targets().validate()
    assert set(t) == set(Targets._keys) and "n_actors" not in t
    bad = Targets(**{**dict(t), "future": np.zeros((4, 2, 5), np.float32)}, n_actors=2)
    with pytest.raises(ValueError, match=r"Targets\.future_valid must have shape \[4, 2\]"):
        bad.validate()
    with pytest.raises(ValueError, match=r"Targets\.classes must be int64, got int32"):
        Targets(**{**dict(t), "classes": np.zeros(4, np.int32)}, n_actors=2).validate()
    with pytest.raises(ValueError, match="n_actors"):
        Targets(**dict(t), n_actors=1).validate()
    with pytest.raises(KeyError):
        t["n_actors"]


def test_training_samples_collate_into_a_batch_dict() -> None:
    n = 5
    samples = [
        TrainingSample(
            lidar=torch.zeros(2, n, n),
            map=torch.zeros(3, n, n),
            drivable=torch.ones(n, n),
            targets=_targets(torch_out=True),
            scene_index=torch.tensor(i),
            frame=torch.tensor(10 + i),
        ).validate()
        for i in range(3)
    ]
    assert samples[0]["gt_valid"] is samples[0].targets.valid
    batch = default_collate(samples)
    assert type(batch) is dict and set(batch) == set(TrainingSample._keys)
    assert batch["lidar"].shape == (3, 2, n, n) and batch["gt_future"].shape == (3, 4, 3, 5)
    assert batch["frame"].tolist() == [10, 11, 12]
    with pytest.raises(ValueError, match=r"TrainingSample\.map must have shape"):
        TrainingSample(
            torch.zeros(2, n, n),
            torch.zeros(3, n, n + 1),
            torch.ones(n, n),
            _targets(torch_out=True),
            torch.tensor(0),
            torch.tensor(0),
        ).validate()


def test_detections_from_action_casts_to_float32() -> None:
    """float64/int arrays, nested lists and torch tensors (any dtype, with grad) become float32
    numpy arrays; a float32 numpy array is used as it is."""
    k, t = 2, 3
    scores = np.array([0.25, 1.0])
    boxes = np.arange(10, dtype=np.float64).reshape(k, 5) / 3
    trajs = np.arange(30, dtype=np.float64).reshape(k, t, 5) / 7
    want = (scores.astype(np.float32), boxes.astype(np.float32), trajs.astype(np.float32))
    inputs = [
        {"scores": scores, "boxes": boxes, "trajectories": trajs},
        {"scores": scores.tolist(), "boxes": boxes.tolist(), "trajectories": trajs.tolist()},
        {"scores": tuple(scores), "boxes": boxes, "trajectories": trajs.astype(np.float16)},
        {
            "scores": torch.tensor(scores, requires_grad=True),
            "boxes": torch.from_numpy(boxes).float(),
            "trajectories": torch.from_numpy(trajs),
        },
    ]
    for action in inputs:
        det = Detections.from_action(action, k, t).validate()
        for got, expected in zip(det.values(), want, strict=True):
            assert type(got) is np.ndarray and got.dtype == np.float32
            tol = 1e-2 if got.shape == (k, t, 5) and action is inputs[2] else 0
            np.testing.assert_allclose(got, expected, rtol=tol, atol=tol)
    ints = Detections.from_action(
        {"scores": np.array([0, 1]), "boxes": np.ones((k, 5), np.int32), "trajectories": trajs},
        k,
        t,
    )
    assert ints.scores.dtype == np.float32 and ints.scores.tolist() == [0.0, 1.0]
    f32 = {"scores": want[0], "boxes": want[1], "trajectories": want[2]}
    assert Detections.from_action(f32, k, t).boxes is want[1]


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("scores", np.array([np.nan, 0.5]), "finite"),
        ("scores", [0.5, float("inf")], "finite"),
        ("boxes", np.full((2, 5), 1e39), "float32 range"),
        ("boxes", np.zeros((2, 4)), r"shape \[2, 5\]"),
        ("boxes", [[0.0] * 5, [0.0] * 4], "array of numbers"),  # ragged
        ("scores", ["a", "b"], "real numbers"),
        ("scores", np.array([True, False]), "real numbers"),
        ("scores", np.array([1 + 2j, 0j]), "real numbers"),
        ("scores", [None, 0.5], "real numbers"),
        ("scores", 0.5, r"shape \[2\]"),
        ("trajectories", torch.zeros(2, 2, 5), r"shape \[2, 3, 5\]"),
        ("trajectories", torch.full((2, 3, 5), float("nan")), "finite"),
    ],
)
def test_detections_from_action_refuses(field: str, value: object, match: str) -> None:
    action: dict[str, object] = {
        "scores": np.zeros(2, np.float32),
        "boxes": np.zeros((2, 5), np.float32),
        "trajectories": np.zeros((2, 3, 5), np.float32),
    }
    action[field] = value
    with pytest.raises(ValueError, match=rf"action\['{field}'\].*{match}"):
        Detections.from_action(action, 2, 3)


def test_detections_from_action_and_select() -> None:
    k, t = 3, 4
    action = {
        "scores": np.array([0.9, 0.1, 0.5], np.float32),
        "boxes": np.zeros((k, 5), np.float32),
        "trajectories": np.zeros((k, t, 5), np.float32),
    }
    det = Detections.from_action(action, k, t).validate()
    assert det.k == 3 and dict(det).keys() == action.keys()
    kept = det.select(det.scores >= 0.5)
    assert kept.k == 2 and kept.trajectories.shape == (2, t, 5)
    with pytest.raises(ValueError, match="exactly the keys"):
        Detections.from_action({**action, "extra": action["scores"]}, k, t)
    with pytest.raises(ValueError, match=r"action\['boxes'\] must have shape \[3, 5\]"):
        Detections.from_action({**action, "boxes": np.zeros((2, 5), np.float32)}, k, t)
    with pytest.raises(ValueError, match=r"action\['scores'\] must be finite"):
        Detections.from_action({**action, "scores": np.full(k, np.nan, np.float32)}, k, t)
    with pytest.raises(ValueError, match="exactly the keys"):
        Detections.from_action({k2: v for k2, v in action.items() if k2 != "boxes"}, k, t)
    with pytest.raises(ValueError, match=r"Detections\.trajectories must have shape \[3, \*, 5\]"):
        Detections(det.scores, det.boxes, np.zeros((2, t, 5), np.float32)).validate()
    tensors = Detections(*(torch.from_numpy(v) for v in (det.scores, det.boxes, det.trajectories)))
    assert tensors.validate().k == 3


def test_detections_carry_classes() -> None:
    """An action may name a class per detection (CLASS_GROUPS indices); select keeps them."""
    k, t = 3, 2
    action = {
        "scores": np.array([0.9, 0.1, 0.5], np.float32),
        "boxes": np.zeros((k, 5), np.float32),
        "trajectories": np.zeros((k, t, 5), np.float32),
        "classes": [0, 2, 1],
    }
    det = Detections.from_action(action, k, t).validate()
    assert det.classes.dtype == np.int64 and det.classes.tolist() == [0, 2, 1]
    assert det.select(det.scores >= 0.5).classes.tolist() == [0, 1]
    assert Detections.from_action(
        {**action, "classes": torch.tensor([1, 1, 0])}, k, t
    ).classes.tolist() == [1, 1, 0]
    with pytest.raises(ValueError, match=r"action\['classes'\] must index"):
        Detections.from_action({**action, "classes": [0, 3, 1]}, k, t)
    with pytest.raises(ValueError, match=r"action\['classes'\] must be 3 integers"):
        Detections.from_action({**action, "classes": [0.5, 1, 1]}, k, t)
    with pytest.raises(ValueError, match=r"Detections\.classes must be int64"):
        Detections(det.scores, det.boxes, det.trajectories, det.classes.astype(np.int32)).validate()
