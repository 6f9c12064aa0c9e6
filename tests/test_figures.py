"""The comparison's pictures: drawn from a results object, and the case rules on hand tracks."""

from __future__ import annotations

import math

import numpy as np

from agents import figures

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
    assert figures._case_kind(*_track(10.0, 0.0, 0.0, 30.0)) is None  # straight on
    assert figures._case_kind(*_track(0.0, 0.0, 0.0, 0.0)) is None  # parked
    box, future, valid, speed = _track(6.0, math.pi / 2, 8.0, 12.0)
    valid[-1] = False
    assert figures._case_kind(box, future, valid, speed) is None  # the 3 s truth is unknown
