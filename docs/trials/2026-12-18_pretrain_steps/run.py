"""Trial (run as `PYTHONPATH=. .venv/bin/python run.py STEPS` from the repository root, data under
/work/data8 as in the 2026-12-18 tables): the shared pretraining at STEPS steps, then the vanilla
head (600 steps on the frozen first stage), seed 0, evaluated on the validation and test splits
at 0.8 recall, everything else as the default comparison. The 1500-step side is seed 0 of the
2026-12-17 three-seed tables (its runs, same code and data)."""

import json
import sys
import time

from agents.compare import CompareConfig, _Runner

steps = int(sys.argv[1])
cfg = CompareConfig(
    data="/work/data8/mixed",
    test_data="/work/data8/mixed_test",
    work=f"/work/exp/s31/runs_p{steps}",
    seeds=1,
    pretrain_steps=steps,
)
runner = _Runner(cfg)
t0 = time.time()
runner.pretrain(0)
print("pretrain", round(time.time() - t0), "s", flush=True)
keys = ["ap", "max_recall", "reached_recall", "l2_avg", "l2_3s", "box_orfp_3s", "ctr_orfp_3s"]
for split in ("val", "test"):
    res = runner.run("vanilla", "1", None, 0, split)
    print(split, json.dumps({k: res.get(k) for k in keys}), flush=True)
