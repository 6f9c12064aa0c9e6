"""Where the off-road events of a comparison are: which manoeuvres, which actors, which scenes.

``agents compare`` reports each model's metrics and ratios per ground-truth manoeuvre
(``results.json["by_manoeuvre"]``) and how many test scenes hold an event. This goes one step
further, to the actors: it reads the comparison's per-actor records
(``<work>/<run>/records_test.npz``) of Table 1's models (the selected lambdas, every seed) and
its test dataset, and attributes every true positive (at the paper's 0.8 recall, seeds pooled)
to its ground-truth actor (scene, frame, actor id) and manoeuvre
(``scenegym.evaluation.MANOEUVRES``). Per model and metric (CtrORFP@3s, BoxORFP@3s): the events
per manoeuvre, the distinct actors and scenes behind them, the share of the events from the 10
actors with most; and which actors have events under vanilla only, under ellipse only, under both.

Usage (from the repository root, after ``scripts/results.sh``)::

    python docs/trials/2026-12-18_orfp_events/run.py [--work runs/compare] \
        [--test-data data/mixed_test] [--results docs/results.json] [--out DIR]

Writes ``summary.json`` under ``--out`` (default: this folder) and prints the tables.
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluate import gt_manoeuvres
from scenegym.dataset import make_targets
from scenegym.dataset.samples import SceneDataset
from scenegym.evaluation import MANOEUVRES
from scenegym.scene import class_group

METRICS = ("ctr_orfp_3s", "box_orfp_3s")
MODELS = ("vanilla", "offroad", "ellipse", "point_dtr")


def gt_rows(test_data: str, stride: int) -> dict[str, np.ndarray]:
    """One row per evaluated ground-truth vehicle, in the evaluator's order (samples in dataset
    order, vehicle slots in slot order): ``scene, frame, actor``, ``moving`` and ``manoeuvre``
    (``agents.evaluate.gt_manoeuvres``: what the records of ``agents compare`` use)."""
    ds = SceneDataset(test_data, split="all", stride=stride, verify=False, scene_cache=1)
    grid, t_f = ds.preset.grid, ds.preset.t_future
    rows: dict[str, list] = collections.defaultdict(list)
    for scene_index, frame in ds.index:
        scene = ds.scene(scene_index)
        t = make_targets(scene, frame, grid, t_f, np.zeros(grid.shape, np.uint8))
        keep = np.asarray(t.valid) & (class_group(np.asarray(t.classes)) == 0)
        for slot in np.flatnonzero(keep):
            rows["scene"].append(scene_index)
            rows["frame"].append(frame)
            rows["actor"].append(int(t.ids[slot]))
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["manoeuvre"] = gt_manoeuvres(ds, grid, t_f)
    return out


def run_dirs(work: Path, results: dict[str, Any]) -> dict[str, list[Path]]:
    """The test records of Table 1's models (the selected lambdas), every seed."""
    out: dict[str, list[Path]] = {}
    for kind in MODELS:
        lam = "default" if kind == "vanilla" else f"{results['lambda'][kind]['value']:g}"
        dirs = sorted(work.glob(f"{kind}_t1_l{lam}_s*_n*"))
        dirs = [d for d in dirs if (d / "records_test.npz").exists()]
        if dirs:
            out[kind] = dirs
    return out


def pooled(dirs: list[Path], n_gt: int) -> dict[str, np.ndarray]:
    """Seeds pooled: the ground-truth row, seed and metric terms of every true positive."""
    parts: dict[str, list] = collections.defaultdict(list)
    for seed, d in enumerate(dirs):
        r = np.load(d / "records_test.npz")
        if r["gt_scene"].shape[0] != n_gt:
            raise SystemExit(f"{d}: {r['gt_scene'].shape[0]} ground-truth rows, expected {n_gt}")
        parts["gt"].append(r["tp_gt"])
        parts["seed"].append(np.full(len(r["tp_gt"]), seed))
        for m in METRICS:
            parts[f"{m}/num"].append(r[f"tp/{m}/num"])
            parts[f"{m}/den"].append(r[f"tp/{m}/den"])
    return {k: np.concatenate(v) for k, v in parts.items()}


def concentration(gt: dict[str, np.ndarray], rec: dict[str, np.ndarray], metric: str) -> dict:
    """The events of one model (seeds pooled) by manoeuvre and by actor."""
    hit = rec[f"{metric}/num"] > 0
    rows = rec["gt"][hit]
    actors = collections.Counter(zip(gt["scene"][rows].tolist(), gt["actor"][rows].tolist()))
    scenes = collections.Counter(gt["scene"][rows].tolist())
    total = int(hit.sum())
    by_man = {}
    for c, name in enumerate(MANOEUVRES):
        sel = gt["manoeuvre"][rows] == c
        keys = set(zip(gt["scene"][rows[sel]].tolist(), gt["actor"][rows[sel]].tolist()))
        tp = int((gt["manoeuvre"][rec["gt"]] == c).sum())
        by_man[name] = {"tp": tp, "events": int(sel.sum()), "actors": len(keys)}
    return {
        "events": total,
        "actors": len(actors),
        "scenes": len(scenes),
        "top10_actor_share": sum(v for _, v in actors.most_common(10)) / total if total else None,
        "top5_scenes": scenes.most_common(5),
        "by_manoeuvre": by_man,
        "_actors": set(actors),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", default="runs/compare")
    ap.add_argument("--test-data", default="data/mixed_test")
    ap.add_argument("--results", default="docs/results.json")
    ap.add_argument("--out", default=str(Path(__file__).parent))
    args = ap.parse_args()
    results = json.loads(Path(args.results).read_text())
    gt = gt_rows(args.test_data, int(results["test"]["stride"]))
    n_gt = len(gt["scene"])
    dirs = run_dirs(Path(args.work), results)
    with np.load(dirs["vanilla"][0] / "records_test.npz") as first:
        if not np.array_equal(first["gt_scene"], gt["scene"]):
            raise SystemExit("the rebuilt ground-truth rows are not the records' (gt_scene)")
    models = {k: pooled(v, n_gt) for k, v in dirs.items()}
    summary: dict[str, Any] = {
        "gt_rows": n_gt,
        "gt_per_manoeuvre": {
            m: int((gt["manoeuvre"] == c).sum()) for c, m in enumerate(MANOEUVRES)
        },
        "seeds": {k: len(v) for k, v in dirs.items()},
        "metrics": {},
    }
    print(f"{n_gt} ground-truth vehicle rows:", summary["gt_per_manoeuvre"])
    for metric in METRICS:
        per = {k: concentration(gt, rec, metric) for k, rec in models.items()}
        print(f"\n{metric}, seeds pooled: events (distinct actors) per manoeuvre")
        print(f"{'model':10s}" + "".join(f"{m:>20s}" for m in MANOEUVRES))
        for k, c in per.items():
            cells = "".join(
                f"{c['by_manoeuvre'][m]['events']:>12d} ({c['by_manoeuvre'][m]['actors']:>4d})"
                for m in MANOEUVRES
            )
            print(f"{k:10s}{cells}")
        for k, c in per.items():
            share = c["top10_actor_share"]
            print(
                f"{k:10s}: {c['events']} events from {c['actors']} actors in {c['scenes']} "
                f"scenes; the 10 actors with most: "
                f"{'n/a' if share is None else f'{100 * share:.0f}%'}; scenes with most "
                f"{c['top5_scenes']}"
            )
        if "vanilla" in per and "ellipse" in per:
            va, el = per["vanilla"]["_actors"], per["ellipse"]["_actors"]
            split = {
                "both": len(va & el),
                "vanilla_only": len(va - el),
                "ellipse_only": len(el - va),
            }
            print(f"actors with events: {split}")
            summary["metrics"].setdefault(metric, {})["vanilla_vs_ellipse_actors"] = split
        for k, c in per.items():
            c.pop("_actors")
            summary["metrics"].setdefault(metric, {})[k] = c
    out = Path(args.out) / "summary.json"
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    tmp.replace(out)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
