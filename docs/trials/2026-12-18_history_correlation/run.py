"""The committed comparison's seed-0 pretraining widened to ``history_correlation=True`` (the new
inputs of the trajectory MLP start at zero weight, so the widened model computes what the
pretrained one did), then the comparison's 600-step vanilla second stage on the frozen first
stage, evaluated on the test scenes.

Usage: python run.py PRETRAIN_DIR WORK
(PRETRAIN_DIR: the comparison's ``pretrain_s0_n3000_b4_r2_v10_g1``; WORK: a new --work.)
"""

from __future__ import annotations

import copy
import dataclasses
import json
import sys
import time
from pathlib import Path

import torch

import agents.compare as compare
from agents.config import ModelConfig
from agents.model import MultiXNet
from agents.train import load_checkpoint, save_checkpoint_atomic


def widen(src: Path, dst: Path) -> None:
    state = load_checkpoint(src / "checkpoint.pt")
    state.pop("checksum")
    cfg = ModelConfig(**state["config"]["model"])
    new_cfg = dataclasses.replace(cfg, history_correlation=True)
    old, new = MultiXNet(cfg), MultiXNet(new_cfg)
    old.load_state_dict(state["model"])
    assert old.history is not None and new.history is not None
    weights = new.state_dict()
    # The MLP reads [RoI conv | size (2) | history | prior]; the new history inputs follow the old.
    cut = old.traj_head.mlp[0].in_features - 3 * old.t_future
    added = new.history.out_features - old.history.out_features
    for name, value in state["model"].items():
        if name == "traj_head.mlp.0.weight":
            w = torch.zeros_like(weights[name])
            w[:, :cut] = value[:, :cut]
            w[:, cut + added :] = value[:, cut:]
            weights[name] = w
        else:
            weights[name] = value
    new.load_state_dict(weights)
    state["model"] = new.state_dict()
    state["config"] = copy.deepcopy(state["config"])
    state["config"]["model"] = dataclasses.asdict(new_cfg)
    state["config"]["out"] = str(dst)
    dst.mkdir(parents=True, exist_ok=True)
    save_checkpoint_atomic(dst / "checkpoint.pt", state)


def main(pretrain: str, work: str) -> None:
    compare.COMPARE_MODEL = dataclasses.replace(compare.COMPARE_MODEL, history_correlation=True)
    cfg = compare.CompareConfig(
        data="/work/data10/mixed", test_data="/work/data10/mixed_test", out=work, work=work
    )
    runner = compare._Runner(cfg)
    pre = runner.pretrain_config(0)
    assert pre is not None
    widen(Path(pretrain), Path(pre.out))
    t = time.time()
    res = runner.run("vanilla", "1", None, 0, "test")
    keys = ("ap", "l2_avg", "l2_3s", "box_orfp_avg", "box_orfp_3s")
    print(round(time.time() - t), json.dumps({k: res.get(k) for k in keys}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
