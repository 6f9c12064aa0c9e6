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
        "by_manoeuvre": {
            man: {
                "gt_actors": 10,
                "models": {"vanilla": {"tp": tp}, "ellipse": {"tp": tp}},
                "ratios": {"ellipse": dict.fromkeys(metrics, ratio if tp else {"mean": None})},
            }
            for man, tp in (("static", 30), ("curve", 12), ("u_turn", 0))
        },
    }


def test_write_figures_draws_every_picture(tmp_path) -> None:
    written = figures.write_figures(_results(), tmp_path)
    assert [p.name for p in written] == [
        "ratios.png",
        "orfp_by_horizon.png",
        "truncation.png",
        "manoeuvres.png",
    ]
    for p in written:
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 10_000
    assert not list(tmp_path.glob(".*"))  # no temporary file left
    # an empty comparison (no model reached recall) still draws, saying so
    empty = {"seeds": 1, "ratios": {}, "table2": {}, "by_horizon": {}}
    assert len(figures.write_figures(empty, tmp_path / "empty")) == 4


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


def _arc_track(radius: float, speed: float, sweep: float, straight: float = 0.0) -> tuple:
    """A track at 10 Hz: ``straight`` metres along +x, then a left arc of ``radius`` through
    ``sweep`` radians, then straight on; ``(boxes [F, 5], valid [F])``."""
    s = np.arange(0.0, 200.0, speed * 0.1)
    arc = radius * sweep
    boxes = np.zeros((s.size, 5))
    boxes[:, 2:4] = [4.5, 1.9]
    for i, d in enumerate(s):
        if d <= straight:
            boxes[i, [0, 1, 4]] = [d, 0.0, 0.0]
        elif d <= straight + arc:
            phi = (d - straight) / radius
            boxes[i, [0, 1, 4]] = [
                straight + radius * math.sin(phi),
                radius * (1 - math.cos(phi)),
                phi,
            ]
        else:
            x, y = straight + radius * math.sin(sweep), radius * (1 - math.cos(sweep))
            e = d - straight - arc
            boxes[i, [0, 1, 4]] = [x + e * math.cos(sweep), y + e * math.sin(sweep), sweep]
    return boxes, np.ones(s.size, bool)


def test_turns_round_finds_u_turns_beyond_the_horizon() -> None:
    """A turnaround (radius 10 m at 5 m/s: 180 degrees in 6.3 s) turns round within the window;
    a junction turn does not, nor two left turns round a 60 m block, nor a track that ends."""
    boxes, valid = _arc_track(10.0, 5.0, math.pi, straight=5.0)
    assert figures.turns_round(boxes, valid, 0, 0.1)
    assert not figures.turns_round(boxes, valid, 80, 0.1)  # already round: straight on
    turn, tv = _arc_track(8.0, 5.0, math.pi / 2, straight=5.0)
    assert not figures.turns_round(turn, tv, 0, 0.1)
    # Two 90-degree left turns 60 m apart (at 12 m/s both within 8 s): too far for a U-turn.
    first, fv = _arc_track(6.0, 12.0, math.pi / 2)
    block = first.copy()
    k = int(np.argmax(first[:, 1] > 60.0))
    block[k:, 4] = np.pi / 2 + np.minimum(np.arange(first.shape[0] - k) * 0.2, np.pi / 2)
    assert not figures.turns_round(block, fv, 0, 0.1)
    cut = valid.copy()
    cut[20:] = False  # the track ends before it turns round
    assert not figures.turns_round(boxes, cut, 0, 0.1)


class _Scene:
    def __init__(self) -> None:
        boxes, valid = _arc_track(10.0, 5.0, math.pi, straight=5.0)
        self.boxes = np.stack([np.zeros_like(boxes), boxes], axis=1)  # actor 3 parked, 9 turns
        self.valid = np.stack([valid, valid], axis=1)
        self.actor_ids = np.array([3, 9])
        self.dt = 0.1


def test_find_cases_calls_a_turn_that_turns_round_a_u_turn() -> None:
    """The 3 s future of a turnaround's start is only a "turn" (90 degrees); the scene's track
    makes it the U-turn case. Without scenes it stays a turn."""
    import torch

    class Turnaround(_Samples):
        def _sample(self, i: int) -> dict:
            item = super()._sample(i)
            item["gt_future"][1] = torch.tensor(_track(5.0, math.pi / 2, 8.0, 10.0)[1])
            item["gt_ids"] = torch.tensor([3, 9])
            item["frame"] = torch.tensor(0)
            return item

    class WithScenes(Turnaround):
        def scene(self, index: int) -> _Scene:
            assert index == 7
            return _Scene()

    assert [c.kind for c in figures.find_cases(Turnaround(True))] == ["turn"]
    cases = figures.find_cases(WithScenes(True))
    assert [(c.kind, c.index, c.actor) for c in cases] == [("U-turn", 1, 1)]
