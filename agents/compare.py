"""``agents compare``: the paper's Table 1 and Table 2 on scenegym data, with baselines and
confidence intervals.

Table 1: vanilla (MultiXNet), offroad (Niedoba et al.), ellipse (truncation 1) and point_dtr
(Wang et al.); Table 2: the ellipse loss with truncation 0.5, 1, 2 and none; each with ``--seeds``
seeds, mean and std over seeds of every metric (``scenegym.evaluation.METRICS`` and AP).

Training: per seed, one vanilla model is pretrained for ``--pretrain-steps`` (detection and
prediction); every model of that seed starts from it and trains ``--steps`` more with its own
loss (the same initialisation for every loss: detection differences do not decide the
comparison). lambda is chosen on the validation split (``--val-scenes`` scenes of ``--data``)
with the seed-0 models of a small grid: the lowest validation BoxORFP Avg among the lambdas whose
validation l2 Avg is within ``--l2-tolerance`` (3%) of vanilla's (the grid is extended upward
while its largest value stays within it, ``--lambda-extensions``), on the true positives at 0.8
recall - or, where vanilla's recall on the validation split peaks below 0.8, at that peak rounded
down to a multiple of 0.05 (every model of the grid shares the seed's frozen first stage, so all
reach it; the tables say so); when none can be selected (a peak below 0.6), the default lambda is
used and the tables say "default (not selected)". Table 2 reuses the ellipse lambda.

Evaluation: the test set is ``--test-data`` (every ``--test-stride``-th frame of every scene; its
scene seeds must not overlap the training data's). Beside the paper's protocol (true positives at
0.8 recall) it reports the constant-velocity and constant-turn-rate baselines from the true track
on the same actors, the ``moving`` and ``both_matched`` subsets, the oracle-RoI table (the second
stage on the ground-truth boxes), for every ratio over vanilla a paired bootstrap 95% interval
over test scenes with the seeds pooled (``--resamples``; also on the ``static`` actors), and
where each model's off-road events at 3 s are (static or moving actors, how many scenes).

Runs are kept under ``--work`` and reused when complete, so an interrupted comparison continues.
Writes ``OUT/results.md`` and ``OUT/results.json``.

GPU users, the paper's setup (150 m x 100 m at 0.16 m, T_h = 10)::

    scenegym generate --scenario mixed --scenes 200 --seed 0 --preset paper --out data/paper
    scenegym generate --scenario mixed --scenes 60 --seed 1000 --preset paper --out data/paper_test
    agents compare --preset paper --device cuda --bf16 --pretrain-steps 20000 --steps 5000 \
        --batch-size 8 --data data/paper --test-data data/paper_test --out docs/paper
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Subset

from agents.config import (
    DEFAULT_LAMBDA,
    DEVICES,
    LOSS_KINDS,
    TRUNCATIONS,
    LossConfig,
    ModelConfig,
    TrainConfig,
)
from agents.evaluate import (
    METRIC_KEYS,
    evaluate_model,
    gt_manoeuvres,
    load_model,
    write_json_atomic,
    write_prediction_replay,
)
from agents.figures import write_figures
from agents.frozen import FirstStageCache, FirstStageStore
from agents.pooling import (
    Records,
    event_counts,
    load_records,
    mean_std,
    pooled_baselines,
    pooled_ratio,
    pooled_value,
    seed_table,
)
from agents.report import markdown, targets
from agents.train import (
    CachedDataset,
    build_model,
    init_weights,
    load_checkpoint,
    open_dataset,
    train,
)
from scenegym import cli_support
from scenegym.dataset import read_manifest
from scenegym.dataset.manifest import scene_seed
from scenegym.evaluation import MANOEUVRES, METRICS
from scenegym.scene import CLASS_GROUPS

__all__ = ["CompareConfig", "compare", "main", "summarize"]

TABLE1 = LOSS_KINDS
TABLE2 = TRUNCATIONS
LAMBDA_GRID: dict[str, tuple[float, ...]] = {
    "offroad": (2.0, 5.0, 10.0),
    # 10: the first 60-scene run chose 3, the top of (0.5, 1.17, 3), within 0.3% of vanilla's l2
    "ellipse": (0.5, 1.17, 3.0, 10.0),
    "point_dtr": (0.3, 1.0, 3.0),
}
#: While the grid's largest lambda stays within the l2 tolerance, the constraint that decides the
#: selection has not been reached: the grid is extended upward by this factor
#: (``CompareConfig.lambda_extensions`` times at most) until its largest value leaves the
#: tolerance (or misses the recall). Whether to look further is decided by validation l2, which
#: ranks lambdas with intervals of about 0.5%, not by validation BoxORFP, whose intervals on 10
#: scenes are about 20% (docs/trials/2026-12-18_rerun_other_cpu).
LAMBDA_EXTEND_FACTOR = 3.0
#: The paper's operating point: each model's true positives at the score reaching this recall.
TARGET_RECALL = 0.8
#: lambda is not selected when vanilla's validation recall peaks below this (see
#: :func:`validation_recall`).
MIN_SELECTION_RECALL = 0.6
#: The ratios of ``results.json["ratios"]`` (ellipse over vanilla) and of every model's row.
RATIO_KEYS = METRICS
#: The metrics of ``results.json["by_manoeuvre"]`` (per ground-truth manoeuvre).
MANOEUVRE_KEYS = ("ctr_orfp_3s", "box_orfp_3s", "l2_3s")
QUICK_MODEL = ModelConfig(widths=(8, 12, 16), fpn_channels=12, traj_hidden=32, roi_samples=(4, 4))
#: Default budget on 2 CPU cores (the whole comparison in about 100 min). 3000 pretraining
#: steps, not 1500: seed 0 on the committed data, validation AP 74.0 -> 78.2%, peak recall
#: 79.0 -> 82.8% (the paper's 0.8 operating point reached), docs/trials/2026-12-18_pretrain_steps.
PRETRAIN_STEPS = 3000
FINETUNE_STEPS = 600
#: Batch of the models' second-stage runs on a frozen first stage (a step is cheap there).
HEAD_BATCH_SIZE = 8
#: The network of the comparison: the default MultiXNet with the history RoI (the second stage
#: reads the actor's own sweeps at grid resolution: l2@3s 0.99 -> 0.91 m in a 2000-step trial).
COMPARE_MODEL = ModelConfig(history_roi=True)


@dataclasses.dataclass(frozen=True)
class CompareConfig:
    """Reproduce the paper's Table 1 and Table 2 (``agents compare``)."""

    data: str = "data/mixed"
    """Training dataset directory (its last --val-scenes scenes are the validation split); the
    experiment's is the ``mixed`` scenario (scripts/results.sh generates it)."""
    test_data: str | None = None
    """Held-out dataset directory for the tables (scene seeds disjoint from --data); None = the
    validation split of --data (said so in the results)."""
    val_data: str | None = None
    """Validation dataset directory (lambda selection; scene seeds disjoint from --data and
    --test-data): every scene of it validates and --data trains on all its scenes; None = the last
    --val-scenes scenes of --data. A larger validation set than --data can spare ranks the
    lambdas with less noise (docs/trials/2026-12-18_rerun_other_cpu)."""
    out: str = "docs"
    """Directory of results.md and results.json."""
    work: str = "runs/compare"
    """Directory of the individual runs (reused when complete)."""
    seeds: int = 3
    """Seeds per model (each seed has its own pretraining)."""
    quick: bool = False
    """Tiny everything (a few steps, a tiny network, one-value lambda grids): the harness test."""
    pretrain_steps: int | None = None
    """Steps of the shared vanilla pretraining per seed; None = 3000 (quick: 2); 0 = none."""
    steps: int | None = None
    """Training steps of every model from the pretraining; None = 600 (quick: 2)."""
    batch_size: int | None = None
    """Batch size of the pretraining (and of the models when the first stage is not frozen);
    None = TrainConfig's default (quick: 2)."""
    head_batch_size: int | None = None
    """Batch size of the models' second-stage runs on a frozen first stage; None = 8 (quick: 2)."""
    lambda_grid: bool = True
    """Choose lambda on the validation split from a small grid; False uses the defaults."""
    l2_tolerance: float = 0.03
    """lambda selection: allowed relative l2 Avg increase over vanilla on the validation split."""
    lambda_extensions: int = 5
    """lambda selection: while the grid's largest lambda is within the l2 tolerance, try up to
    this many larger ones (each 3x the last), so that the tolerance brackets the selection; 0
    keeps the grid as it is."""
    stride: int = 2
    """Every this many frames of a training scene is a sample."""
    val_scenes: int = 10
    """Scenes of --data held out as the validation split (at most half of them; not with
    --val-data)."""
    test_stride: int = 10
    """Every this many frames of a test (and validation) scene is evaluated."""
    eval_samples: int = 0
    """Evaluate on at most this many samples per split; 0 = all (quick: 4)."""
    resamples: int = 1000
    """Bootstrap resamples of the test scenes for the ratio intervals."""
    history_skip_bins: int = 1
    """The comparison's network reads each past sweep's occupancy above this many height bins in
    its history window (``ModelConfig.history_skip_bins``; 1, the default, leaves the ground's
    returns out: l2@3s -9% against 0 on two seeds, docs/trials; 0 reads every height). Runs with
    another value than 0 are kept apart under --work (``_g<n>`` in their names)."""
    freeze_first_stage: bool = True
    """Every model trains its second stage alone on its seed's pretrained backbone and detector
    (frozen; their outputs computed once per seed and shared): the models of a seed see the
    same features and detections, and a step costs the RoI head alone. False fine-tunes the
    whole network per model."""
    oracle: bool = True
    """Also run every model's second stage on the ground-truth boxes (the oracle-RoI table)."""
    device: str = "cpu"
    """'cpu' or 'cuda'."""
    bf16: bool = False
    """bf16 autocast for training (CUDA, or a CPU with AMX)."""
    preset: str = "cpu"
    """BEV preset of the model; must match the dataset's ('paper' for GPU users)."""
    rrd: str | None = None
    """Write a Rerun replay of the test samples with the seed-0 model of each Table 1 loss as a
    layer (world/predictions/<loss>) over the same scenes."""
    rrd_frames: int = 100
    """Samples logged to --rrd (the first ones of the test set)."""
    figures: bool = True
    """Also draw the pictures under --out (``agents.figures``: ratios.png, orfp_by_horizon.png,
    truncation.png, cases.png with the seed-0 vanilla and ellipse models)."""

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ValueError(f"CompareConfig.seeds must be >= 1, got {self.seeds}")
        if self.device not in DEVICES:
            raise ValueError(
                f"CompareConfig.device must be one of {list(DEVICES)}, got {self.device!r}"
            )
        if self.head_batch_size is not None and self.head_batch_size < 1:
            raise ValueError(
                f"CompareConfig.head_batch_size must be >= 1, got {self.head_batch_size}"
            )
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"CompareConfig.steps must be >= 1, got {self.steps}")
        if self.pretrain_steps is not None and self.pretrain_steps < 0:
            raise ValueError(
                f"CompareConfig.pretrain_steps must be >= 0, got {self.pretrain_steps}"
            )
        if self.rrd is not None and not self.rrd.endswith(".rrd"):
            raise ValueError(f"--rrd must end in .rrd, got {self.rrd!r}")
        if (
            self.l2_tolerance < 0
            or self.eval_samples < 0
            or self.rrd_frames < 0
            or self.lambda_extensions < 0
        ):
            raise ValueError(
                "CompareConfig.l2_tolerance, eval_samples, rrd_frames, lambda_extensions must be "
                f">= 0, got {self.l2_tolerance}, {self.eval_samples}, {self.rrd_frames}, "
                f"{self.lambda_extensions}"
            )
        if self.history_skip_bins < 0:
            raise ValueError(
                f"CompareConfig.history_skip_bins must be >= 0, got {self.history_skip_bins}"
            )
        for name in ("stride", "test_stride", "val_scenes", "resamples"):
            if getattr(self, name) < 1:
                raise ValueError(f"CompareConfig.{name} must be >= 1, got {getattr(self, name)}")


#: Metrics of the per-class table (``results["per_class"][model][class]``): each class's
#: detections on its actors at its own 0.8-recall operating point.
PER_CLASS_KEYS = ("ap", "max_recall", "num_gt", "l2_avg", "l2_3s", "constant_velocity_l2_3s")


def summarize(results: list[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Per-seed evaluation dicts -> ``{metric: {"mean", "std"}}`` over the metrics of the tables.

    Seeds that did not reach 0.8 recall have no prediction metrics and are left out of those
    means (their AP still counts); ``std`` is the sample standard deviation (0 for one seed).
    """
    return {key: mean_std([r.get(key) for r in results]) for key in METRIC_KEYS}


def _scene_seeds(path: str) -> set[int]:
    config = read_manifest(path).get("config", {})
    return {scene_seed(int(config["seed"]), i) for i in range(int(config["scenes"]))}


def check_disjoint(
    train_data: str, test_data: str, test_flag: str = "--test-data", train_flag: str = "--data"
) -> None:
    """Raise ``ValueError`` when a scene of ``test_data`` was generated with a seed of a scene of
    ``train_data`` (the message names both flags)."""
    shared = _scene_seeds(train_data) & _scene_seeds(test_data)
    if shared:
        raise ValueError(
            f"{test_flag} {test_data!r} shares {len(shared)} scene seeds with {train_flag} "
            f"{train_data!r}; generate one of them with another --seed"
        )


class _Runner:
    """Pretrains, trains and evaluates runs, sharing one in-memory copy of each dataset split."""

    def __init__(self, cfg: CompareConfig) -> None:
        self.cfg = cfg
        self.work = Path(cfg.work)
        self.work.mkdir(parents=True, exist_ok=True)
        n_scenes = int(read_manifest(cfg.data)["config"]["scenes"])
        # Scenes of --data held out for validation (0 with --val-data: it trains on them all).
        self.n_val = 0 if cfg.val_data else min(cfg.val_scenes, max(1, n_scenes // 2))
        frac = self.n_val / n_scenes if n_scenes > 1 else 0.0
        self.val_fraction = frac
        if cfg.val_data:
            check_disjoint(cfg.data, cfg.val_data, "--val-data")
            if cfg.test_data:
                check_disjoint(cfg.val_data, cfg.test_data, "--test-data", "--val-data")
            val = open_dataset(cfg.val_data, "all", cfg.test_stride)
        else:
            val = open_dataset(cfg.data, "val", cfg.test_stride, val_fraction=frac)
        self.train_set = CachedDataset(
            open_dataset(cfg.data, "train", cfg.stride, val_fraction=frac)
        ).fill()
        self.val_set = self._limit(CachedDataset(val))
        self.val_scenes = len(val.scenes)
        if cfg.test_data:
            check_disjoint(cfg.data, cfg.test_data)
            test = open_dataset(cfg.test_data, "all", cfg.test_stride)
            self.test_set = self._limit(CachedDataset(test))
        else:
            self.test_set = self.val_set
        base = TrainConfig()
        self.steps = cfg.steps or (2 if cfg.quick else FINETUNE_STEPS)
        pre = cfg.pretrain_steps
        self.pretrain_steps = (2 if cfg.quick else PRETRAIN_STEPS) if pre is None else pre
        self.batch_size = cfg.batch_size or (2 if cfg.quick else base.batch_size)
        self.head_batch_size = cfg.head_batch_size or (2 if cfg.quick else HEAD_BATCH_SIZE)
        self.model = dataclasses.replace(
            QUICK_MODEL if cfg.quick else COMPARE_MODEL,
            history_skip_bins=cfg.history_skip_bins,
            preset=cfg.preset,
            lidar_channels=0,
            map_channels=0,
        )
        self.trained = 0
        self._cache: FirstStageCache | None = None
        self._cache_key: str | None = None
        self._store: FirstStageStore | None = None
        self._store_key: tuple[str, str] | None = None
        self._split_data = {split: self.split_data(split) for split in ("val", "test")}
        self.train_seconds: dict[str, float] = {}  # per run, as measured when it was trained
        self.eval_seconds: dict[str, float] = {}

    def _limit(self, ds: Any) -> Any:
        n = self.cfg.eval_samples or (4 if self.cfg.quick else 0)
        if n and len(ds) > n:
            # Spread over the split rather than the first frames of one scene.
            idx = np.linspace(0, len(ds) - 1, n).round().astype(int).tolist()
            return Subset(ds, idx)
        return ds

    def _base_config(self, name: str, loss: LossConfig, seed: int, steps: int, init: str | None):
        frozen = self.cfg.freeze_first_stage and init is not None
        return TrainConfig(
            data=self.cfg.data,
            out=str(self.work / name),
            loss_config=loss,
            seed=seed,
            init=init,
            device=self.cfg.device,  # type: ignore[arg-type]
            steps=steps,
            batch_size=self.head_batch_size if frozen else self.batch_size,
            stride=self.cfg.stride,
            warmup=min(TrainConfig().warmup, max(0, steps // 10)),
            bf16=self.cfg.bf16,
            ckpt_every=max(steps // 2, 1),
            model=self.model,
            freeze_first_stage=frozen,
        )

    def _tag(self) -> str:
        skip = self.cfg.history_skip_bins
        return (
            f"b{self.batch_size}_r{self.cfg.stride}_v{self.n_val}"
            + (f"_g{skip}" if skip else "")
            + ("_x" if self.model.history_correlation else "")
            + ("_quick" if self.cfg.quick else "")
        )

    def first_stage_store(self, tcfg: TrainConfig, split: str) -> FirstStageStore | None:
        """The shared first-stage outputs of a split for the frozen first stage of ``tcfg``
        (its evaluations of every model of a seed compute it once); the latest is kept."""
        if not tcfg.freeze_first_stage or tcfg.init is None:
            return None
        key = (tcfg.init, split)
        if self._store_key != key:
            self._store = None
            self._store = FirstStageStore()
            self._store_key = key
        return self._store

    def first_stage_cache(self, tcfg: TrainConfig) -> FirstStageCache | None:
        """The first-stage outputs of the training set for ``tcfg.init``'s weights, computed
        once per pretraining and shared by its runs (the latest one is kept)."""
        if not tcfg.freeze_first_stage or tcfg.init is None:
            return None
        if self._cache_key != tcfg.init:
            self._cache = None  # free the previous seed's first
            device = torch.device(self.cfg.device)
            model = build_model(tcfg.model, tcfg.loss_config, device, tcfg.channels_last)
            init_weights(model, tcfg.init, tcfg.model, device, first_stage=True)
            self._cache = FirstStageCache(model, self.train_set, device, progress=False)
            self._cache_key = tcfg.init
        return self._cache

    def pretrain_config(self, seed: int) -> TrainConfig | None:
        if self.pretrain_steps == 0:
            return None
        name = f"pretrain_s{seed}_n{self.pretrain_steps}_{self._tag()}"
        return self._base_config(
            name, LossConfig(kind="vanilla"), seed, self.pretrain_steps, init=None
        )

    def train_config(self, kind: str, truncation: str, lam: float | None, seed: int) -> TrainConfig:
        lam_s = "default" if lam is None else f"{lam:g}"
        pre = self.pretrain_config(seed)
        init = None if pre is None else str(Path(pre.out) / "checkpoint.pt")
        name = (
            f"{kind}_t{truncation}_l{lam_s}_s{seed}_n{self.steps}_p{self.pretrain_steps}_"
            f"{self._tag()}"
            + (f"_frozen_h{self.head_batch_size}" if self.cfg.freeze_first_stage and init else "")
        )
        loss = LossConfig(kind=kind, truncation=truncation, lam=lam)  # type: ignore[arg-type]
        return self._base_config(name, loss, seed, self.steps, init)

    def _train(self, tcfg: TrainConfig) -> None:
        out = Path(tcfg.out)
        ckpt = out / "checkpoint.pt"
        summary_path = out / "train_summary.json"
        done = ckpt.exists() and int(load_checkpoint(ckpt)["step"]) >= tcfg.steps
        if not done:
            if tcfg.init:
                self.pretrain(tcfg.seed)
            summary = train(
                dataclasses.replace(tcfg, resume=True),
                dataset=self.train_set,
                progress=False,
                first_stage_cache=self.first_stage_cache(tcfg),
            )
            self.trained += 1
            write_json_atomic(summary_path, summary)
            print(
                f"  trained {out.name}: {summary['seconds']:.1f} s, last total "
                f"{summary['last'].get('total', float('nan')):.3f}",
                flush=True,
            )
        self._note_train_seconds(out)

    def _note_train_seconds(self, out: Path | None) -> None:
        """Record a run's training time as measured when it was trained (its summary)."""
        summary_path = None if out is None else out / "train_summary.json"
        if summary_path is not None and summary_path.exists():
            self.train_seconds[out.name] = json.loads(summary_path.read_text())["seconds"]  # type: ignore[union-attr]

    def pretrain(self, seed: int) -> None:
        pre = self.pretrain_config(seed)
        if pre is not None:
            self._train(pre)

    def run(
        self,
        kind: str,
        truncation: str,
        lam: float | None,
        seed: int,
        split: str,
        target_recall: float = TARGET_RECALL,
    ) -> dict[str, Any]:
        """Train (or reuse) one model and evaluate it on ``split`` ('val' or 'test') at
        ``target_recall``; the test evaluation also writes its per-actor records
        (``records_test.npz``; another recall than the paper's 0.8 is kept apart,
        ``eval_val_r75.json`` for 0.75)."""
        tcfg = self.train_config(kind, truncation, lam, seed)
        out = Path(tcfg.out)
        if split == "test" and self.test_set is self.val_set:
            split = "val"  # the same samples: one evaluation serves both
        at = "" if target_recall == TARGET_RECALL else f"_r{round(100 * target_recall)}"
        result_path = out / f"eval_{split}{at}.json"
        records_path = out / f"records_{split}{at}.npz"
        data = self._split_data[split]
        if result_path.exists() and records_path.exists():
            result = json.loads(result_path.read_text())
        else:
            result = None
        if result is not None and result.get("data", data) == data:
            self.eval_seconds[f"{out.name}/{split}{at}"] = result.get("seconds", 0.0)
            pre = self.pretrain_config(seed)
            for run_dir in (out, None if pre is None else Path(pre.out)):
                self._note_train_seconds(run_dir)
            return result
        self._train(tcfg)
        model, _ = load_model(str(out / "checkpoint.pt"), torch.device(self.cfg.device))
        dataset = self.val_set if split == "val" else self.test_set
        result = evaluate_model(
            model,
            dataset,
            device=self.cfg.device,
            progress=False,
            oracle=self.cfg.oracle and split != "val",
            records=records_path,
            first_stage=self.first_stage_store(tcfg, split),
            target_recall=target_recall,
        )
        result.update(kind=kind, truncation=truncation, lam=lam, seed=seed, split=split, data=data)
        write_json_atomic(result_path, result)
        self.eval_seconds[f"{out.name}/{split}{at}"] = result["seconds"]
        return result

    def split_data(self, split: str) -> dict[str, Any]:
        """What identifies the dataset a split is evaluated on (its manifest's generation
        config, the split and the stride): a stored evaluation of another dataset under the same
        run name (another --val-data or --test-data) is not reused."""
        if split == "test" and self.cfg.test_data:
            path, part = self.cfg.test_data, "all"
        elif self.cfg.val_data:
            path, part = self.cfg.val_data, "all"
        else:
            path, part = self.cfg.data, f"last {self.n_val} scenes"
        config = dict(read_manifest(path).get("config", {}))
        samples = len(self.test_set if split == "test" else self.val_set)
        return {
            "config": config,
            "scenes": part,
            "stride": self.cfg.test_stride,
            "samples": samples,
        }

    def records(self, kind: str, truncation: str, lam: float | None, seed: int) -> Records:
        out = Path(self.train_config(kind, truncation, lam, seed).out)
        split = "val" if self.test_set is self.val_set else "test"
        return load_records(out / f"records_{split}.npz")


@dataclasses.dataclass
class Selection:
    """The lambda of one loss: its value, how it was chosen and the validation trials."""

    lam: float
    how: str
    trials: list[dict[str, Any]]


def validation_recall(max_recall: float | None) -> float | None:
    """The recall lambda is selected at when vanilla's peak on the validation split is below
    the paper's 0.8: that peak rounded down to a multiple of 0.05, if at least
    ``MIN_SELECTION_RECALL``; None (no selection) below that or without a peak. The models of
    a comparison share their seed's frozen first stage, so every model of the grid has the
    same detections and reaches the same recall."""
    if max_recall is None or not math.isfinite(max_recall):
        return None
    r = math.floor(round(max_recall * 20, 9)) / 20
    return r if r >= MIN_SELECTION_RECALL else None


def select_lambda(
    runner: _Runner,
    kind: str,
    truncation: str,
    vanilla_l2: float | None,
    recall: float = TARGET_RECALL,
) -> Selection:
    """Choose lambda for ``kind`` on the validation split (see the module docstring), at
    ``recall`` (the paper's 0.8 unless vanilla falls short of it there: :func:`validation_recall`)."""
    grid = LAMBDA_GRID[kind]
    if runner.cfg.quick:
        grid = (DEFAULT_LAMBDA[kind],)
    if not runner.cfg.lambda_grid:
        return Selection(DEFAULT_LAMBDA[kind], "default (no grid: --no-lambda-grid)", [])
    trials = [runner.run(kind, truncation, lam, 0, "val", recall) for lam in grid]
    reached = [r for r in trials if r.get("l2_avg") is not None]
    if vanilla_l2 is None or not reached:
        why = "vanilla did not reach" if vanilla_l2 is None else "no model of the grid reached"
        return Selection(
            DEFAULT_LAMBDA[kind],
            f"default (not selected: {why} {recall:.0%} recall on validation)",
            trials,
        )
    allowed = vanilla_l2 * (1 + runner.cfg.l2_tolerance)

    def score(r: dict[str, Any]) -> tuple[float, float]:
        box = r.get("box_orfp_avg")
        return (math.inf if box is None else box, r["l2_avg"])

    extended: list[float] = []
    cap = 0 if runner.cfg.quick else runner.cfg.lambda_extensions
    while True:
        ok = [r for r in reached if r["l2_avg"] <= allowed]
        largest = max(trials, key=lambda r: float(r["lam"]))
        top = float(largest["lam"])
        inside = largest.get("l2_avg") is not None and largest["l2_avg"] <= allowed
        if not inside or len(extended) >= cap:
            break
        lam = float(f"{top * LAMBDA_EXTEND_FACTOR:.3g}")
        extended.append(lam)
        trial = runner.run(kind, truncation, lam, 0, "val", recall)
        trials.append(trial)
        if trial.get("l2_avg") is not None:
            reached.append(trial)
    if ok:
        best = min(ok, key=score)
        how = (
            f"selected: lowest val BoxORFP Avg within {runner.cfg.l2_tolerance:.0%} of vanilla's l2"
        )
    else:
        best = min(reached, key=lambda r: r["l2_avg"])
        how = "selected: lowest val l2 Avg (none within the l2 tolerance)"
    if recall != TARGET_RECALL:
        how += (
            f" at {recall:.0%} recall (vanilla's peak on validation is below {TARGET_RECALL:.0%})"
        )
    if extended:
        how += f" (the grid extended to {', '.join(f'{v:g}' for v in extended)}" + (
            "; the largest still within the l2 tolerance, at the --lambda-extensions cap)"
            if inside
            else ", until the largest left the l2 tolerance)"
        )
    return Selection(float(best["lam"]), how, trials)


def _model_runs(
    cfg: CompareConfig, chosen: dict[str, Selection]
) -> dict[str, tuple[str, str, float | None]]:
    """Model name -> (kind, truncation, lambda) of every row of both tables."""
    runs: dict[str, tuple[str, str, float | None]] = {}
    for kind in TABLE1:
        runs[kind] = (kind, "1", None if kind == "vanilla" else chosen[kind].lam)
    for trunc in TABLE2:
        runs[f"ellipse_t{trunc}"] = ("ellipse", trunc, chosen["ellipse"].lam)
    return runs


def _base(dataset: Any) -> Any:
    """The ``SceneDataset`` under ``Subset`` / ``CachedDataset`` wrappers."""
    while not hasattr(dataset, "scenes"):
        dataset = getattr(dataset, "dataset", None) or dataset.base
    return dataset


def _table_key(name: str) -> tuple[str, str]:
    return ("table2", name.split("_t", 1)[1]) if name.startswith("ellipse_t") else ("table1", name)


def compare(cfg: CompareConfig, command: str) -> dict[str, Any]:
    """Run the whole comparison; writes ``results.md`` and ``results.json`` under ``cfg.out``.

    Returns:
        The ``results.json`` object.

    Raises:
        FileNotFoundError, ValueError: a bad dataset, a test set sharing scene seeds with the
            training data, or ``--out`` / ``--work`` that cannot be written, checked before
            anything is trained (``cli_support.OutputPathError``).
    """
    t0 = time.perf_counter()
    out = cli_support.check_output_path(cfg.out, directory=True, label="--out")
    for name in ("results.json", "results.md"):
        cli_support.check_output_path(out / name, label="--out")
    cli_support.check_output_path(cfg.work, directory=True, label="--work")
    if cfg.rrd:
        cli_support.check_output_path(cfg.rrd, label="--rrd")
    runner = _Runner(cfg)
    seeds = list(range(cfg.seeds))
    print(
        f"compare: {len(runner.train_set)} training samples, {len(runner.val_set)} validation, "
        f"{len(runner.test_set)} test; pretraining {runner.pretrain_steps} steps, then "
        f"{runner.steps} steps x batch "
        f"{runner.head_batch_size if cfg.freeze_first_stage else runner.batch_size} per model"
        + (" (second stage on the frozen first stage)" if cfg.freeze_first_stage else ""),
        flush=True,
    )

    vanilla_val = runner.run("vanilla", "1", None, 0, "val")
    val_recall = TARGET_RECALL
    if not vanilla_val.get("reached_recall") and cfg.lambda_grid and not cfg.quick:
        fallback = validation_recall(vanilla_val.get("max_recall"))
        if fallback is not None:
            val_recall = fallback
            vanilla_val = runner.run("vanilla", "1", None, 0, "val", val_recall)
            print(
                f"  vanilla peaks at {vanilla_val['max_recall']:.1%} recall on validation: "
                f"lambda is selected at {val_recall:.0%}",
                flush=True,
            )
    chosen: dict[str, Selection] = {}
    for kind in LAMBDA_GRID:
        chosen[kind] = select_lambda(runner, kind, "1", vanilla_val.get("l2_avg"), val_recall)
        print(f"  lambda[{kind}] = {chosen[kind].lam:g} ({chosen[kind].how})", flush=True)

    models = _model_runs(cfg, chosen)
    per_seed: dict[str, list[dict[str, Any]]] = {}
    records: dict[str, list[Records]] = {}
    runs: dict[str, dict[int, dict[str, Any]]] = {name: {} for name in models}
    for s in seeds:  # seed by seed: a seed's models share its first stage
        for name, (kind, trunc, lam) in models.items():
            runs[name][s] = runner.run(kind, trunc, lam, s, "test")
    for name, (kind, trunc, lam) in models.items():
        per_seed[name] = [runs[name][s] for s in seeds]
        records[name] = [runner.records(kind, trunc, lam, s) for s in seeds]
    _with_manoeuvres(runner, records)

    results = _results(cfg, runner, command, models, per_seed, records)
    results["lambda"] = {
        kind: {"value": sel.lam, "how": sel.how, "recall": val_recall}
        for kind, sel in chosen.items()
    }
    results["targets"] = targets(results)

    if cfg.rrd:
        replay_models = {}
        for kind in TABLE1:
            k, trunc, lam = models[kind]
            ckpt = Path(runner.train_config(k, trunc, lam, 0).out) / "checkpoint.pt"
            replay_models[kind] = load_model(str(ckpt), torch.device(cfg.device))[0]
        n = write_prediction_replay(
            replay_models, runner.test_set, cfg.rrd, frames=cfg.rrd_frames, device=cfg.device
        )
        print(f"  wrote {cfg.rrd} ({n} samples, {len(replay_models)} models)", flush=True)

    if cfg.figures:
        pair = {}
        for kind in ("vanilla", "ellipse"):
            k, trunc, lam = models[kind]
            ckpt = Path(runner.train_config(k, trunc, lam, 0).out) / "checkpoint.pt"
            pair[kind] = load_model(str(ckpt), torch.device(cfg.device))[0].cpu().eval()
        written = write_figures(results, out, models=pair, dataset=runner.test_set)
        results["figures"] = [p.name for p in written]
        print(f"  wrote {', '.join(results['figures'])} under {out}", flush=True)

    wall = time.perf_counter() - t0
    results["wall_time_s"] = wall
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "results.json", results)
    md = markdown(cfg, runner, results, chosen, per_seed, vanilla_val, wall)
    tmp = out / f".results.md.tmp{os.getpid()}"
    tmp.write_text(md)
    os.replace(tmp, out / "results.md")
    return results


def _with_manoeuvres(runner: _Runner, records: dict[str, list[Records]]) -> None:
    """Give records written before they held ``gt_manoeuvre`` the test set's (the same
    ground-truth rows for every model: ``agents.evaluate.gt_manoeuvres``)."""
    missing = [r for runs in records.values() for r in runs if "gt_manoeuvre" not in r]
    if not missing:
        return
    preset = _base(runner.test_set).preset
    rows = gt_manoeuvres(runner.test_set, preset.grid, preset.t_future)
    for rec in missing:
        if rec["gt_scene"].shape != rows.shape:
            raise ValueError(
                f"records hold {rec['gt_scene'].shape[0]} ground-truth rows, the test set "
                f"{rows.shape[0]}: they were not written on this test set"
            )
        rec["gt_manoeuvre"] = rows


def _by_manoeuvre(
    cfg: CompareConfig,
    names: list[str],
    ok: Callable[[str], list[Records]],
    pair: Callable[[str], tuple[list[Records], list[Records]]],
    vanilla: list[Records],
) -> dict[str, Any]:
    """Table 1's models per ground-truth manoeuvre (``scenegym.evaluation.MANOEUVRES``): the
    ground-truth actors, each model's true positives and metrics there (seeds pooled), and each
    model's ratios over vanilla with their paired bootstrap intervals."""
    cats = vanilla[0]["gt_manoeuvre"] if vanilla else np.zeros(0, np.int64)
    out: dict[str, Any] = {}
    for c, man in enumerate(MANOEUVRES):
        subset = f"manoeuvre:{man}"
        models = {}
        for name in names:
            runs = ok(name)
            cell = {key: pooled_value(runs, key, subset=subset) for key in MANOEUVRE_KEYS}
            models[name] = {"tp": cell[MANOEUVRE_KEYS[0]]["tp"]}
            models[name].update({key: cell[key]["value"] for key in MANOEUVRE_KEYS})
        ratios = {}
        for name in names:
            if name == "vanilla":
                continue
            m, v = pair(name)
            ratios[name] = {
                key: (
                    pooled_ratio(m, v, key, subset=subset, resamples=cfg.resamples)
                    if m
                    else {"mean": None, "ci95": [None, None], "resamples": 0, "dropped": 0}
                )
                for key in MANOEUVRE_KEYS
            }
        out[man] = {"gt_actors": int((cats == c).sum()), "models": models, "ratios": ratios}
    return out


def _results(
    cfg: CompareConfig,
    runner: _Runner,
    command: str,
    models: dict[str, tuple[str, str, float | None]],
    per_seed: dict[str, list[dict[str, Any]]],
    records: dict[str, list[Records]],
) -> dict[str, Any]:
    """The ``results.json`` object (the learner issue's schema) from the per-seed evaluations
    and records of every model."""
    table1: dict[str, Any] = {}
    table2: dict[str, Any] = {}
    for name, runs in per_seed.items():
        table, key = _table_key(name)
        row = summarize(runs)
        (table1 if table == "table1" else table2)[key] = row
    vanilla = records["vanilla"]
    reached = {
        name: [bool(r.get("reached_recall")) for r in runs] for name, runs in per_seed.items()
    }

    def ok(name: str) -> list[Records]:
        return [rec for rec, hit in zip(records[name], reached[name]) if hit]

    def pair(name: str) -> tuple[list[Records], list[Records]]:
        both = [
            (m, v)
            for m, v, hm, hv in zip(records[name], vanilla, reached[name], reached["vanilla"])
            if hm and hv
        ]
        return [m for m, _ in both], [v for _, v in both]

    ratios_by_model: dict[str, dict[str, Any]] = {}
    for name in models:
        if name in ("vanilla", "ellipse_t1"):
            continue
        m, v = pair(name)
        ratios_by_model[name] = {
            subset: {
                key: (
                    pooled_ratio(m, v, key, subset=subset, resamples=cfg.resamples)
                    if m
                    else {"mean": None, "ci95": [None, None], "resamples": 0, "dropped": 0}
                )
                for key in RATIO_KEYS
            }
            for subset in ("all", "moving", "static", "both_matched")
        }
    table1_names = [n for n in models if _table_key(n)[0] == "table1" and n != "ellipse_t1"]
    by_manoeuvre = _by_manoeuvre(cfg, table1_names, ok, pair, records["vanilla"])
    subsets: dict[str, dict[str, Any]] = {"moving": {}, "both_matched": {}}
    for name in models:
        if name == "ellipse_t1":
            continue
        subsets["moving"][name] = seed_table(
            [r if h else None for r, h in zip(records[name], reached[name])], subset="moving"
        )
        partner = records["ellipse"] if name == "vanilla" else vanilla
        partner_hit = reached["ellipse"] if name == "vanilla" else reached["vanilla"]
        subsets["both_matched"][name] = seed_table(
            [
                r if h and hp else None
                for r, h, hp in zip(records[name], reached[name], partner_hit)
            ],
            subset="both_matched",
            others=partner,
        )
    oracle = {
        name: seed_table(records[name], group="oracle")
        for name in models
        if name != "ellipse_t1" and cfg.oracle
    }
    per_class = {
        name: {
            group: {
                key: mean_std([(r.get("per_class") or {}).get(group, {}).get(key) for r in runs])
                for key in PER_CLASS_KEYS
            }
            for group in CLASS_GROUPS
        }
        for name, runs in per_seed.items()
        if _table_key(name)[0] == "table1"
    }
    horizon_curves = {
        name: _by_horizon([r for r, hit in zip(runs, reached[name]) if hit])
        for name, runs in per_seed.items()
    }
    test_path = cfg.test_data or cfg.data
    manifest = read_manifest(test_path).get("config", {})
    return {
        "seeds": cfg.seeds,
        "command": command,
        "test": {
            "data": test_path,
            "split": "all" if cfg.test_data else "val",
            "scenes": len(_base(runner.test_set).scenes),
            "samples": len(runner.test_set),
            "stride": cfg.test_stride,
            "seed": manifest.get("seed"),
            "scenario": manifest.get("scenario"),
            "disjoint_from_train": bool(cfg.test_data),
        },
        "validation": {
            "data": cfg.val_data or cfg.data,
            "scenes": runner.val_scenes,
            "samples": len(runner.val_set),
        },
        "training": {
            "data": cfg.data,
            "samples": len(runner.train_set),
            "pretrain_steps": runner.pretrain_steps,
            "steps": runner.steps,
            "batch_size": runner.batch_size,
            "head_batch_size": runner.head_batch_size,
            "freeze_first_stage": cfg.freeze_first_stage,
        },
        "table1": table1,
        "table2": table2,
        "ratios": ratios_by_model.get("ellipse", {}).get("all", {}),
        "ratios_by_model": ratios_by_model,
        "baselines": pooled_baselines(ok("vanilla")),
        "baselines_moving": pooled_baselines(ok("vanilla"), subset="moving"),
        "baselines_all_actors": pooled_baselines(records["vanilla"][:1], subset="every_actor"),
        "recall_reached": reached,
        "subsets": subsets,
        "by_manoeuvre": by_manoeuvre,
        "oracle": oracle,
        "per_class": per_class,
        "by_horizon": horizon_curves,
        "events": {name: event_counts(ok(name)) for name in models if name != "ellipse_t1"},
    }


def _by_horizon(runs: list[dict[str, Any]]) -> dict[str, list[float | None]]:
    """Each ``by_horizon`` curve of the seeds' evaluations averaged over the seeds that reached
    the recall (per waypoint; empty lists when none did)."""
    curves = [r.get("by_horizon") or {} for r in runs]
    out: dict[str, list[float | None]] = {}
    for key in ("l2", "ctr_orfp", "box_orfp"):
        rows = [c[key] for c in curves if c.get(key)]
        out[key] = [mean_std(list(col))["mean"] for col in zip(*rows)] if rows else []
    return out


@cli_support.returns_exit_code
def main(argv: list[str] | None = None) -> int:
    """``agents compare``: 0 on success, 2 on bad input."""
    args = list(sys.argv[1:] if argv is None else argv)
    cfg = cli_support.parse(
        CompareConfig, args, prog="agents compare", description=(__doc__ or "").split("\n\n")[0]
    )
    command = "agents compare " + " ".join(shlex.quote(a) for a in args)
    try:
        compare(cfg, command)
    except (FileNotFoundError, ValueError) as e:
        print(f"agents compare: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {Path(cfg.out) / 'results.md'} and {Path(cfg.out) / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
