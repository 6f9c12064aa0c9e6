"""The comparison's pictures: drawn from a results object, and the case rules on hand tracks."""

from __future__ import annotations

import math

import numpy as np

from agents import figures
from scenegym.scene import ACTOR_CLASSES

PNG = b"\x89PNG\r\n\x1a\n"


def _results() -> dict:
    ratio = {"mean": 0.8, "ci95": [0.6, 1.1]}
    metrics = ("l2_avg", "l2_3s", "ctr_orfp_3s", "box_orfp_3s")
    row = {"l2_3s": {"mean": 1.0, "std": 0.05}, "box_orfp_3s": {"mean": 0.02, "std": 0.004}}
    curve = {"l2": [0.1 * t for t in range(1, 31)], "ctr_orfp": [0.0] * 30, "box_orfp": [0.01] * 30}
    return {
        "seeds": 3,
        "test": {"scenes": 60},
        "ratios": dict.fromkeys(metrics, ratio),
        "ratios_by_model": {
            "ellipse": {"all": dict.fromkeys(metrics, ratio)},
            "offroad": {"all": {"l2_3s": {"mean": 1.0, "ci95": [None, None]}}},
        },
        "table2": {t: row for t in ("0.5", "1", "2", "none")},
        "by_horizon": {"vanilla": curve, "ellipse": curve, "ellipse_t2": curve, "point_dtr": {}},
    }


def test_write_figures_draws_every_picture(tmp_path) -> None:
    written = figures.write_figures(_results(), tmp_path)
    assert [p.name for p in written] == ["ratios.png", "orfp_by_horizon.png", "truncation.png"]
    for p in written:
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 10_000
    assert not list(tmp_path.glob(".*"))  # no temporary file left
    # an empty comparison (no model reached recall) still draws, saying so
    empty = {"seeds": 1, "ratios": {}, "table2": {}, "by_horizon": {}}
    assert len(figures.write_figures(empty, tmp_path / "empty")) == 3


def _track(speed: float, turn: float, lateral: float, forward: float) -> tuple:
    box = np.array([0.0, 0.0, 4.5, 1.9, 0.0])
    t = np.linspace(0.1, 1.0, 30)[:, None]
    future = np.concatenate(
        [t * forward, t * lateral, np.full((30, 2), [4.5, 1.9]), t * turn], axis=1
    )
    return box, future, np.ones(30, bool), speed


def test_case_rules_on_hand_tracks() -> None:
    assert figures._case_kind(*_track(0.2, 0.2, 2.5, 8.0)) == "merge from parking"
    assert figures._case_kind(*_track(5.0, math.pi, 6.0, 2.0)) == "U-turn"
    assert figures._case_kind(*_track(6.0, math.pi / 2, 8.0, 12.0)) == "turn"
    assert figures._case_kind(*_track(6.0, math.radians(60), 6.0, 14.0)) == "turn"  # 60 deg arms
    assert figures._case_kind(*_track(10.0, math.radians(40), 3.0, 25.0)) is None  # a bend
    assert figures._case_kind(*_track(10.0, 0.0, 0.0, 30.0)) is None  # straight on
    assert figures._case_kind(*_track(0.0, 0.0, 0.0, 0.0)) is None  # parked
    box, future, valid, speed = _track(6.0, math.pi / 2, 8.0, 12.0)
    valid[-1] = False
    assert figures._case_kind(box, future, valid, speed) is None  # the 3 s truth is unknown


class _Samples:
    """Two hand samples: a parked car, then a U-turn (actor 1, a car or ``turner``); records
    the keys read."""

    def __init__(self, with_item: bool, turner: str = "car") -> None:
        self.read: list[tuple[str, ...] | None] = []
        self.turner = ACTOR_CLASSES.index(turner)
        if with_item:
            self.item = self._item

    def __len__(self) -> int:
        return 2

    def _sample(self, i: int) -> dict:
        import torch

        box, future, valid, _ = _track(5.0, math.pi, 6.0, 2.0)
        parked, pfuture, _, _ = _track(0.0, 0.0, 0.0, 0.0)
        boxes = np.stack([parked, box if i == 1 else parked])
        futures = np.stack([pfuture, future if i == 1 else pfuture])
        vel = np.array([[0.0, 0.0], [5.0 if i == 1 else 0.0, 0.0]])
        return {
            "gt_valid": torch.ones(2),
            "gt_boxes": torch.tensor(boxes),
            "gt_future": torch.tensor(futures),
            "gt_future_valid": torch.ones(2, 30),
            "gt_velocity": torch.tensor(vel),
            "gt_classes": torch.tensor([ACTOR_CLASSES.index("car"), self.turner]),
            "scene_index": torch.tensor(7),
            "frame": torch.tensor(10 * i),
            "lidar": torch.zeros(3, 4, 4),
        }

    def __getitem__(self, i: int) -> dict:
        self.read.append(None)
        return self._sample(i)

    def _item(self, i: int, keys) -> dict:
        self.read.append(tuple(keys))
        return {k: v for k, v in self._sample(i).items() if k in keys}


def test_find_cases_reads_the_ground_truth_only() -> None:
    for with_item in (False, True):
        data = _Samples(with_item)
        cases = figures.find_cases(data)
        assert [(c.kind, c.index, c.actor, c.scene, c.frame) for c in cases] == [
            ("U-turn", 1, 1, 7, 10)
        ]
        if with_item:  # a CachedDataset-like source: no LiDAR or map raster unpacked
            assert data.read and all(r is not None and "lidar" not in r for r in data.read)


def test_find_cases_takes_vehicles_the_models_detected() -> None:
    """A pedestrian turning round is no U-turn case (the paper's cases are vehicles), and a
    case the ``accept`` check (the models detected the actor) refuses is not drawn."""
    assert figures.find_cases(_Samples(True, turner="pedestrian")) == []
    seen: list[tuple[int, int]] = []

    def refuse(case: figures.Case) -> bool:
        seen.append((case.index, case.actor))
        return False

    assert figures.find_cases(_Samples(True), refuse) == [] and seen == [(1, 1)]
    assert [c.kind for c in figures.find_cases(_Samples(True), lambda c: True)] == ["U-turn"]
