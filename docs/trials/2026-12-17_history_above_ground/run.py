"""Trial (run as `PYTHONPATH=. .venv/bin/python run.py SKIP WORK` from the repository root, data
under /work/data5 as in the 2026-12-17 tables): the second stage's history window above the ground's height bin (history_skip_bins=1)
against today's (any height), everything else as the default comparison, seed 0: its own
pretraining, vanilla and ellipse (lambda 10, the selected one) heads, test split."""

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

import agents.compare as C

skip = int(sys.argv[1])
work = sys.argv[2]
C.COMPARE_MODEL = dataclasses.replace(C.COMPARE_MODEL, history_skip_bins=skip)
cfg = C.CompareConfig(
    data="/work/data5/urban",
    test_data="/work/data5/urban_test",
    seeds=1,
    out=work,
    work=work + "/runs",
)
runner = C._Runner(cfg)
t0 = time.time()
out = {}


def split(path):
    r = np.load(path)
    mv = r["gt_moving"]
    tpm = mv[r["tp_gt"]]
    row = {}
    for nm, mask in (("moving", tpm), ("static", ~tpm)):
        row[f"tp_l2_3s_{nm}"] = r["tp/l2_3s/num"][mask].sum() / r["tp/l2_3s/den"][mask].sum()
    for pref in ("oracle", "constant_velocity"):
        for nm, mask in (("all", np.ones_like(mv)), ("moving", mv)):
            row[f"{pref}_l2_3s_{nm}"] = (
                r[f"{pref}/l2_3s/num"][mask].sum() / r[f"{pref}/l2_3s/den"][mask].sum()
            )
    return {k: float(v) for k, v in row.items()}


for kind, lam in (("vanilla", None), ("ellipse", 10.0)):
    res = runner.run(kind, "1", lam, 0, "test")
    tcfg = runner.train_config(kind, "1", lam, 0)
    row = {k: res.get(k) for k in ("l2_3s", "l2_avg", "box_orfp_3s", "ctr_orfp_3s", "ap")}
    row.update(split(Path(tcfg.out) / "records_test.npz"))
    out[kind] = row
    print(kind, json.dumps(row), flush=True)
print("seconds", time.time() - t0)
json.dump(out, open(work + "/summary.json", "w"), indent=1)
