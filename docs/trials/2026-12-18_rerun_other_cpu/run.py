"""The lambda selection's noise: the seed-0 validation models of a comparison (vanilla and the
ellipse loss, truncation 1, at every lambda its selection trained) on the comparison's own
validation split and on a larger validation set of its own (other scene seeds), with
paired-bootstrap ratios over vanilla across each set's scenes, and what the selection rule
(the lowest validation BoxORFP Avg within 3% of vanilla's l2 Avg) picks on each.

Usage: python run.py RUNS VAL_DATA OUT > summary.json
(RUNS: the comparison's --work; VAL_DATA: a dataset whose scene seeds are disjoint from the
comparison's; OUT: a folder for the new evaluations' records. Nothing under RUNS is written.)
"""

from __future__ import annotations

import glob
import json
import os
import sys

import numpy as np
import torch

from agents.evaluate import evaluate_model, load_model
from agents.frozen import FirstStageStore
from agents.train import open_dataset
from scenegym.bootstrap import ratio_interval, scene_totals

KEYS = ("l2_avg", "box_orfp_avg")
TOLERANCE = 0.03


def totals(records: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    r = np.load(records)
    tg = r["tp_gt"]
    return scene_totals(
        r["gt_scene"][tg], r[f"tp/{key}/num"], r[f"tp/{key}/den"], int(r["gt_scene"].max()) + 1
    )


def runs(root: str) -> dict[str, str]:
    """``{"vanilla": dir, "ellipse 3": dir, ...}``: the seed-0 runs with a validation evaluation."""
    out = {}
    for path in sorted(glob.glob(os.path.join(root, "*_t1_l*_s0_n600_p3000_*_frozen_h8"))):
        name = os.path.basename(path)
        kind, lam = name.split("_t1_l")[0], name.split("_t1_l")[1].split("_s0")[0]
        if kind in ("vanilla", "ellipse") and os.path.exists(os.path.join(path, "eval_val.json")):
            out["vanilla" if kind == "vanilla" else f"ellipse {lam}"] = path
    return out


def select(rows: dict[str, dict]) -> str:
    allowed = rows["vanilla"]["l2_avg"] * (1 + TOLERANCE)
    ok = [k for k in rows if k != "vanilla" and rows[k]["l2_avg"] <= allowed]
    return min(ok, key=lambda k: rows[k]["box_orfp_avg"])


def main(root: str, val_data: str, out_dir: str) -> dict:
    os.makedirs(out_dir, exist_ok=True)
    found = runs(root)
    dataset = open_dataset(val_data, "all", 10)
    store = FirstStageStore()  # every model of the seed shares the frozen first stage
    summary: dict = {"val_data": val_data, "samples": len(dataset), "sets": {}}
    records: dict[str, dict[str, str]] = {"own": {}, "large": {}}
    rows: dict[str, dict[str, dict]] = {"own": {}, "large": {}}
    for name, path in found.items():
        ev = json.load(open(os.path.join(path, "eval_val.json")))
        rows["own"][name] = {k: ev[k] for k in KEYS}
        records["own"][name] = os.path.join(path, "records_val.npz")
        rec = os.path.join(out_dir, f"{name.replace(' ', '_')}.npz")
        model, _ = load_model(os.path.join(path, "checkpoint.pt"), torch.device("cpu"))
        ev = evaluate_model(
            model, dataset, progress=False, oracle=False, records=rec, first_stage=store
        )
        rows["large"][name] = {k: ev[k] for k in KEYS}
        records["large"][name] = rec
    for which in ("own", "large"):
        table = {}
        for name in rows[which]:
            row = dict(rows[which][name])
            if name != "vanilla":
                for key in KEYS:
                    ci = ratio_interval(
                        totals(records[which][name], key),
                        totals(records[which]["vanilla"], key),
                        resamples=1000,
                    )
                    row[f"{key}_ratio"] = {"mean": ci["mean"], "ci95": ci["ci95"]}
            table[name] = row
        summary["sets"][which] = {"models": table, "selected": select(rows[which])}
    return summary


if __name__ == "__main__":
    json.dump(main(*sys.argv[1:4]), sys.stdout, indent=1)
    print()
