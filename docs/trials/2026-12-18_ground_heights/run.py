"""Seed 0 of the comparison with LiDAR heights from the ego frame (stop 32's one-seed trial) and
from the map's terrain (this stop's tables), on the same scenes, split by the test scenes' ground.

Usage: python run.py EGO_RUNS GROUND_RUNS TEST_DATA > summary.json
(EGO_RUNS: the --work of docs/trials/2026-12-18_compare_1seed_world_of_stop_32; GROUND_RUNS: the
--work of docs/results.md; TEST_DATA: a dataset of the same test scenes with their terrain recorded.)
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from scenegym.dataset.reader import open_dataset
from scenegym.sensors import scene_terrain

RUN = "{kind}_s0_n600_p3000_b4_r2_v10_g1_frozen_h8"


def ratio(r: np.lib.npyio.NpzFile, pre: str, key: str, mask: np.ndarray, rows=None) -> float:
    num, den = r[f"{pre}/{key}/num"], r[f"{pre}/{key}/den"]
    if rows is not None:
        num, den = num[rows], den[rows]
    return float(num[mask].sum() / max(den[mask].sum(), 1e-12))


def summary(root: str, kind: str, sloped: np.ndarray) -> dict:
    run = os.path.join(root, RUN.format(kind=kind))
    r = np.load(os.path.join(run, "records_test.npz"))
    ev = json.load(open(os.path.join(run, "eval_test.json")))
    tp = r["tp_gt"]
    moving = r["gt_moving"][tp]
    out = {"ap": ev["ap"], "l2_3s": ev["l2_3s"], "box_orfp_3s": ev["box_orfp_3s"]}
    out["cv_l2_3s"] = ratio(r, "constant_velocity", "l2_3s", np.ones(len(tp), bool), tp)
    out["oracle_l2_3s"] = ratio(r, "oracle", "l2_3s", np.ones(len(r["gt_scene"]), bool))
    for name, on in (("level", ~sloped), ("sloped", sloped)):
        gt, m = on[r["gt_scene"]], on[r["gt_scene"][tp]]
        out[name] = {
            "tp_per_gt": float(m.sum() / gt.sum()),
            "l2_3s": ratio(r, "tp", "l2_3s", m),
            "l2_3s_moving": ratio(r, "tp", "l2_3s", m & moving),
            "cv_l2_3s": ratio(r, "constant_velocity", "l2_3s", m, tp),
        }
    return out


def main() -> None:
    ego, ground, test = sys.argv[1:4]
    ds = open_dataset(test)
    sloped = np.array([scene_terrain(ds.scene(i)) is not None for i in range(ds.n_scenes)])
    res = {"sloped_scenes": int(sloped.sum()), "scenes": int(len(sloped))}
    for kind in ("vanilla_t1_ldefault", "ellipse_t1_l10"):
        res[kind] = {"ego": summary(ego, kind, sloped), "ground": summary(ground, kind, sloped)}
    json.dump(res, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
