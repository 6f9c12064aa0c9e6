"""``agents compare --quick``: the whole Table 1 / Table 2 harness end to end, tiny."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.compare import CompareConfig, _Runner, main, summarize
from agents.report import cpu_model, targets
from scenegym.viz.recording import empty_views, entity_rows

METRICS = {
    "l2_avg",
    "l2_3s",
    "ctr_orfp_avg",
    "ctr_orfp_3s",
    "box_orfp_avg",
    "box_orfp_3s",
    "dac_3s",
    "offroad_traj",
    "edge_dist_3s",
    "ap",
}
#: The keys of results.json (the learner issue's schema).
RESULT_KEYS = {
    "seeds",
    "command",
    "test",
    "table1",
    "table2",
    "ratios",
    "baselines",
    "recall_reached",
    "subsets",
}


def verify(path: Path) -> None:
    rerun = Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(rerun), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.fixture(scope="module")
def data_dir(tiny_data: Path) -> Path:
    return tiny_data


def test_summarize_mean_and_sample_std():
    runs = [{"l2_avg": 1.0, "ap": 0.5}, {"l2_avg": 3.0, "ap": 0.7}, {"l2_avg": None, "ap": 0.6}]
    s = summarize(runs)
    assert s["l2_avg"] == {"mean": 2.0, "std": pytest.approx(math.sqrt(2.0))}
    assert s["ap"]["mean"] == pytest.approx(0.6) and s["ap"]["std"] == pytest.approx(0.1)
    assert s["box_orfp_3s"] == {"mean": None, "std": None}


def test_compare_quick_end_to_end(data_dir, tmp_path, capsys):
    out, work = tmp_path / "docs", tmp_path / "work"
    args = [
        "--quick",
        "--seeds",
        "1",
        "--data",
        str(data_dir),
        "--out",
        str(out),
        "--work",
        str(work),
        "--test-stride",
        "2",
    ]
    rrd = tmp_path / "compare.rrd"
    assert main(args + ["--rrd", str(rrd), "--rrd-frames", "2"]) == 0
    verify(rrd)
    rows = entity_rows(rrd)
    for kind in ("vanilla", "offroad", "ellipse", "point_dtr"):
        for e in ("boxes", "trajectories", "orfp"):
            assert rows[f"/world/predictions/{kind}/{e}"][0] == 2, (kind, e)
        assert rows[f"/bev/predictions/{kind}/boxes"][0] == 2
    for entity in ("/world/lidar", "/world/actors/gt", "/bev/map", "/world/map/drivable"):
        assert rows[entity][0] >= 1, entity
    assert empty_views(rrd) == []
    results = json.loads((out / "results.json").read_text())
    assert set(results) >= RESULT_KEYS
    assert results["test"]["scenes"] >= 1 and results["test"]["stride"] == 2
    assert set(results["ratios"]) >= {"box_orfp_3s", "ctr_orfp_3s", "l2_3s"}
    for ratio in results["ratios"].values():
        assert set(ratio) >= {"mean", "ci95"} and len(ratio["ci95"]) == 2
    kinematic = {"constant_velocity", "constant_turn_rate"}
    if any(results["recall_reached"]["vanilla"]):  # and from vanilla's detected boxes
        assert set(results["baselines"]) == kinematic | {"constant_velocity_from_detection"}
    else:
        assert set(results["baselines"]) == kinematic
    assert set(results["recall_reached"]) >= {"vanilla", "offroad", "ellipse", "point_dtr"}
    assert all(isinstance(v, list) and len(v) == 1 for v in results["recall_reached"].values())
    assert set(results["subsets"]) == {"moving", "both_matched"}
    for by_subset in results["ratios_by_model"].values():
        assert set(by_subset) == {"all", "moving", "static", "both_matched"}
    assert set(results["events"]) == {"vanilla", "offroad", "ellipse", "point_dtr"} | {
        f"ellipse_t{t}" for t in ("0.5", "2", "none")
    }
    for ev in results["events"].values():
        assert set(ev) == {"box_orfp_3s", "ctr_orfp_3s"}
        assert all(set(v) == {"static", "moving", "scenes"} for v in ev.values())
    for subset in results["subsets"].values():
        assert set(subset) >= {"vanilla", "ellipse"}
        assert all(set(row) == METRICS - {"ap"} for row in subset.values())
    assert results["seeds"] == 1 and results["command"].startswith("agents compare --quick")
    assert set(results["table1"]) == {"vanilla", "offroad", "ellipse", "point_dtr"}
    assert set(results["table2"]) == {"0.5", "1", "2", "none"}
    for table in ("table1", "table2"):
        for row in results[table].values():
            assert set(row) == METRICS
            assert all(set(v) == {"mean", "std"} for v in row.values())
            assert row["ap"]["mean"] is not None
    # the per-class table: Table 1's models, each class at its own operating point
    assert set(results["per_class"]) == set(results["table1"])
    for by_class in results["per_class"].values():
        assert set(by_class) == {"vehicle", "pedestrian", "cyclist"}
        assert by_class["vehicle"]["num_gt"]["mean"] > 0
    vanilla_class = results["per_class"]["vanilla"]["vehicle"]
    assert vanilla_class["ap"] == results["table1"]["vanilla"]["ap"]
    # per-waypoint curves of every model that reached the recall (the horizon picture's data)
    assert set(results["by_horizon"]) == set(results["recall_reached"])
    for name, curves in results["by_horizon"].items():
        assert set(curves) == {"l2", "ctr_orfp", "box_orfp"}
        if all(results["recall_reached"][name]):
            assert all(len(c) == 30 for c in curves.values())
            assert all(0 <= v <= 1 for v in curves["box_orfp"])
    # Table 2's truncation 1 is Table 1's ellipse model
    assert results["table2"]["1"] == results["table1"]["ellipse"]
    md = (out / "results.md").read_text()
    assert "## Table 1" in md and "## Table 2" in md and results["command"] in md
    assert "## Per class" in md and "## Off-road events at 3 s" in md
    assert "Machine:" in md and "wall time" in md
    assert [t["met"] for t in results["targets"]] == [t["met"] for t in targets(results)]
    assert len(results["targets"]) == 6 and "## Targets" in (out / "results.md").read_text()
    pictures = ("ratios.png", "orfp_by_horizon.png", "truncation.png", "manoeuvres.png")
    assert set(results["figures"]) >= set(pictures)
    for png in pictures:
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    # per ground-truth manoeuvre: every evaluated vehicle in one category, Table 1's models
    from scenegym.evaluation import MANOEUVRES

    by_man = results["by_manoeuvre"]
    assert list(by_man) == list(MANOEUVRES)
    records = sorted(work.glob("*/records_*.npz"))  # --quick: the validation split
    with np.load(records[0]) as z:
        n_gt = z["gt_scene"].shape[0]
    assert sum(row["gt_actors"] for row in by_man.values()) == n_gt > 0
    for row in by_man.values():
        assert set(row["models"]) == set(results["table1"])
        assert set(row["ratios"]) == set(results["table1"]) - {"vanilla"}
    assert "## By manoeuvre" in md
    # a second invocation reuses every run; records written before they held the manoeuvres
    # get the test set's, the same as the evaluator's
    for path in records:
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files if k != "gt_manoeuvre"}
        np.savez_compressed(path, **arrays)
    assert main(args) == 0
    assert "Runs trained in this invocation: 0" in (out / "results.md").read_text()
    again = json.loads((out / "results.json").read_text())["by_manoeuvre"]
    assert again == by_man


def test_targets_say_met_missed_or_unknown():
    ratio = {"mean": 0.5, "ci95": [0.4, 0.9]}
    results = {
        "ratios": {"box_orfp_3s": ratio, "ctr_orfp_3s": {"mean": 0.5, "ci95": [0.3, 1.2]},
                   "l2_3s": {"mean": 1.05, "ci95": [1.0, 1.1]}},
        "table1": {"vanilla": {"l2_3s": {"mean": 0.3, "std": 0.0}}},
        "baselines": {"constant_velocity": {"l2_3s": 0.5}},
        "recall_reached": {"vanilla": [True, True], "ellipse": [True, False]},
        "table2": {t: {"box_orfp_3s": {"mean": b}, "l2_3s": {"mean": l2}}
                   for t, b, l2 in (("0.5", 0.03, 1.0), ("1", 0.02, 1.0), ("none", 0.01, 2.0))},
    }  # fmt: skip
    met = [t["met"] for t in targets(results)]
    # box: met; ctr: interval crosses 1; l2 1.05 > 1.03; 0.3/0.5 = 0.6x; a seed missed; order
    assert met == [True, False, False, True, False, True]
    assert [t["met"] for t in targets({})] == [None, None, None, None, False, None]


def test_the_machine_line_names_the_cpu_and_its_vector_extensions():
    info = "processor\t: 0\nmodel name\t: Xeon Y\nflags\t\t: fpu avx2 avx512f amx_bf16\n"
    assert cpu_model(info + "processor\t: 1\nmodel name\t: other\n") == (
        "Xeon Y (avx2, avx512f, amx_bf16)"
    )
    assert cpu_model("model name\t: AMD EPYC\nflags\t: fpu sse2 avx2\n") == "AMD EPYC (avx2)"
    assert cpu_model("") != ""  # no /proc/cpuinfo: the platform's name


def test_history_skip_bins_reaches_the_network_and_the_run_names(data_dir, tmp_path):
    """``--history-skip-bins``: the comparison's network gets it and its runs get their own
    names (``_g1``), so a --work folder never mixes them with the default's; bad values are
    errors naming the field."""
    from agents.compare import CompareConfig, _Runner

    def runner(skip: int) -> _Runner:
        cfg = CompareConfig(
            data=str(data_dir), work=str(tmp_path), seeds=1, val_scenes=1, history_skip_bins=skip
        )
        return _Runner(cfg)

    plain, above = runner(0), runner(1)
    assert plain.model.history_skip_bins == 0 and above.model.history_skip_bins == 1
    assert above.model.history_roi
    names = [r.train_config("ellipse", "1", 1.17, 0).out for r in (plain, above)]
    pre = [r.pretrain_config(0).out for r in (plain, above)]  # type: ignore[union-attr]
    assert "_g1" in names[1] and "_g1" not in names[0] and names[0] != names[1]
    assert "_g1" in pre[1] and pre[0] != pre[1]
    with pytest.raises(ValueError, match="history_skip_bins"):
        CompareConfig(history_skip_bins=-1)


def test_validation_recall_falls_back_to_the_peak_in_steps_of_five_percent():
    from agents.compare import validation_recall

    assert validation_recall(0.7904) == 0.75
    assert validation_recall(0.75) == 0.75
    assert validation_recall(0.7999999999) == 0.75
    assert validation_recall(0.6) == 0.6
    assert validation_recall(0.59) is None
    assert validation_recall(None) is None
    assert validation_recall(float("nan")) is None


def test_lambda_is_selected_at_the_fallback_recall():
    """select_lambda evaluates the grid at the recall it is given, selects as at 0.8 and says
    at which recall; a grid that reaches nothing keeps the default and names the recall."""
    from types import SimpleNamespace

    from agents.compare import LAMBDA_GRID, select_lambda
    from agents.config import DEFAULT_LAMBDA

    calls = []

    class Runner:
        cfg = SimpleNamespace(quick=False, lambda_grid=True, l2_tolerance=0.03, lambda_extensions=0)

        def __init__(self, reach: bool) -> None:
            self.reach = reach

        def run(self, kind, truncation, lam, seed, split, target_recall=0.8):
            calls.append((lam, split, target_recall))
            if not self.reach:
                return {"lam": lam, "l2_avg": None}
            # Larger lambdas: fewer off-road waypoints, a little more l2.
            return {"lam": lam, "l2_avg": 1.0 + 0.001 * lam, "box_orfp_avg": 1.0 / (1 + lam)}

    sel = select_lambda(Runner(True), "ellipse", "1", 1.0, 0.75)
    assert sel.lam == max(LAMBDA_GRID["ellipse"])
    assert "at 75% recall" in sel.how and sel.how.startswith("selected")
    assert {c[1:] for c in calls} == {("val", 0.75)}
    assert [c[0] for c in calls] == list(LAMBDA_GRID["ellipse"])
    sel = select_lambda(Runner(False), "offroad", "1", 1.0, 0.75)
    assert sel.lam == DEFAULT_LAMBDA["offroad"]
    assert (
        sel.how == "default (not selected: no model of the grid reached 75% recall on validation)"
    )


def _fake_runner(l2_of, box_of, extensions: int):
    """A runner whose validation trials score ``l2_of(lam)`` and ``box_of(lam)``."""
    from types import SimpleNamespace

    class Runner:
        cfg = SimpleNamespace(
            quick=False, lambda_grid=True, l2_tolerance=0.03, lambda_extensions=extensions
        )

        def __init__(self) -> None:
            self.calls: list[float] = []

        def run(self, kind, truncation, lam, seed, split, target_recall=0.8):
            assert (seed, split) == (0, "val")
            self.calls.append(lam)
            return {"lam": lam, "l2_avg": l2_of(lam), "box_orfp_avg": box_of(lam)}

    return Runner()


def test_lambda_grid_is_extended_while_its_largest_value_is_within_the_l2_tolerance():
    """While the largest lambda tried keeps validation l2 within the tolerance, a larger one (x3)
    is tried, at most ``lambda_extensions`` of them; the selection is then the lowest BoxORFP
    within the tolerance, wherever it lies. A grid whose largest value is out of the tolerance
    tries nothing more."""
    from agents.compare import LAMBDA_GRID, select_lambda

    grid = list(LAMBDA_GRID["ellipse"])
    top = max(grid)
    # l2 leaves the tolerance above 9x the grid's top; BoxORFP is lowest at 3x.
    runner = _fake_runner(
        lambda lam: 1.0 + (lam > 9 * top), lambda lam: abs(lam - 3 * top), extensions=5
    )
    sel = select_lambda(runner, "ellipse", "1", 1.0)
    assert runner.calls == [*grid, 3 * top, 9 * top, 27 * top]
    assert sel.lam == 3 * top
    assert sel.how.endswith(
        f"extended to {3 * top:g}, {9 * top:g}, {27 * top:g}, until the largest left the l2 "
        "tolerance)"
    )
    assert len(sel.trials) == len(grid) + 3
    # A noisy interior minimum does not stop the search: the gain beyond the grid is found.
    mid = sorted(grid)[1]
    box = {mid: 0.5, 3 * top: 0.1}
    runner = _fake_runner(lambda lam: 1.0 + (lam > 3 * top), lambda lam: box.get(lam, 0.6), 5)
    sel = select_lambda(runner, "ellipse", "1", 1.0)
    assert runner.calls == [*grid, 3 * top, 9 * top] and sel.lam == 3 * top
    # l2 never leaves the tolerance: capped at lambda_extensions.
    runner = _fake_runner(lambda lam: 1.0, lambda lam: 1.0 / (1 + lam), extensions=1)
    sel = select_lambda(runner, "ellipse", "1", 1.0)
    assert runner.calls == [*grid, 3 * top] and sel.lam == 3 * top
    assert sel.how.endswith(
        "the largest still within the l2 tolerance, at the --lambda-extensions cap)"
    )
    # The first extension breaks the l2 tolerance: the grid's top stays selected.
    runner = _fake_runner(lambda lam: 1.0 + (lam > top), lambda lam: 1.0 / (1 + lam), extensions=3)
    sel = select_lambda(runner, "ellipse", "1", 1.0)
    assert runner.calls == [*grid, 3 * top] and sel.lam == top
    # The grid's largest value is out of the tolerance: no extension.
    runner = _fake_runner(lambda lam: 1.0 + (lam >= top), lambda lam: abs(lam - mid), extensions=3)
    sel = select_lambda(runner, "ellipse", "1", 1.0)
    assert runner.calls == grid and sel.lam == mid and "extended" not in sel.how


def _reseeded_copy(src: Path, dst: Path, seed: int) -> Path:
    """A copy of a dataset whose manifest says it was generated with ``seed`` (its scenes are
    the same: enough for the harness's seed checks and split plumbing)."""
    shutil.copytree(src, dst)
    manifest = json.loads((dst / "manifest.json").read_text())
    manifest["config"]["seed"] = seed
    (dst / "manifest.json").write_text(json.dumps(manifest))
    return dst


def test_val_data_validates_on_its_own_scenes_and_trains_on_all_of_data(data_dir, tmp_path):
    val = _reseeded_copy(data_dir, tmp_path / "val", 7000)
    default = _Runner(CompareConfig(quick=True, data=str(data_dir), work=str(tmp_path / "a")))
    runner = _Runner(
        CompareConfig(quick=True, data=str(data_dir), val_data=str(val), work=str(tmp_path / "b"))
    )
    assert default.n_val == 1 and default.val_scenes == 1  # the last scene of --data
    assert runner.n_val == 0 and runner.val_scenes == 2  # every scene of --val-data
    assert len(runner.train_set) > len(default.train_set)  # --data trains on both its scenes
    assert "_v0_" in runner.pretrain_config(0).out  # runs kept apart from the default split's
    # an evaluation stored for another validation set is not reused
    assert runner.split_data("val") != default.split_data("val")
    assert runner.split_data("val")["config"]["seed"] == 7000
    with pytest.raises(ValueError, match="--val-data .* shares 2 scene seeds with --data"):
        _Runner(CompareConfig(quick=True, data=str(data_dir), val_data=str(data_dir)))
    test = _reseeded_copy(data_dir, tmp_path / "test", 7000)
    with pytest.raises(ValueError, match="--test-data .* with --val-data"):
        _Runner(
            CompareConfig(quick=True, data=str(data_dir), val_data=str(val), test_data=str(test))
        )


def test_compare_quick_with_val_data_says_where_it_validated(data_dir, tmp_path):
    val = _reseeded_copy(data_dir, tmp_path / "val", 7000)
    out = tmp_path / "docs"
    args = ["--quick", "--seeds", "1", "--data", str(data_dir), "--val-data", str(val)]
    args += ["--out", str(out), "--work", str(tmp_path / "work"), "--no-figures"]
    assert main(args) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["validation"]["data"] == str(val) and results["validation"]["scenes"] == 2
    md = (out / "results.md").read_text()
    assert f"- Validation (lambda): `{val}`:" in md and "seed=7000; 2 scenes" in md
    evals = list((tmp_path / "work").glob("vanilla_*/eval_val.json"))
    assert evals and json.loads(evals[0].read_text())["data"]["config"]["seed"] == 7000
