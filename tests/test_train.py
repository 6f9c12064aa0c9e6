"""``agents train``: the CLI, a smoke run on generated data, exact kill-and-resume (also after a
torn metrics line), checkpoint checksums, non-finite losses, DDP with two gloo processes, bf16
and clear errors on missing or corrupt datasets."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
import tyro

import agents.model.multixnet as mx
from agents.config import LossConfig, ModelConfig, TrainConfig, is_resumable, resume_mismatch
from agents.train import (
    CheckpointChecksumError,
    NonFiniteLossError,
    StepSampler,
    UnverifiedCheckpointWarning,
    config_from_dict,
    load_checkpoint,
    main,
    state_digest,
    train,
)


@pytest.fixture(scope="module")
def data_dir(tiny_data: Path) -> Path:
    return tiny_data


class SyntheticSamples(torch.utils.data.Dataset):
    """Training samples with the documented shapes (no scene generation): fast loop tests."""

    def __init__(self, synthetic_batch: Callable[..., dict], n: int = 6) -> None:
        self.items = []
        for i in range(n):
            b = synthetic_batch(b=1, seed=i)
            self.items.append({k: v[0] for k, v in b.items()})

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        return self.items[i]


@pytest.fixture
def make_cfg(tiny_model: ModelConfig) -> Callable[..., TrainConfig]:
    """``make_cfg(out, **fields)``: a short training run of the tiny model."""

    def make(out: Path, **kw) -> TrainConfig:
        base = dict(
            out=str(out),
            steps=4,
            batch_size=2,
            ckpt_every=2,
            log_every=1,
            warmup=1,
            model=tiny_model,
        )
        base.update(kw)
        return TrainConfig(**base)

    return make


def test_help_lists_the_options(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    for flag in ("--loss", "--truncation", "--lambda", "--seed", "--device", "--data", "--steps"):
        assert flag in text
    assert "--batch-size" in text and "--resume" in text and "--bf16" in text
    assert "Weight lambda of the scene-compliance term" in text  # field docstrings


def test_bad_arguments_are_rejected(capsys):
    assert main(["--loss", "l2"]) == 2
    with pytest.raises(ValueError, match="steps"):
        TrainConfig(steps=0)
    with pytest.raises(ValueError, match="lambda"):
        TrainConfig(loss_config=LossConfig(lam=-1.0))


def test_loss_flags_fill_the_nested_loss_config():
    args = ["--loss", "offroad", "--truncation", "none", "--lambda", "0.5"]
    cfg = tyro.cli(TrainConfig, args=args)
    assert cfg.loss_config == LossConfig(kind="offroad", truncation="none", lam=0.5)
    assert tyro.cli(TrainConfig, args=[]).loss_config == LossConfig()
    assert LossConfig(kind="offroad").lam_effective == 5.0
    assert LossConfig(kind="ellipse", lam=0.5).lam_effective == 0.5


def test_config_dict_keeps_flat_loss_keys_and_round_trips(tiny_model):
    cfg = TrainConfig(
        loss_config=LossConfig(kind="point_dtr", truncation="2", lam=3.0), model=tiny_model
    )
    d = json.loads(json.dumps(cfg.to_dict()))
    assert (d["loss"], d["truncation"], d["lam"]) == ("point_dtr", "2", 3.0)
    assert "loss_config" not in d
    assert config_from_dict(d) == cfg
    assert config_from_dict(dataclasses.asdict(cfg)) == cfg  # the nested form reads too


def test_resumable_fields_are_marked_in_the_field_metadata(tiny_model):
    marked = {f.name for f in dataclasses.fields(TrainConfig) if is_resumable(f)}
    resumable = {"steps", "resume", "out", "rrd", "workers", "ckpt_every", "log_every", "threads"}
    assert marked == resumable
    cfg = TrainConfig(model=tiny_model)
    longer = dataclasses.replace(cfg, steps=9, out="elsewhere", threads=2, resume=True)
    assert resume_mismatch(cfg, longer) == []
    other = dataclasses.replace(
        cfg,
        seed=1,
        loss_config=LossConfig(kind="vanilla"),
        model=dataclasses.replace(tiny_model, fpn_channels=8),
    )
    assert resume_mismatch(cfg, other) == ["loss_config.kind", "seed", "model.fpn_channels"]


def test_missing_and_corrupt_dataset_give_clear_errors(tmp_path, data_dir, capsys):
    assert main(["--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["--data", str(empty), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "error" in err and "manifest" in err.lower()
    bad = tmp_path / "corrupt"
    shutil.copytree(data_dir, bad)
    shard = sorted(p for p in bad.rglob("*.parquet"))[0]
    shard.write_bytes(shard.read_bytes()[:-100] + b"x" * 100)
    assert main(["--data", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert shard.name in err


def test_smoke_training_on_generated_data(tiny_model_args, tmp_path, data_dir):
    out = tmp_path / "run"
    args = ["--data", str(data_dir), "--out", str(out), "--steps", "50", "--batch-size", "1"]
    args += ["--loss", "ellipse", "--log-every", "5", "--ckpt-every", "25", "--warmup", "5"]
    assert main(args + tiny_model_args) == 0
    lines = [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == list(range(5, 51, 5))
    assert {"total", "detection", "box", "trajectory", "ellipse", "lr"} <= set(lines[0])
    assert lines[-1]["total"] < lines[0]["total"]
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    assert state["step"] == 50 and state["config"]["loss"] == "ellipse"
    assert not list(out.glob(".*tmp*"))  # atomic writes leave no temporaries


def test_kill_and_resume_is_identical(make_cfg, synthetic_batch, tmp_path):
    data = SyntheticSamples(synthetic_batch, 4)
    straight = train(make_cfg(tmp_path / "a"), dataset=data, progress=False)

    class Killed(Exception):
        pass

    def kill_at_3(step: int, terms: dict) -> None:
        if step == 3:  # after the step-2 checkpoint: step 3 is lost
            raise Killed

    with pytest.raises(Killed):
        train(make_cfg(tmp_path / "b"), dataset=data, progress=False, callback=kill_at_3)
    assert len((tmp_path / "b" / "metrics.jsonl").read_text().splitlines()) == 3
    resumed = train(make_cfg(tmp_path / "b", resume=True), dataset=data, progress=False)
    assert resumed["last"] == straight["last"]
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)
    assert a["step"] == b["step"] == 4
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert (tmp_path / "a" / "metrics.jsonl").read_text() == (
        tmp_path / "b" / "metrics.jsonl"
    ).read_text()
    # a different seed gives different weights (the comparison above can fail)
    other = train(make_cfg(tmp_path / "c", seed=1, steps=2), dataset=data, progress=False)
    first = json.loads((tmp_path / "a" / "metrics.jsonl").read_text().splitlines()[1])
    assert {k: v for k, v in other["last"].items()} != {k: first[k] for k in other["last"]}


class Killed(Exception):
    pass


def _kill_at_3(step: int, terms: dict) -> None:
    if step == 3:  # after the step-2 checkpoint: step 3 is lost
        raise Killed


def test_resume_drops_a_torn_last_metrics_line(make_cfg, synthetic_batch, tmp_path):
    data = SyntheticSamples(synthetic_batch, 4)
    train(make_cfg(tmp_path / "a"), dataset=data, progress=False)
    with pytest.raises(Killed):
        train(make_cfg(tmp_path / "b"), dataset=data, progress=False, callback=_kill_at_3)
    metrics = tmp_path / "b" / "metrics.jsonl"
    with metrics.open("a") as f:  # killed while writing the step-4 line
        f.write('{"step": 4, "lr": 0.00')
    with pytest.warns(UserWarning, match=r"metrics\.jsonl:4: dropped the torn last line"):
        train(make_cfg(tmp_path / "b", resume=True), dataset=data, progress=False)
    assert metrics.read_text() == (tmp_path / "a" / "metrics.jsonl").read_text()
    assert not list((tmp_path / "b").glob(".*tmp*"))


def test_resume_refuses_a_corrupt_metrics_line_naming_file_and_line(
    make_cfg, synthetic_batch, tmp_path
):
    data = SyntheticSamples(synthetic_batch, 4)
    with pytest.raises(Killed):
        train(make_cfg(tmp_path / "b"), dataset=data, progress=False, callback=_kill_at_3)
    metrics = tmp_path / "b" / "metrics.jsonl"
    lines = metrics.read_text().splitlines()
    lines[1] = lines[1][:10] + "#" + lines[1][11:]
    metrics.write_text("".join(ln + "\n" for ln in lines))
    before = metrics.read_text()
    with pytest.raises(ValueError, match=rf"{re.escape(str(metrics))}:2: not a JSON line"):
        train(make_cfg(tmp_path / "b", resume=True), dataset=data, progress=False)
    assert metrics.read_text() == before  # left as it was


def _flip_a_weight_byte(path: Path) -> str:
    """Flip one byte inside the data of the largest model tensor; return the tensor's name."""
    state = torch.load(path, weights_only=False)
    name, weight = max(state["model"].items(), key=lambda kv: kv[1].numel())
    blob = bytearray(path.read_bytes())
    data = bytes(weight.untyped_storage())  # as stored (channels-last weights are permuted)
    at = blob.find(data)
    assert at >= 0 and blob.find(data, at + 1) < 0
    blob[at + len(data) // 2 + 1] ^= 0x40
    path.write_bytes(bytes(blob))
    return name


def test_checkpoint_checksum_catches_a_flipped_byte(make_cfg, synthetic_batch, tmp_path):
    train(
        make_cfg(tmp_path / "a", steps=2),
        dataset=SyntheticSamples(synthetic_batch, 2),
        progress=False,
    )
    path = tmp_path / "a" / "checkpoint.pt"
    good = load_checkpoint(path)
    assert good["checksum"] == f"sha256:{state_digest(good)}"
    name = _flip_a_weight_byte(path)
    raw = torch.load(path, weights_only=False)  # torch itself does not notice
    assert not torch.equal(raw["model"][name], good["model"][name])
    with pytest.raises(CheckpointChecksumError, match=rf"{re.escape(str(path))}.*checksum"):
        load_checkpoint(path)


def test_checkpoint_without_checksum_loads_with_a_warning(make_cfg, synthetic_batch, tmp_path):
    train(
        make_cfg(tmp_path / "a", steps=2),
        dataset=SyntheticSamples(synthetic_batch, 2),
        progress=False,
    )
    path = tmp_path / "a" / "checkpoint.pt"
    state = torch.load(path, weights_only=False)
    del state["checksum"]
    old = tmp_path / "old.pt"
    torch.save(state, old)
    with pytest.warns(UnverifiedCheckpointWarning, match=re.escape(str(old))):
        loaded = load_checkpoint(old)
    assert loaded["step"] == 2


def test_resume_refuses_a_corrupt_checkpoint(make_cfg, synthetic_batch, tmp_path):
    data = SyntheticSamples(synthetic_batch, 2)
    train(make_cfg(tmp_path / "a", steps=2), dataset=data, progress=False)
    path = tmp_path / "a" / "checkpoint.pt"
    _flip_a_weight_byte(path)
    with pytest.raises(CheckpointChecksumError, match=re.escape(str(path))):
        train(make_cfg(tmp_path / "a", steps=4, resume=True), dataset=data, progress=False)


def test_resume_refuses_a_different_config(make_cfg, synthetic_batch, tmp_path):
    data = SyntheticSamples(synthetic_batch, 2)
    train(make_cfg(tmp_path / "a", steps=2), dataset=data, progress=False)
    with pytest.raises(ValueError, match="loss"):
        train(
            make_cfg(tmp_path / "a", steps=4, loss_config=LossConfig(kind="vanilla"), resume=True),
            dataset=data,
            progress=False,
        )


def test_init_starts_from_pretrained_weights(make_cfg, synthetic_batch, tmp_path, tiny_model):
    """``--init``: the run starts from the checkpoint's weights (a fresh optimizer), so a run of
    one step at lr ~ 0 ends where the pretraining ended; another architecture is refused."""
    data = SyntheticSamples(synthetic_batch, 2)
    pre = tmp_path / "pre"
    train(
        make_cfg(pre, steps=2, loss_config=LossConfig(kind="vanilla")), dataset=data, progress=False
    )
    ckpt = str(pre / "checkpoint.pt")
    train(
        make_cfg(tmp_path / "ft", steps=1, lr=1e-12, warmup=0, init=ckpt),
        dataset=data,
        progress=False,
    )
    a = load_checkpoint(pre / "checkpoint.pt")["model"]
    b = load_checkpoint(tmp_path / "ft" / "checkpoint.pt")["model"]
    assert set(a) == set(b)
    weights = [k for k in a if "running_" not in k and "num_batches" not in k]  # BN stats move
    assert len(weights) > 10
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-6) for k in weights)
    assert json.loads((tmp_path / "ft" / "config.json").read_text())["init"] == ckpt
    other = dataclasses.replace(tiny_model, traj_hidden=tiny_model.traj_hidden + 1)
    with pytest.raises(ValueError, match="traj_hidden"):
        train(make_cfg(tmp_path / "bad", init=ckpt, model=other), dataset=data, progress=False)


def test_non_finite_loss_stops_naming_the_term(make_cfg, synthetic_batch, tmp_path, monkeypatch):
    real = mx.trajectory_terms

    def poisoned(*args, **kwargs):
        terms = real(*args, **kwargs)
        terms["ellipse"] = terms["ellipse"] + float("nan")
        return terms

    monkeypatch.setattr(mx, "trajectory_terms", poisoned)
    with pytest.raises(NonFiniteLossError, match="'ellipse'"):
        train(
            make_cfg(tmp_path / "nan"), dataset=SyntheticSamples(synthetic_batch, 2), progress=False
        )


def test_bf16_autocast_runs(make_cfg, synthetic_batch, tmp_path):
    r = train(
        make_cfg(tmp_path / "bf16", steps=2, bf16=True),
        dataset=SyntheticSamples(synthetic_batch, 2),
        progress=False,
    )
    assert all(torch.isfinite(torch.tensor(v)) for v in r["last"].values())


def test_step_sampler_is_a_function_of_the_step():
    s = StepSampler(10, 3, seed=0, start=0, steps=8)
    batches = list(s)
    assert [s.batch(i) for i in range(8)] == batches
    assert sorted(sum(batches[:4], [])[:10]) == list(range(10))  # one epoch is a permutation
    assert list(StepSampler(10, 3, seed=0, start=5, steps=8)) == batches[5:]
    r0 = StepSampler(10, 2, 0, 0, 4, rank=0, world=2)
    r1 = StepSampler(10, 2, 0, 0, 4, rank=1, world=2)
    assert not set(r0.batch(0)) & set(r1.batch(0))


def test_ddp_two_gloo_processes(tiny_model_args, repo_root, tmp_path, data_dir):
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    cmd += ["-m", "agents.train", "--data", str(data_dir), "--out", str(out), "--steps", "3"]
    cmd += ["--batch-size", "1", "--log-every", "1", "--threads", "1"] + tiny_model_args
    env = dict(os.environ, PYTHONPATH=str(repo_root), OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=repo_root, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    assert state["step"] == 3
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 3  # rank 0 alone writes


def test_frozen_first_stage_trains_the_head_alone(make_cfg, synthetic_batch, tmp_path):
    """``freeze_first_stage``: backbone and detection head (BN statistics included) end exactly
    as --init left them, the trajectory head moves; the cached step's loss equals the full
    model's second-stage loss on the same batch; kill-and-resume is exact; no --init is an
    error naming the field."""
    from agents.frozen import FirstStageCache, SecondStageView
    from agents.train import build_model

    data = SyntheticSamples(synthetic_batch, 4)
    pre = tmp_path / "pre"
    train(make_cfg(pre, loss_config=LossConfig(kind="vanilla")), dataset=data, progress=False)
    ckpt = str(pre / "checkpoint.pt")
    cfg = make_cfg(tmp_path / "ft", init=ckpt, freeze_first_stage=True, lr=1e-2)
    train(cfg, dataset=data, progress=False)
    a = load_checkpoint(pre / "checkpoint.pt")["model"]
    b = load_checkpoint(tmp_path / "ft" / "checkpoint.pt")["model"]
    frozen = [k for k in a if k.startswith(("backbone.", "det_head."))]
    head = [k for k in a if k.startswith("traj_head.") and a[k].is_floating_point()]
    assert frozen and head
    assert all(torch.equal(a[k], b[k]) for k in frozen)
    assert any(not torch.equal(a[k], b[k]) for k in head)

    # The cached features give the loss the full forward gives (no RoI jitter, GT RoIs).
    model_cfg = dataclasses.replace(cfg.model, roi_jitter_xy=0.0, roi_jitter_theta=0.0)
    model_cfg = dataclasses.replace(model_cfg, roi_detections=0.0)
    model = build_model(model_cfg, cfg.loss_config, torch.device("cpu"), False)
    model.load_state_dict(b)
    model.eval()
    cache = FirstStageCache(model, data, torch.device("cpu"), progress=False)
    view = SecondStageView(data)
    batch = torch.utils.data.default_collate([view[0], view[1]])
    assert "lidar" not in batch and batch["index"].tolist() == [0, 1]
    feats, motion, _ = cache.gather([0, 1], torch.device("cpu"))
    cached = model.second_stage_losses(batch, feats, motion, None)
    full_batch = torch.utils.data.default_collate([data[0], data[1]])
    with torch.no_grad():
        f, _, _, m = model.first_stage(full_batch)
    direct = model.second_stage_losses(full_batch, f, m, None)
    assert set(cached) == set(direct)
    for k in cached:  # float16 storage of the features
        assert torch.allclose(cached[k], direct[k], rtol=2e-2, atol=1e-3), k

    with pytest.raises(Killed):
        train(
            make_cfg(tmp_path / "k", init=ckpt, freeze_first_stage=True, lr=1e-2),
            dataset=data,
            progress=False,
            callback=_kill_at_3,
        )
    resumed = train(
        make_cfg(tmp_path / "k", init=ckpt, freeze_first_stage=True, lr=1e-2, resume=True),
        dataset=data,
        progress=False,
    )
    straight = json.loads((tmp_path / "ft" / "metrics.jsonl").read_text().splitlines()[-1])
    assert resumed["last"]["total"] == straight["total"]
    with pytest.raises(ValueError, match="freeze_first_stage needs TrainConfig.init"):
        make_cfg(tmp_path / "bad", freeze_first_stage=True)


def test_cached_dataset_returns_the_samples_it_packs(synthetic_batch):
    """CachedDataset keeps binary rasters as packed bits and gives back exactly the float
    samples of the dataset it wraps (non-binary values too)."""
    from agents.train import CachedDataset, _Bits

    data = SyntheticSamples(synthetic_batch, 3)
    data.items[1]["map"] = data.items[1]["map"] * 0.5  # not binary: kept as it is
    cached = CachedDataset(data).fill(progress=False)
    assert isinstance(cached.cache[0]["lidar"], _Bits)
    assert not isinstance(cached.cache[1]["map"], _Bits)
    for i in range(3):
        a, b = data[i], cached[i]
        assert set(a) == set(b)
        for k in a:
            assert b[k].dtype == (
                torch.float32 if k in ("lidar", "map", "drivable") else a[k].dtype
            )
            assert torch.equal(a[k].to(b[k].dtype), b[k]), (i, k)
    assert cached.cache[0]["lidar"].bits.nbytes * 8 >= data[0]["lidar"].numel()


def test_frozen_first_stage_takes_a_new_head_on_a_pretrained_detector(
    make_cfg, synthetic_batch, tmp_path
):
    """A frozen first stage initialises from a checkpoint whose second stage differs (a new
    trajectory head on a pretrained detector): the first stage is the checkpoint's; without
    freezing, or with another first stage, the init is refused naming the fields."""
    data = SyntheticSamples(synthetic_batch, 2)
    pre = tmp_path / "pre"
    train(
        make_cfg(pre, steps=2, loss_config=LossConfig(kind="vanilla")), dataset=data, progress=False
    )
    ckpt = str(pre / "checkpoint.pt")
    base = make_cfg(tmp_path / "x").model
    head = dataclasses.replace(base, history_roi=True, history_samples=(8, 4))
    train(
        make_cfg(tmp_path / "new", steps=2, init=ckpt, freeze_first_stage=True, model=head),
        dataset=data,
        progress=False,
    )
    a = load_checkpoint(pre / "checkpoint.pt")["model"]
    b = load_checkpoint(tmp_path / "new" / "checkpoint.pt")["model"]
    assert any(k.startswith("history.") for k in b)
    assert all(torch.equal(a[k], b[k]) for k in a if k.startswith(("backbone.", "det_head.")))
    with pytest.raises(ValueError, match="history_roi"):
        train(make_cfg(tmp_path / "bad", init=ckpt, model=head), dataset=data, progress=False)
    other = dataclasses.replace(head, fpn_channels=base.fpn_channels + 1)
    with pytest.raises(ValueError, match="fpn_channels"):
        train(
            make_cfg(tmp_path / "bad2", init=ckpt, freeze_first_stage=True, model=other),
            dataset=data,
            progress=False,
        )


def test_second_stage_view_history_equals_the_lidar_path(make_cfg, synthetic_batch):
    """A ``history_roi`` model's second-stage loss from the view's ``history`` (packed in a
    ``CachedDataset``, or computed from a plain dataset) equals the loss from the full LiDAR;
    the view unpacks neither ``lidar`` nor ``map``."""
    from agents.frozen import SecondStageView
    from agents.train import CachedDataset, build_model

    data = SyntheticSamples(synthetic_batch, 3)
    cached = CachedDataset(data)
    full = torch.utils.data.default_collate([data[0], data[2]])
    for skip in (0, 1):  # the history at any height, and above the ground's bin
        cfg = make_cfg(Path("unused")).model
        cfg = dataclasses.replace(
            cfg,
            history_roi=True,
            history_samples=(8, 4),
            history_skip_bins=skip,
            roi_jitter_xy=0.0,
            roi_jitter_theta=0.0,
        )
        model = build_model(cfg, LossConfig(kind="vanilla"), torch.device("cpu"), False).eval()
        with torch.no_grad():
            f, _, _, m = model.first_stage(full)
            direct = model.second_stage_losses(full, f, m, None)
            for base in (data, cached):
                view = SecondStageView(base, t_history=model.t_history, skip_bins=skip)
                items = [view[0], view[2]]
                assert not {"lidar", "map"} & set(items[0])
                assert items[0]["history"].shape[0] == model.t_history
                batch = torch.utils.data.default_collate(items)
                got = model.second_stage_losses(batch, f, m, None)
                assert set(got) == set(direct)
                for k in got:
                    torch.testing.assert_close(got[k], direct[k])
    assert {(0, model.t_history, 0), (0, model.t_history, 1)} <= set(cached.histories)
    cached = CachedDataset(data)
    assert set(cached[1]) == set(data[1])  # the history memo stays out of the samples
    cached.history(1, model.t_history)
    assert set(cached[1]) == set(data[1])
    assert set(cached.cache[1]) == set(data[1]) and (1, model.t_history, 0) in cached.histories
