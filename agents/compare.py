"""``agents compare``: the paper's Table 1 and Table 2 on scenegym data.

Table 1: vanilla (MultiXNet), offroad (Niedoba et al.), ellipse (truncation 1) and point_dtr
(Wang et al.), each trained with ``--seeds`` seeds; mean and std of every metric. Table 2: the
ellipse loss with truncation 0.5, 1, 2 and none.

lambda is chosen on the validation split, as the paper did by cross-validation: for each loss
with a weight, the seed-0 model of each lambda in a small grid is evaluated on the ``val`` split
of ``--data``; the pick is the lambda with the lowest validation BoxORFP Avg among those whose
validation l2 Avg is within ``--l2-tolerance`` (3%) of the vanilla model's, or the lowest l2 Avg
if none is. Table 2 reuses the ellipse lambda for every truncation (the paper's single lambda).
The tables report the test set: ``--test-data`` (another dataset directory) when given, else the
validation split (said so in the results).

Runs are kept under ``--work`` and reused when complete, so an interrupted comparison continues.
Writes ``OUT/results.md`` and ``OUT/results.json``.

GPU users, the paper's setup (150 m x 100 m at 0.16 m, T_h = 10)::

    scenegym generate --scenario urban --scenes 200 --seed 0 --preset paper --out data/paper
    scenegym generate --scenario urban --scenes 40 --seed 1000 --preset paper --out data/paper_test
    agents compare --preset paper --device cuda --bf16 --steps 20000 --batch-size 8 \
        --data data/paper --test-data data/paper_test --out docs/paper
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import shlex
import sys
import time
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
    PERCENT,
    evaluate_model,
    load_model,
    write_json_atomic,
    write_prediction_replay,
)
from agents.train import CachedDataset, load_checkpoint, open_dataset, train
from scenegym import cli_support
from scenegym.dataset import read_manifest

__all__ = ["CompareConfig", "compare", "main", "summarize"]

TABLE1 = LOSS_KINDS
TABLE2 = TRUNCATIONS
LAMBDA_GRID: dict[str, tuple[float, ...]] = {
    "offroad": (2.0, 5.0, 10.0),
    "ellipse": (0.3, 1.0, 3.0),
    "point_dtr": (0.3, 1.0, 3.0),
}
QUICK_MODEL = ModelConfig(widths=(8, 12, 16), fpn_channels=12, traj_hidden=32, roi_samples=(4, 4))


@dataclasses.dataclass(frozen=True)
class CompareConfig:
    """Reproduce the paper's Table 1 and Table 2 (``agents compare``)."""

    data: str = "data/urban"
    """Training dataset directory ('train' split trains, 'val' split picks lambda)."""
    test_data: str | None = None
    """Held-out dataset directory for the tables; None = the 'val' split of --data."""
    out: str = "docs"
    """Directory of results.md and results.json."""
    work: str = "runs/compare"
    """Directory of the individual runs (reused when complete)."""
    seeds: int = 3
    """Seeds per model."""
    quick: bool = False
    """Tiny everything (a few steps, a tiny network, one-value lambda grids): the harness test."""
    steps: int | None = None
    """Training steps per model; None = TrainConfig's default (quick: 2)."""
    batch_size: int | None = None
    """Batch size; None = TrainConfig's default (quick: 2)."""
    lambda_grid: bool = True
    """Choose lambda on the validation split from a small grid; False uses the defaults."""
    l2_tolerance: float = 0.03
    """lambda selection: allowed relative l2 Avg increase over vanilla on the validation split."""
    stride: int = 1
    """Every this many frames of a training scene is a sample (evaluation uses every frame)."""
    eval_samples: int = 0
    """Evaluate on at most this many samples per split; 0 = all (quick: 4)."""
    device: str = "cpu"
    """'cpu' or 'cuda'."""
    bf16: bool = False
    """bf16 autocast for training."""
    preset: str = "cpu"
    """BEV preset of the model; must match the dataset's ('paper' for GPU users)."""
    rrd: str | None = None
    """Write a Rerun replay of the test samples with the seed-0 model of each Table 1 loss as a
    layer (world/predictions/<loss>) over the same scenes."""
    rrd_frames: int = 100
    """Samples logged to --rrd (the first ones of the test set)."""

    def __post_init__(self) -> None:
        if self.seeds < 1:
            raise ValueError(f"CompareConfig.seeds must be >= 1, got {self.seeds}")
        if self.device not in DEVICES:
            raise ValueError(
                f"CompareConfig.device must be one of {list(DEVICES)}, got {self.device!r}"
            )
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"CompareConfig.steps must be >= 1, got {self.steps}")
        if self.rrd is not None and not self.rrd.endswith(".rrd"):
            raise ValueError(f"--rrd must end in .rrd, got {self.rrd!r}")
        if self.l2_tolerance < 0 or self.eval_samples < 0 or self.rrd_frames < 0:
            raise ValueError("CompareConfig.l2_tolerance, eval_samples, rrd_frames must be >= 0")


def _mean_std(values: list[float | None]) -> dict[str, float | None]:
    vals = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if not vals:
        return {"mean": None, "std": None}
    arr = np.asarray(vals, dtype=np.float64)
    return {"mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0}


def summarize(results: list[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Per-seed evaluation dicts -> ``{metric: {"mean", "std"}}`` over the metrics of the tables.

    Seeds that did not reach 0.8 recall have no prediction metrics and are left out of those
    means (their AP still counts); ``std`` is the sample standard deviation (0 for one seed).
    """
    return {key: _mean_std([r.get(key) for r in results]) for key in METRIC_KEYS}


class _Runner:
    """Trains and evaluates runs, sharing one in-memory copy of each dataset split."""

    def __init__(self, cfg: CompareConfig) -> None:
        self.cfg = cfg
        self.work = Path(cfg.work)
        self.work.mkdir(parents=True, exist_ok=True)
        self.train_set = CachedDataset(open_dataset(cfg.data, "train", cfg.stride)).fill()
        self.val_set = self._limit(CachedDataset(open_dataset(cfg.data, "val")))
        if cfg.test_data:
            self.test_set = self._limit(CachedDataset(open_dataset(cfg.test_data, "all")))
        else:
            self.test_set = self.val_set
        base = TrainConfig()
        self.steps = cfg.steps or (2 if cfg.quick else base.steps)
        self.batch_size = cfg.batch_size or (2 if cfg.quick else base.batch_size)
        self.model = dataclasses.replace(
            QUICK_MODEL if cfg.quick else base.model,
            preset=cfg.preset,
            lidar_channels=0,
            map_channels=0,
        )
        self.trained = 0
        self.train_seconds: list[float] = []  # per model, as measured when it was trained
        self.seen: set[str] = set()

    def _limit(self, ds: Any) -> Any:
        n = self.cfg.eval_samples or (4 if self.cfg.quick else 0)
        if n and len(ds) > n:
            # Spread over the split rather than the first frames of one scene.
            idx = np.linspace(0, len(ds) - 1, n).round().astype(int).tolist()
            return Subset(ds, idx)
        return ds

    def train_config(self, kind: str, truncation: str, lam: float | None, seed: int) -> TrainConfig:
        lam_s = "default" if lam is None else f"{lam:g}"
        tag = "_quick" if self.cfg.quick else ""
        stride = f"_r{self.cfg.stride}" if self.cfg.stride != 1 else ""
        name = (
            f"{kind}_t{truncation}_l{lam_s}_s{seed}_n{self.steps}_b{self.batch_size}{stride}{tag}"
        )
        return TrainConfig(
            data=self.cfg.data,
            out=str(self.work / name),
            loss_config=LossConfig(kind=kind, truncation=truncation, lam=lam),  # type: ignore[arg-type]
            seed=seed,
            device=self.cfg.device,  # type: ignore[arg-type]
            steps=self.steps,
            batch_size=self.batch_size,
            stride=self.cfg.stride,
            warmup=min(TrainConfig().warmup, max(0, self.steps // 10)),
            bf16=self.cfg.bf16,
            ckpt_every=max(self.steps // 2, 1),
            model=self.model,
        )

    def run(
        self, kind: str, truncation: str, lam: float | None, seed: int, split: str
    ) -> dict[str, Any]:
        """Train (or reuse) one model and evaluate it on ``split`` ('val' or 'test')."""
        tcfg = self.train_config(kind, truncation, lam, seed)
        out = Path(tcfg.out)
        if split == "test" and self.test_set is self.val_set:
            split = "val"  # the same samples: one evaluation serves both
        result_path = out / f"eval_{split}.json"
        summary_path = out / "train_summary.json"
        if summary_path.exists() and out.name not in self.seen:
            self.seen.add(out.name)
            self.train_seconds.append(json.loads(summary_path.read_text())["seconds"])
        if result_path.exists():
            return json.loads(result_path.read_text())
        ckpt = out / "checkpoint.pt"
        done = False
        if ckpt.exists():
            done = int(load_checkpoint(ckpt)["step"]) >= tcfg.steps
        if not done:
            summary = train(
                dataclasses.replace(tcfg, resume=True), dataset=self.train_set, progress=False
            )
            self.trained += 1
            write_json_atomic(out / "train_summary.json", summary)
            print(
                f"  trained {out.name}: {summary['seconds']:.1f} s, last total "
                f"{summary['last'].get('total', float('nan')):.3f}",
                flush=True,
            )
        if summary_path.exists() and out.name not in self.seen:
            self.seen.add(out.name)
            self.train_seconds.append(json.loads(summary_path.read_text())["seconds"])
        model, _ = load_model(str(ckpt), torch.device(self.cfg.device))
        dataset = self.val_set if split == "val" else self.test_set
        result = evaluate_model(model, dataset, device=self.cfg.device, progress=False)
        result.update(kind=kind, truncation=truncation, lam=lam, seed=seed, split=split)
        write_json_atomic(result_path, result)
        return result


def _select_lambda(
    runner: _Runner, kind: str, truncation: str, vanilla_l2: float | None
) -> tuple[float | None, list[dict[str, Any]]]:
    grid = LAMBDA_GRID[kind]
    if runner.cfg.quick:
        grid = (DEFAULT_LAMBDA[kind],)
    if not runner.cfg.lambda_grid:
        return DEFAULT_LAMBDA[kind], []
    trials = [runner.run(kind, truncation, lam, 0, "val") for lam in grid]
    allowed = vanilla_l2 * (1 + runner.cfg.l2_tolerance) if vanilla_l2 is not None else math.inf

    def score(r: dict[str, Any]) -> tuple[float, float]:
        box = r.get("box_orfp_avg")
        l2 = r.get("l2_avg")
        return (math.inf if box is None else box, math.inf if l2 is None else l2)

    ok = [r for r in trials if r.get("l2_avg") is not None and r["l2_avg"] <= allowed]
    if ok:
        best = min(ok, key=score)
    else:
        reached = [r for r in trials if r.get("l2_avg") is not None]
        best = min(reached, key=lambda r: r["l2_avg"]) if reached else trials[len(trials) // 2]
    return float(best["lam"]), trials


def compare(cfg: CompareConfig, command: str) -> dict[str, Any]:
    """Run the whole comparison; writes ``results.md`` and ``results.json`` under ``cfg.out``.

    Returns:
        The ``results.json`` object.

    Raises:
        FileNotFoundError, ValueError: a bad dataset, or ``--out`` / ``--work`` that cannot be
            written, checked before anything is trained (``cli_support.OutputPathError``).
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
        f"{len(runner.test_set)} test; {runner.steps} steps x batch {runner.batch_size}",
        flush=True,
    )

    # lambda on the validation split (seed 0), relative to vanilla's validation l2.
    vanilla_val = runner.run("vanilla", "1", None, 0, "val")
    chosen: dict[str, float | None] = {"vanilla": None}
    selection: dict[str, list[dict[str, Any]]] = {}
    for kind in LAMBDA_GRID:
        chosen[kind], selection[kind] = _select_lambda(runner, kind, "1", vanilla_val.get("l2_avg"))
        print(f"  lambda[{kind}] = {chosen[kind]}", flush=True)

    per_seed: dict[str, list[dict[str, Any]]] = {}
    table1: dict[str, Any] = {}
    for kind in TABLE1:
        per_seed[kind] = [runner.run(kind, "1", chosen[kind], s, "test") for s in seeds]
        table1[kind] = summarize(per_seed[kind])
    table2: dict[str, Any] = {}
    for trunc in TABLE2:
        runs = [runner.run("ellipse", trunc, chosen["ellipse"], s, "test") for s in seeds]
        per_seed[f"ellipse_t{trunc}"] = runs
        table2[trunc] = summarize(runs)

    if cfg.rrd:
        models = {}
        for kind in TABLE1:
            ckpt = Path(runner.train_config(kind, "1", chosen[kind], 0).out) / "checkpoint.pt"
            models[kind] = load_model(str(ckpt), torch.device(cfg.device))[0]
        n = write_prediction_replay(
            models, runner.test_set, cfg.rrd, frames=cfg.rrd_frames, device=cfg.device
        )
        print(f"  wrote {cfg.rrd} ({n} samples, {len(models)} models)", flush=True)

    results = {"seeds": cfg.seeds, "command": command, "table1": table1, "table2": table2}
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "results.json", results)
    md = _markdown(cfg, runner, results, chosen, selection, per_seed, vanilla_val, wall)
    tmp = out / f".results.md.tmp{os.getpid()}"
    tmp.write_text(md)
    os.replace(tmp, out / "results.md")
    return results


def _cell(key: str, ms: dict[str, float | None], n: int | None = None, seeds: int = 0) -> str:
    if ms["mean"] is None:
        return "n/a"
    k = 100.0 if key in PERCENT else 1.0
    text = f"{k * ms['mean']:.3f} ± {k * (ms['std'] or 0.0):.3f}"
    return text + (f" (n={n})" if n is not None and n < seeds else "")


def _table(
    rows: dict[str, Any], label: str, runs: dict[str, list[dict[str, Any]]], seeds: int
) -> list[str]:
    """A markdown table; ``(n=k)`` marks a mean over fewer seeds than run (the others never
    reached 0.8 recall, so they have no prediction metrics)."""
    head = f"| {label} | " + " | ".join(METRIC_KEYS.values()) + " |"
    sep = "|" + "---|" * (len(METRIC_KEYS) + 1)
    lines = [head, sep]
    for name, metrics in rows.items():
        n = {k: sum(r.get(k) is not None for r in runs[name]) for k in METRIC_KEYS}
        cells = [_cell(k, metrics[k], n[k], seeds) for k in METRIC_KEYS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _ratio(results: dict[str, Any], key: str) -> str:
    e = results["table1"]["ellipse"][key]["mean"]
    v = results["table1"]["vanilla"][key]["mean"]
    if e is None or v is None or v == 0:
        return "n/a"
    return f"{e / v:.3f}x"


def _dataset_line(path: str) -> str:
    try:
        m = read_manifest(path)
        c = m.get("config", {})
        return f"`{path}`: " + ", ".join(f"{k}={v}" for k, v in c.items())
    except Exception as e:  # the manifest is informative only here
        return f"`{path}` (manifest unreadable: {e})"


def _markdown(cfg, runner, results, chosen, selection, per_seed, vanilla_val, wall) -> str:
    lines = [
        "# Results: the paper's Table 1 and Table 2 on scenegym data",
        "",
        f"Produced by `{results['command']}` (wall time {wall / 60:.1f} min).",
        "",
        "## Setup",
        "",
        f"- Training data: {_dataset_line(cfg.data)} (split 'train', {len(runner.train_set)} samples).",
        f"- lambda chosen on: split 'val' of `{cfg.data}` ({len(runner.val_set)} samples), seed 0.",
        (
            f"- Test data (the tables): {_dataset_line(cfg.test_data)} ({len(runner.test_set)} samples)."
            if cfg.test_data
            else f"- Test data (the tables): the 'val' split again ({len(runner.test_set)} samples): "
            "no --test-data was given, so the tables are not on held-out data."
        ),
        f"- Training: {runner.steps} steps, batch {runner.batch_size}, {cfg.seeds} seeds per model, "
        f"model {dataclasses.asdict(runner.model)}.",
        f"- Machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs visible, torch {torch.__version__} with {torch.get_num_threads()} "
        f"threads, device {cfg.device}.",
        f"- Runs trained in this invocation: {runner.trained} (complete runs under --work are reused)."
        + (
            f" Training time of the {len(runner.train_seconds)} models, as measured when each was "
            f"trained: mean {np.mean(runner.train_seconds) / 60:.2f} min, total "
            f"{np.sum(runner.train_seconds) / 60:.1f} min."
            if runner.train_seconds
            else ""
        ),
        *(
            [
                "",
                f"**Reduced budget**: {runner.steps} training steps per model, below the default "
                f"{TrainConfig().steps}; the models are under-trained (see the per-seed recall "
                "below), so these numbers exercise the harness rather than measure the effect.",
            ]
            if runner.steps < TrainConfig().steps and not cfg.quick
            else []
        ),
        "",
        "Metrics (paper protocol): detection AP at BEV IoU 0.5; the score threshold where each model "
        "reaches 0.8 recall; l2, CtrORFP and BoxORFP on its true positives, Avg over all waypoints "
        "and @3s (t = 30). Mean ± sample std over seeds; a seed that never reaches 0.8 recall has "
        "no prediction metrics (n/a) and is left out of those means. results.json holds the same "
        "numbers with ORFP and AP as fractions in [0, 1].",
        "",
        "## lambda selection (validation split)",
        "",
        f"vanilla validation l2 Avg: {vanilla_val.get('l2_avg')}"
        + ("" if cfg.lambda_grid else " (no grid searched: --no-lambda-grid, the default lambdas)"),
        "",
        "| loss | lambda | val l2 Avg [m] | val BoxORFP Avg [%] | chosen |",
        "|---|---|---|---|---|",
    ]
    for kind, trials in selection.items():
        for r in trials:
            l2 = r.get("l2_avg")
            box = r.get("box_orfp_avg")
            lines.append(
                f"| {kind} | {r['lam']:g} | {'n/a' if l2 is None else f'{l2:.3f}'} | "
                f"{'n/a' if box is None else f'{100 * box:.3f}'} | "
                f"{'yes' if r['lam'] == chosen[kind] else ''} |"
            )
    lines += ["", "## Table 1", ""]
    names = {
        "vanilla": "MultiXNet (vanilla)",
        "offroad": f"Off-Road (lambda {chosen['offroad']})",
        "ellipse": f"Ellipse-Loss, truncation 1 (lambda {chosen['ellipse']})",
        "point_dtr": f"Point DTR (lambda {chosen['point_dtr']})",
    }
    lines += _table(
        {names[k]: v for k, v in results["table1"].items()},
        "model",
        {names[k]: per_seed[k] for k in results["table1"]},
        cfg.seeds,
    )
    lines += ["", "## Table 2: ellipse-loss truncation", ""]
    lines += _table(
        {f"truncation {k}": v for k, v in results["table2"].items()},
        "truncation",
        {f"truncation {k}": per_seed[f"ellipse_t{k}"] for k in results["table2"]},
        cfg.seeds,
    )
    lines += [
        "",
        "## Ellipse vs vanilla (the paper: BoxORFP@3s 0.57x, CtrORFP@3s 0.46x, l2@3s 1.012x)",
        "",
        f"- BoxORFP@3s: {_ratio(results, 'box_orfp_3s')}; CtrORFP@3s: {_ratio(results, 'ctr_orfp_3s')}; "
        f"l2@3s: {_ratio(results, 'l2_3s')}.",
        "",
        "## Per-seed recall",
        "",
    ]
    for name, runs in per_seed.items():
        rec = ", ".join(
            f"s{r['seed']}: max {100 * r['max_recall']:.1f}%"
            + ("" if r["reached_recall"] else " (not 0.8)")
            for r in runs
        )
        lines.append(f"- {name}: {rec}")
    lines.append("")
    return "\n".join(lines)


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
