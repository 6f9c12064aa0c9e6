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

__all__ = ["PAPER_RATIOS", "markdown", "targets"]

#: Ellipse over vanilla in the paper's Table 1.
PAPER_RATIOS = {"box_orfp_3s": 0.57, "ctr_orfp_3s": 0.46, "l2_3s": 1.012}

_NAMES = {
    "vanilla": "MultiXNet (vanilla)",
    "offroad": "Off-Road",
    "ellipse": "Ellipse-Loss, truncation 1",
    "point_dtr": "Point DTR",
    "constant_velocity": "constant velocity (true track)",
    "constant_turn_rate": "constant turn rate (true track)",
    "constant_velocity_from_detection": "constant velocity (true velocity, detected box)",
}


def _mean(row: dict[str, Any] | None, key: str) -> float | None:
    v = (row or {}).get(key)
    return v.get("mean") if isinstance(v, dict) else v


def targets(results: dict[str, Any]) -> list[dict[str, Any]]:
    """The results issue's targets, each ``{"target", "measured", "met"}`` (``met`` None where
    the measurement is missing), from the ``results.json`` object alone."""
    ratios = results.get("ratios", {})
    out: list[dict[str, Any]] = []

    def ratio_target(key: str, limit: float, label: str) -> None:
        r = ratios.get(key) or {}
        mean, (lo, hi) = r.get("mean"), (r.get("ci95") or [None, None])
        met = None if mean is None or hi is None else bool(mean <= limit and hi < 1.0)
        text = "n/a" if mean is None else f"{mean:.3f} [{lo:.3f}, {hi:.3f}]"
        out.append(
            {"target": f"ellipse/vanilla {label} <= {limit}, 95% interval below 1",
             "measured": text, "met": met}
        )  # fmt: skip

    ratio_target("box_orfp_3s", 0.6, "BoxORFP@3s")
    ratio_target("ctr_orfp_3s", 0.6, "CtrORFP@3s")
    l2 = (ratios.get("l2_3s") or {}).get("mean")
    out.append({"target": "ellipse/vanilla l2@3s <= 1.03",
                "measured": "n/a" if l2 is None else f"{l2:.3f}",
                "met": None if l2 is None else bool(l2 <= 1.03)})  # fmt: skip
    van = _mean(results.get("table1", {}).get("vanilla"), "l2_3s")
    cv = (results.get("baselines", {}).get("constant_velocity") or {}).get("l2_3s")
    rel = None if van is None or not cv else van / cv
    measured = "n/a" if rel is None else f"{van:.3f} / {cv:.3f} m = {rel:.2f}x"
    fd = (results.get("baselines", {}).get("constant_velocity_from_detection") or {}).get("l2_3s")
    if rel is not None and fd:
        measured += f" (the true velocity from vanilla's detected boxes: {fd:.3f} m)"
    out.append({"target": "vanilla l2@3s <= 0.7x constant velocity (true track, same actors)",
                "measured": measured,
                "met": None if rel is None else bool(rel <= 0.7)})  # fmt: skip
    reached = results.get("recall_reached", {})
    misses = [f"{m} seed {i}" for m, hits in reached.items() for i, h in enumerate(hits) if not h]
    out.append({"target": "every model at 0.8 recall on every seed",
                "measured": "all" if not misses else "not: " + ", ".join(misses),
                "met": bool(reached) and not misses})  # fmt: skip
    t2 = results.get("table2", {})
    box = {t: _mean(t2.get(t), "box_orfp_3s") for t in ("0.5", "1", "2", "none")}
    l2s = {t: _mean(t2.get(t), "l2_3s") for t in ("0.5", "1", "2", "none")}
    b0, b1, b5, ln, l1 = box["none"], box["1"], box["0.5"], l2s["none"], l2s["1"]
    order: dict[str, Any] = {"target": "Table 2 order: BoxORFP@3s none < 1 < 0.5, l2@3s none > 1",
             "measured": "n/a", "met": None}  # fmt: skip
    if b0 is not None and b1 is not None and b5 is not None and ln is not None and l1 is not None:
        order["measured"] = (
            f"BoxORFP@3s {100 * b0:.2f} / {100 * b1:.2f} / {100 * b5:.2f}%; "
            f"l2@3s none {ln:.3f} vs 1 {l1:.3f} m"
        )
        order["met"] = bool(b0 < b1 < b5 and ln > l1)
    out.append(order)
    return out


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


def _manoeuvre_table(by_manoeuvre: dict[str, Any]) -> list[str]:
    """The ``by_manoeuvre`` section: vanilla's metrics per ground-truth manoeuvre beside the
    other models' ratios over it (paired bootstrap 95% intervals, seeds pooled)."""
    first = next(iter(by_manoeuvre.values()))
    others = [n for n in ("ellipse", "offroad") if n in first["ratios"]]  # all in results.json
    keys = ("ctr_orfp_3s", "box_orfp_3s", "l2_3s")
    short = {"ctr_orfp_3s": "CtrORFP@3s", "box_orfp_3s": "BoxORFP@3s", "l2_3s": "l2@3s"}
    units = {"ctr_orfp_3s": " [%]", "box_orfp_3s": " [%]", "l2_3s": " [m]"}
    model = {"ellipse": "ellipse", "offroad": "off-road"}
    head = ["manoeuvre", "actors", "vanilla TPs"]
    head += [f"vanilla {short[k]}{units[k]}" for k in keys]
    head += [f"{model[n]}/vanilla {short[k]}" for n in others for k in keys]
    lines = [
        "",
        "## By manoeuvre: where the compliance gains are",
        "",
        "Each ground-truth vehicle of the test set by what it does over the next 3 s on its true "
        "track: `static` (moves 1 m or less), `from_off_road` (moves, its centre now off the "
        "drivable surface: out of a parking space, a driveway or a lot), else by its heading "
        "change: `straight` (< 10 deg), `curve` (10-45), `turn` (45-135), `u_turn` (more). "
        "Actors: ground-truth actor-frames; TPs: vanilla's true positives there, seeds summed; "
        "metrics seeds pooled, ratios with their paired bootstrap 95% interval over test scenes.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for man, row in by_manoeuvre.items():
        van = row["models"].get("vanilla", {})
        cells = [man, str(row["gt_actors"]), str(van.get("tp", 0))]
        cells += [_fmt(k, van.get(k)) for k in keys]
        cells += [_ratio_cell(row["ratios"][n].get(k)) for n in others for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _dataset_line(path: str) -> str:
    try:
        c = read_manifest(path).get("config", {})
        return f"`{path}`: " + ", ".join(f"{k}={v}" for k, v in c.items())
    except Exception as e:  # the manifest is informative only here
        return f"`{path}` (manifest unreadable: {e})"


#: Instruction-set extensions that change which CPU kernels torch runs (and so its rounding).
_ISA_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU's model name and its vector extensions among ``_ISA_FLAGS``, e.g.
    ``"AMD EPYC (avx2)"``: a training run's float rounding, and so its exact numbers, depend on
    them. ``cpuinfo``: the text of ``/proc/cpuinfo`` (read when None; where it cannot be read,
    ``platform.processor()`` or the architecture)."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo") as f:
                cpuinfo = f.read()
        except OSError:
            cpuinfo = ""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() not in fields:
            fields[key.strip()] = value.strip()
    name = fields.get("model name") or platform.processor() or platform.machine()
    flags = set(fields.get("flags", "").split())
    isa = [f for f in _ISA_FLAGS if f in flags]
    return f"{name} ({', '.join(isa)})" if isa else name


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
        f"Produced by `{results['command']}` (wall time of this invocation {wall / 60:.1f} min; "
        f"{runner.trained} runs trained in it, the others reused from --work).",
        "",
        "## Setup",
        "",
        f"- Training data: {_dataset_line(cfg.data)} (split 'train', one frame in {cfg.stride}: "
        f"{len(runner.train_set)} samples).",
        (
            f"- Validation (lambda): {_dataset_line(cfg.val_data)}; {runner.val_scenes} scenes, "
            if cfg.val_data
            else f"- Validation (lambda): the last {runner.n_val} scenes of `{cfg.data}`, "
        )
        + f"one frame in {cfg.test_stride} ({len(runner.val_set)} samples), seed 0.",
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
        f"- Machine: {platform.platform()}, {cpu_model()}, "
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
        "## Targets (the results issue's, against the paper's effect)",
        "",
        "| target | measured | met |",
        "|---|---|---|",
        *[
            f"| {t['target']} | {t['measured']} | "
            f"{'n/a' if t['met'] is None else ('yes' if t['met'] else '**no**')} |"
            for t in results.get("targets") or targets(results)
        ],
        "",
        *(
            [f"Pictures: {', '.join(f'[{n}]({n})' for n in results['figures'])}.", ""]
            if results.get("figures")
            else []
        ),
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
    if results.get("events"):
        lines += [
            "",
            "## Off-road events at 3 s: which actors",
            "",
            "True positives (actor-frames, seeds summed) whose 3 s waypoint is an off-road false "
            "positive, among the static and the moving actors, and the test scenes that hold one: "
            "a ratio over few events or few scenes rests on a handful of actors.",
            "",
            "| model | BoxORFP@3s static | BoxORFP@3s moving | scenes | CtrORFP@3s static | "
            "CtrORFP@3s moving | scenes |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, ev in results["events"].items():
            cells = [
                str(ev[k][part])
                for k in ("box_orfp_3s", "ctr_orfp_3s")
                for part in ("static", "moving", "scenes")
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if results.get("by_manoeuvre"):
        lines += _manoeuvre_table(results["by_manoeuvre"])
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
