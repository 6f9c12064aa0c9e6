"""``agents evaluate``: the paper's protocol wired to real metrics, on a tiny generated dataset."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from rerun.chunk import RrdReader

from agents.evaluate import evaluate_model, format_table, main
from agents.model import MultiXNet
from agents.train import main as train_main
from agents.train import open_dataset
from scenegym.presets import get_preset
from scenegym.records import Detections
from scenegym.scene import CLASS_GROUPS, class_group
from scenegym.viz.recording import blueprint_views, empty_views, entity_rows


@pytest.fixture(scope="module")
def data_dir(tiny_data: Path) -> Path:
    return tiny_data


@pytest.fixture(scope="module")
def ckpt(data_dir, tmp_path_factory, tiny_model_args) -> Path:
    out = tmp_path_factory.mktemp("agents_eval_run")
    args = ["--data", str(data_dir), "--out", str(out), "--steps", "4", "--batch-size", "2"]
    assert train_main(args + ["--loss", "vanilla"] + tiny_model_args) == 0
    return out / "checkpoint.pt"


def verify(path: Path) -> None:
    rerun = Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(rerun), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


class Oracle(torch.nn.Module):
    """Returns the ground truth as its detections and trajectories (optionally shifted)."""

    def __init__(self, shift: float = 0.0, drop: int = 0, label: int | None = None) -> None:
        super().__init__()
        p = get_preset("cpu")
        self.grid, self.t_future, self.shift, self.drop = p.grid, p.t_future, shift, drop
        self.label = label  # None: no classes; -1: the true class; else this CLASS_GROUPS index

    def forward(self, batch):
        out = []
        for i in range(batch["lidar"].shape[0]):
            v = batch["gt_valid"][i].bool()
            boxes = batch["gt_boxes"][i][v]
            traj = torch.nan_to_num(batch["gt_future"][i][v]).clone()
            traj[..., 1] += self.shift
            keep = max(0, boxes.shape[0] - self.drop)
            scores = torch.linspace(1.0, 0.5, boxes.shape[0])[:keep]
            classes = None
            if self.label is not None:
                true = torch.from_numpy(class_group(batch["gt_classes"][i][v].numpy()))
                classes = true if self.label < 0 else torch.full_like(true, self.label)
                classes = classes[:keep]
            out.append(Detections(scores, boxes[:keep], traj[:keep], classes).validate())
        return out


def test_per_class_evaluation_matches_detections_to_their_class(data_dir):
    """Each class's detections are scored on that class's actors only: labelled with the true
    class the oracle is perfect everywhere; labelled all 'cyclist' it finds no vehicle."""
    ds = open_dataset(data_dir, "all")
    right = evaluate_model(Oracle(label=-1), ds, progress=False, oracle=False)
    counts = {name: m["num_gt"] for name, m in right["per_class"].items()}
    assert counts["vehicle"] == right["num_gt"] > 0
    for m in right["per_class"].values():
        if m["num_gt"]:
            assert m["ap"] == pytest.approx(1.0) and m["l2_3s"] == pytest.approx(0.0, abs=1e-4)
    wrong = evaluate_model(Oracle(label=CLASS_GROUPS.index("cyclist")), ds, progress=False)
    assert wrong["ap"] == 0.0 and not wrong["reached_recall"]
    assert wrong["per_class"]["vehicle"]["num_tp"] == 0
    assert wrong["per_class"]["cyclist"]["num_gt"] == counts["cyclist"]
    assert "pedestrian" in format_table(right)


def test_oracle_gets_perfect_scores(data_dir):
    # Labelled with the true classes: an unlabelled oracle's pedestrians and cyclists would
    # be false vehicle detections.
    ds = open_dataset(data_dir, "all")
    r = evaluate_model(Oracle(label=-1), ds, progress=False)
    assert r["num_gt"] > 0 and r["reached_recall"]
    assert r["ap"] == pytest.approx(1.0)
    assert r["l2_avg"] == pytest.approx(0.0, abs=1e-5) and r["l2_3s"] == pytest.approx(
        0.0, abs=1e-5
    )
    assert r["box_orfp_avg"] == 0.0 and r["ctr_orfp_3s"] == 0.0
    # The harness around the paper's protocol: vector-map compliance, the kinematic baselines
    # on the same actors (from the true track: close to, but not, the truth), the moving subset.
    assert r["dac_3s"] is not None and 0.0 <= r["dac_3s"] <= 1.0
    cv = r["baselines"]["constant_velocity"]
    assert 0.0 <= cv["l2_avg"] <= cv["l2_3s"] < 20.0
    # The oracle's boxes are the truth: constant velocity from them is the true track's.
    from_det = r["baselines"]["constant_velocity_from_detection"]
    assert from_det["l2_3s"] == pytest.approx(cv["l2_3s"], abs=1e-5)
    moving = r["subsets"]["moving"]
    assert 0 <= moving["num_tp"] <= r["num_tp"]
    if moving["num_tp"]:  # the tiny scenes' 4 s may hold no moving vehicle near the SDV
        assert moving["model"]["l2_3s"] == pytest.approx(0.0, abs=1e-4)
        assert 0.0 < cv["l2_3s"] and moving["constant_velocity"]["l2_3s"] >= cv["l2_3s"] * 0.5
    # Per ground-truth manoeuvre: every true positive in one; the oracle exact in each.
    by_man = r["subsets"]["by_manoeuvre"]
    assert sum(sub["num_tp"] for sub in by_man.values()) == r["num_tp"]
    assert by_man["static"]["num_tp"] == r["num_tp"] - moving["num_tp"]
    for sub in by_man.values():
        if sub["num_tp"]:
            assert sub["model"]["l2_3s"] == pytest.approx(0.0, abs=1e-4)
    assert "manoeuvre (3 s, truth)" in format_table(r) and "from_off_road" in format_table(r)
    shifted = evaluate_model(Oracle(shift=2.0, label=-1), ds, progress=False)
    assert shifted["l2_avg"] == pytest.approx(2.0, abs=1e-4)


def test_evaluate_cli_writes_table_and_json(ckpt, data_dir, tmp_path, capsys):
    out = tmp_path / "metrics.json"
    rrd = tmp_path / "pred.rrd"
    args = ["--ckpt", str(ckpt), "--data", str(data_dir), "--split", "val", "--out", str(out)]
    assert main(args + ["--rrd", str(rrd), "--rrd-frames", "2"]) == 0
    text = capsys.readouterr().out
    assert "AP@0.5" in text and "BoxORFP @3s" in text
    result = json.loads(out.read_text())
    for key in (
        "ap",
        "l2_avg",
        "l2_3s",
        "ctr_orfp_avg",
        "ctr_orfp_3s",
        "box_orfp_avg",
        "box_orfp_3s",
    ):
        assert key in result
    assert result["samples"] > 0 and result["step"] == 4
    if not result["reached_recall"]:  # a 4-step model: reported as such
        assert result["l2_avg"] is None
        assert "never reaches" in text
    assert rrd.exists() and rrd.stat().st_size > 0


def test_table_reports_unreached_recall():
    text = format_table(
        {"reached_recall": False, "max_recall": 0.31, "target_recall": 0.8, "ap": 0.1}
    )
    assert "never reaches 80% recall" in text and "n/a" in text


def test_evaluate_errors(tmp_path, data_dir, capsys):
    assert main(["--ckpt", str(tmp_path / "none.pt"), "--data", str(data_dir)]) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["--ckpt", str(bad), "--data", str(data_dir)]) == 2
    assert "corrupt" in capsys.readouterr().err


def test_evaluate_refuses_a_corrupted_checkpoint(ckpt, data_dir, tmp_path, capsys):
    """One flipped byte in a weight: exit code 2 and a message naming the file, no metrics."""
    state = torch.load(ckpt, weights_only=False)
    weight = max(state["model"].values(), key=lambda t: t.numel())
    data = bytes(weight.untyped_storage())
    blob = bytearray(ckpt.read_bytes())
    at = blob.find(data)
    assert at >= 0
    blob[at + len(data) // 2] ^= 0x01
    bad = tmp_path / "flipped.pt"
    bad.write_bytes(bytes(blob))
    out = tmp_path / "metrics.json"
    assert main(["--ckpt", str(bad), "--data", str(data_dir), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "checksum" in err and "Traceback" not in err
    assert not out.exists()


def test_prediction_replay_carries_the_scene(data_dir, tmp_path):
    """The --rrd replay: map, LiDAR, ground truth and BEV inputs beside the predictions."""
    rrd = tmp_path / "oracle.rrd"
    ds = open_dataset(data_dir, "all")
    evaluate_model(Oracle(shift=1.0), ds, rrd=str(rrd), rrd_frames=3, progress=False)
    verify(rrd)
    rows = entity_rows(rrd)
    for entity in ("/world/map/drivable", "/world/map/drivable/mesh", "/world/map/lane_boundaries"):
        assert rows[entity][0] >= 1, entity
    for entity in (
        "/world/ego",
        "/world/lidar",
        "/world/actors/gt",
        "/world/actors/gt_future",
        "/world/predictions/model/boxes",
        "/world/predictions/model/trajectories",
        "/world/predictions/model/orfp",
        "/world/predictions/gt/boxes",
        "/world/predictions/gt/future",
        "/bev/map",
        "/bev/drivable",
        "/bev/lidar",
        "/bev/gt",
        "/bev/gt_future",
        "/bev/predictions/model/boxes",
        "/bev/predictions/model/trajectories",
        "/metrics/model/detections",
        "/metrics/scene/ego_speed",
    ):
        assert rows[entity][0] == 3, entity
    assert empty_views(rrd) == []
    plots = {n: v["queries"] for n, v in blueprint_views(rrd).items() if v["origin"] == "metrics"}
    assert plots["Ego speed [m/s]"] == ["/metrics/scene/ego_speed"]
    assert plots["Detections [count]"] == ["/metrics/model/detections"]
    assert plots["LiDAR returns [count]"] == ["/metrics/scene/lidar_points"]
    # Labels: class, id and score of the matched ground truth.
    labels = []
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path == "/world/predictions/model/boxes":
            batch = chunk.to_record_batch()
            labels += batch.column(batch.schema.names.index("Boxes3D:labels")).to_pylist()
    first = labels[0][0]
    assert "#" in first and first.split()[0] in ("car", "suv", "truck", "bus"), first
    assert first.endswith(" 1.00"), first


def test_shared_first_stage_gives_each_models_own_evaluation(data_dir, tiny_model):
    """``FirstStageStore``: two models with one frozen first stage and different heads,
    evaluated through one store, get exactly the results of their own evaluations (the store
    computes the first stage once); a model with another first stage is refused."""
    from agents.frozen import FirstStageStore

    ds = open_dataset(data_dir, "all", stride=10)
    torch.manual_seed(0)
    a = MultiXNet(tiny_model)
    b = MultiXNet(tiny_model)
    b.backbone.load_state_dict(a.backbone.state_dict())
    b.det_head.load_state_dict(a.det_head.state_dict())
    a.det_head.cls.weight.data.zero_()  # detect everywhere: the second stages matter
    a.det_head.cls.bias.data.fill_(2.0)
    b.det_head.load_state_dict(a.det_head.state_dict())
    store = FirstStageStore()
    decodes = []
    for m in (a, b):  # count the NMS runs: the store decodes each sample once for both
        orig = m._decode
        m._decode = lambda lo, co, orig=orig: decodes.append(lo.shape[0]) or orig(lo, co)
    shared = [evaluate_model(m, ds, progress=False, first_stage=store) for m in (a, b)]
    assert len(store) == len(ds) and len(store.detections) == len(ds)
    assert sum(decodes) == len(ds)
    for m in (a, b):
        del m._decode
    own = [evaluate_model(m, ds, progress=False) for m in (a, b)]
    for s, o in zip(shared, own):
        s.pop("seconds"), o.pop("seconds")
        assert json.dumps(s, sort_keys=True, default=str) == json.dumps(
            o, sort_keys=True, default=str
        )
    assert shared[0]["num_detections"] > 0
    assert shared[0]["oracle"]["l2_avg"] != shared[1]["oracle"]["l2_avg"]  # other heads
    c = MultiXNet(tiny_model)
    with pytest.raises(ValueError, match="FirstStageStore"):
        evaluate_model(c, ds, progress=False, first_stage=store)
