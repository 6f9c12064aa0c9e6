"""Pooling of evaluation records: the static/moving split and the event counts, on hand-made
records."""

import numpy as np
import pytest

from agents.pooling import event_counts, pooled_ratio, pooled_value, seed_table
from scenegym.evaluation import METRICS


def _records(events: dict[str, list[int]]) -> dict[str, np.ndarray]:
    """Six ground-truth rows in scenes 0, 0, 1, 1, 2, 2 (rows 1, 3, 5 moving), all matched;
    ``events[metric]`` the true positives with an event at 3 s (one waypoint each)."""
    rec: dict[str, np.ndarray] = {
        "gt_scene": np.array([0, 0, 1, 1, 2, 2]),
        "gt_moving": np.array([False, True, False, True, False, True]),
        "tp_gt": np.arange(6),
    }
    for key in METRICS:
        num = np.zeros(6)
        num[events.get(key, [])] = 1.0
        rec[f"tp/{key}/num"], rec[f"tp/{key}/den"] = num, np.ones(6)
    return rec


def test_event_counts_split_static_and_moving_and_count_scenes():
    a = _records({"box_orfp_3s": [0, 1, 2], "ctr_orfp_3s": [3]})
    b = _records({"box_orfp_3s": [4]})
    counts = event_counts([a, None, b])  # a seed without records is left out
    assert counts["box_orfp_3s"] == {"static": 3, "moving": 1, "scenes": 3}
    assert counts["ctr_orfp_3s"] == {"static": 0, "moving": 1, "scenes": 1}
    assert event_counts([None]) == {
        "box_orfp_3s": {"static": 0, "moving": 0, "scenes": 0},
        "ctr_orfp_3s": {"static": 0, "moving": 0, "scenes": 0},
    }


def test_static_subset_is_the_complement_of_moving():
    rec = _records({"box_orfp_3s": [0, 2, 3]})  # static rows 0, 2 (of 0, 2, 4); moving 3
    static = seed_table([rec], subset="static")["box_orfp_3s"]["mean"]
    moving = seed_table([rec], subset="moving")["box_orfp_3s"]["mean"]
    assert static == pytest.approx(2 / 3) and moving == pytest.approx(1 / 3)
    ref = _records({"box_orfp_3s": [0, 2, 4, 3]})
    ratio = pooled_ratio([rec], [ref], "box_orfp_3s", subset="static", resamples=200)
    assert ratio["mean"] == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="'static'"):
        seed_table([rec], subset="parked")


def test_manoeuvre_subsets_select_their_rows():
    """``manoeuvre:<name>`` keeps the true positives of that ground-truth manoeuvre; the pooled
    value sums the terms over seeds; records without manoeuvres say what they lack."""
    rec = _records({"ctr_orfp_3s": [1, 3]})
    # rows: static, curve, static, turn, static, straight
    with pytest.raises(ValueError, match="gt_manoeuvre"):
        pooled_value([rec], "ctr_orfp_3s", subset="manoeuvre:curve")
    rec["gt_manoeuvre"] = np.array([0, 3, 0, 4, 0, 2])
    assert pooled_value([rec, rec], "ctr_orfp_3s", subset="manoeuvre:curve") == {
        "value": 1.0,
        "tp": 2,
    }
    assert pooled_value([rec], "ctr_orfp_3s", subset="manoeuvre:straight")["value"] == 0.0
    assert pooled_value([rec], "ctr_orfp_3s", subset="manoeuvre:u_turn") == {"value": None, "tp": 0}
    static = seed_table([rec], subset="manoeuvre:static")["ctr_orfp_3s"]["mean"]
    assert static == seed_table([rec], subset="static")["ctr_orfp_3s"]["mean"] == 0.0
    with pytest.raises(ValueError, match="manoeuvre:u_turn"):
        seed_table([rec], subset="manoeuvre:parking")
