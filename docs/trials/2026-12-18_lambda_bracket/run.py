"""Seed 0 of the committed comparison's ellipse loss (truncation 1) at lambda 10 (the grid's top,
selected), 30 and 100, each a 600-step second stage on the same frozen pretraining: validation
(the selection's split) and test, with paired-bootstrap ratios over vanilla on the test scenes.

Usage: python run.py RUNS > summary.json
(RUNS: a --work holding the committed comparison's seed-0 runs, docs/results.md, and the
lambda 30 and 100 runs that ``_Runner.run("ellipse", "1", lam, 0, split)`` trains beside them.)
"""

from __future__ import annotations

import glob
import json
import os
import sys

import numpy as np

from scenegym.bootstrap import ratio_interval, scene_totals

KEYS = ("l2_avg", "l2_3s", "box_orfp_avg", "box_orfp_3s", "ctr_orfp_3s")


def run_dir(root: str, name: str) -> str:
    (path,) = glob.glob(os.path.join(root, f"{name}_s0_n600_p3000_*_frozen_h8"))
    return path


def totals(path: str, key: str, mask_moving: bool = False) -> tuple[np.ndarray, np.ndarray]:
    r = np.load(os.path.join(path, "records_test.npz"))
    tg = r["tp_gt"]
    scene = r["gt_scene"][tg]
    num, den = r[f"tp/{key}/num"], r[f"tp/{key}/den"]
    if mask_moving:
        m = r["gt_moving"][tg]
        scene, num, den = scene[m], num[m], den[m]
    return scene_totals(scene, num, den, int(r["gt_scene"].max()) + 1)


def main(root: str) -> dict:
    base = run_dir(root, "vanilla_t1_ldefault")
    out: dict = {}
    for lam in ("10", "30", "100"):
        path = run_dir(root, f"ellipse_t1_l{lam}")
        row: dict = {}
        for split in ("val", "test"):
            ev = json.load(open(os.path.join(path, f"eval_{split}.json")))
            row[split] = {k: ev.get(k) for k in KEYS}
        row["ratio_over_vanilla"] = {}
        for key in ("box_orfp_3s", "ctr_orfp_3s", "l2_3s"):
            for subset, moving in (("all", False), ("moving", True)):
                ci = ratio_interval(
                    totals(path, key, moving), totals(base, key, moving), resamples=1000
                )
                row["ratio_over_vanilla"][f"{key}/{subset}"] = {
                    "mean": ci["mean"],
                    "ci95": ci["ci95"],
                }
        out[f"lambda_{lam}"] = row
    out["vanilla"] = {
        split: {k: json.load(open(os.path.join(base, f"eval_{split}.json"))).get(k) for k in KEYS}
        for split in ("val", "test")
    }
    return out


if __name__ == "__main__":
    json.dump(main(sys.argv[1]), sys.stdout, indent=1)
    print()
