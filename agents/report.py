"""``results.md``: the comparison's tables as markdown, written from the ``results.json`` object
(nothing in them is typed by hand)."""

from __future__ import annotations

import dataclasses
import os
import platform
from typing import Any

import numpy as np
import torch

from agents.evaluate import METRIC_KEYS, PERCENT
from scenegym.dataset import read_manifest

__all__ = ["PAPER_RATIOS", "markdown"]

#: Ellipse over vanilla in the paper's Table 1.
PAPER_RATIOS = {"box_orfp_3s": 0.57, "ctr_orfp_3s": 0.46, "l2_3s": 1.012}

_NAMES = {
    "vanilla": "MultiXNet (vanilla)",
    "offroad": "Off-Road",
    "ellipse": "Ellipse-Loss, truncation 1",
    "point_dtr": "Point DTR",
    "constant_velocity": "constant velocity (true track)",
    "constant_turn_rate": "constant turn rate (true track)",
}


def _fmt(key: str, value: Any, std: Any = None) -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "n/a"
    k = 100.0 if key in PERCENT else 1.0
    text = f"{k * value:.3f}"
    return text + (f" ± {k * std:.3f}" if std is not None else "")


def _row(name: str, metrics: dict[str, Any], keys: list[str], n: str = "") -> str:
    cells = []
    for key in keys:
        ms = metrics.get(key)
        if isinstance(ms, dict):
            cells.append(_fmt(key, ms.get("mean"), ms.get("std")) + n)
        else:
            cells.append(_fmt(key, ms))
    return f"| {name} | " + " | ".join(cells) + " |"


def _table(label: str, rows: dict[str, dict[str, Any]], keys: list[str]) -> list[str]:
    head = f"| {label} | " + " | ".join(METRIC_KEYS[k] for k in keys) + " |"
    return [head, "|" + "---|" * (len(keys) + 1)] + [_row(n, m, keys) for n, m in rows.items()]


def _ratio_cell(r: dict[str, Any] | None) -> str:
    if not r or r.get("mean") is None:
        return "n/a"
    lo, hi = r.get("ci95") or [None, None]
    if lo is None:
        return f"{r['mean']:.3f}x"
    return f"{r['mean']:.3f}x [{lo:.3f}, {hi:.3f}]"


def _dataset_line(path: str) -> str:
    try:
        c = read_manifest(path).get("config", {})
        return f"`{path}`: " + ", ".join(f"{k}={v}" for k, v in c.items())
    except Exception as e:  # the manifest is informative only here
        return f"`{path}` (manifest unreadable: {e})"


def markdown(cfg, runner, results, chosen, per_seed, vanilla_val, wall) -> str:
    """The whole ``results.md``."""
    keys = list(METRIC_KEYS)
    pred_keys = [k for k in keys if k != "ap"]
    lam = {k: s.lam for k, s in chosen.items()}
    test = results["test"]
    train_s = list(runner.train_seconds.values())
    lines = [
        "# Results: the paper's Table 1 and Table 2 on scenegym data",
        "",
        f"Produced by `{results['command']}` (wall time {wall / 60:.1f} min).",
        "",
        "## Setup",
        "",
        f"- Training data: {_dataset_line(cfg.data)} (split 'train', one frame in {cfg.stride}: "
        f"{len(runner.train_set)} samples).",
        f"- Validation (lambda): the last {runner.n_val} scenes of `{cfg.data}`, one frame in "
        f"{cfg.test_stride} ({len(runner.val_set)} samples), seed 0.",
        (
            f"- Test data (the tables): {_dataset_line(cfg.test_data)}; {test['scenes']} scenes, "
            f"one frame in {cfg.test_stride} ({test['samples']} samples); scene seeds disjoint "
            "from the training data (checked)."
            if cfg.test_data
            else f"- Test data (the tables): the validation split again ({test['samples']} "
            "samples): no --test-data was given, so the tables are not on held-out data."
        ),
        f"- Training: per seed a vanilla pretraining of {runner.pretrain_steps} steps shared by "
        f"every loss, then {runner.steps} steps per model"
        + (
            " of the second stage alone on the pretraining's frozen backbone and detector "
            "(every model of a seed has the same detections)"
            if cfg.freeze_first_stage and runner.pretrain_steps
            else " of the whole network"
        )
        + f"; batch {runner.batch_size}"
        + (
            f" (the models' second stages: {runner.head_batch_size})"
            if cfg.freeze_first_stage and runner.pretrain_steps
            else ""
        )
        + "; "
        f"{cfg.seeds} seeds; model {dataclasses.asdict(runner.model)}.",
        f"- Machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs visible, torch {torch.__version__} with {torch.get_num_threads()} "
        f"threads, device {cfg.device}.",
        f"- Runs trained in this invocation: {runner.trained} (complete runs under --work are "
        "reused)."
        + (
            f" Training time of {len(train_s)} runs as measured when each was trained: total "
            f"{np.sum(train_s) / 60:.1f} min; evaluations {sum(runner.eval_seconds.values()) / 60:.1f} min."
            if train_s
            else ""
        ),
    ]
    if runner.steps + runner.pretrain_steps < 300 and not cfg.quick:
        lines += [
            "",
            f"**Reduced budget**: {runner.pretrain_steps} + {runner.steps} training steps per "
            "model; these numbers exercise the harness rather than measure the effect.",
        ]
    lines += [
        "",
        "Metrics: the paper's protocol - detection AP at BEV IoU 0.5, the score threshold where "
        "each model reaches 0.8 recall, l2, CtrORFP and BoxORFP (raster) on its true positives, Avg "
        "over all waypoints and @3s (t = 30) - plus the vector-map compliance metrics on the same "
        "actors: DAC @3s (nuPlan: no corner more than 0.3 m off the drivable surface; higher is "
        "better), OffRoad traj (nuScenes: a centre waypoint off the drivable area) and Edge dist "
        "@3s (signed distance of the box to the road edge, positive outside). Mean ± sample std "
        "over seeds; a seed that never reaches 0.8 recall has no prediction metrics (n/a) and is "
        "left out of those means. results.json holds the same numbers with percentages as "
        "fractions.",
        "",
        "## lambda selection (validation split)",
        "",
        f"vanilla validation l2 Avg: {_fmt('l2_avg', vanilla_val.get('l2_avg'))} m",
        "",
        "| loss | lambda | val l2 Avg [m] | val BoxORFP Avg [%] | chosen |",
        "|---|---|---|---|---|",
    ]
    for kind, sel in chosen.items():
        for r in sel.trials:
            mark = "yes" if r["lam"] == sel.lam else ""
            lines.append(
                f"| {kind} | {r['lam']:g} | {_fmt('l2_avg', r.get('l2_avg'))} | "
                f"{_fmt('box_orfp_avg', r.get('box_orfp_avg'))} | {mark} |"
            )
        lines.append(f"| {kind} | **{sel.lam:g}** | | | {sel.how} |")
    t1 = {
        f"{_NAMES[k]}" + (f" (lambda {lam[k]:g})" if k in lam else ""): v
        for k, v in results["table1"].items()
    }
    base = results.get("baselines", {})
    t1.update({_NAMES[k] + " on vanilla's TPs": v for k, v in base.items()})
    every = results.get("baselines_all_actors", {})
    t1.update({_NAMES[k] + " on every actor": v for k, v in every.items()})
    lines += ["", "## Table 1", ""] + _table("model", t1, keys)
    t2 = {f"truncation {k}": v for k, v in results["table2"].items()}
    lines += ["", f"## Table 2: ellipse-loss truncation (lambda {lam['ellipse']:g})", ""]
    lines += _table("truncation", t2, keys)
    lines += [
        "",
        "## Ratios over vanilla (paired bootstrap 95% interval over test scenes, seeds pooled)",
        "",
        "The paper: ellipse BoxORFP@3s 0.57x, CtrORFP@3s 0.46x, l2@3s 1.012x.",
        "",
    ]
    ratio_keys = ["box_orfp_3s", "ctr_orfp_3s", "l2_3s", "box_orfp_avg", "dac_3s", "offroad_traj"]
    lines += [
        "| model | subset | " + " | ".join(METRIC_KEYS[k] for k in ratio_keys) + " |",
        "|" + "---|" * (len(ratio_keys) + 2),
    ]
    for name, by_subset in results["ratios_by_model"].items():
        for subset, ratios in by_subset.items():
            cells = [_ratio_cell(ratios.get(k)) for k in ratio_keys]
            lines.append(f"| {name} | {subset} | " + " | ".join(cells) + " |")
    for subset, rows in results["subsets"].items():
        title = {
            "moving": "Subset: moving actors (more than 1 m in 3 s), each model's true positives",
            "both_matched": "Subset: ground-truth actors matched by both models of a comparison "
            "(each model with vanilla; vanilla with the ellipse model)",
        }[subset]
        table = dict(rows)
        if subset == "moving":
            table.update(
                {
                    _NAMES[k] + " on vanilla's moving TPs": v
                    for k, v in results["baselines_moving"].items()
                }
            )
        lines += ["", f"## {title}", ""] + _table("model", table, pred_keys)
    if results.get("oracle"):
        lines += [
            "",
            "## Oracle RoIs: the second stage on every ground-truth box (prediction without detection)",
            "",
        ]
        lines += _table("model", results["oracle"], pred_keys)
    if results.get("per_class"):
        lines += [
            "",
            "## Per class (MultiXNet's classes; each at its own 0.8-recall operating point)",
            "",
            "Tables 1 and 2 are on vehicles, as in the paper. Here each class's detections are "
            "matched to that class's actors; l2 is on its true positives at the score where it "
            "reaches 0.8 recall (n/a: never reached), beside constant velocity from the true "
            "track on the same actors.",
            "",
            "| model | class | AP [%] | max recall [%] | actors | l2 Avg [m] | l2 @3s [m] | "
            "const. vel. l2 @3s [m] |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, by_class in results["per_class"].items():
            for group, m in by_class.items():
                n = (m.get("num_gt") or {}).get("mean")
                cells = [
                    _fmt("ap", (m.get("ap") or {}).get("mean")),
                    _fmt("ap", (m.get("max_recall") or {}).get("mean")),
                    "n/a" if n is None else f"{n:.0f}",
                ] + [
                    _fmt(k, (m.get(k) or {}).get("mean"))
                    for k in ("l2_avg", "l2_3s", "constant_velocity_l2_3s")
                ]
                lines.append(f"| {_NAMES.get(name, name)} | {group} | " + " | ".join(cells) + " |")
    lines += ["", "## Per-seed recall", ""]
    for name, runs in per_seed.items():
        rec = ", ".join(
            f"s{r['seed']}: max {100 * r['max_recall']:.1f}%"
            + ("" if r["reached_recall"] else " (not 0.8)")
            for r in runs
        )
        lines.append(f"- {name}: {rec}")
    lines.append("")
    return "\n".join(lines)
