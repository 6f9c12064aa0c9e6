"""The main job: the whole scenegym pipeline on the embedded default.

1. generate a small urban dataset (Parquet shards + manifest),
2. pretrain a vanilla (MultiXNet) model, then train the second stage of a vanilla and of an
   ellipse-loss model on its frozen backbone and detector (as ``agents compare`` does: both
   models have the same detections and differ only in the trajectory head's loss),
3. evaluate both on the validation split (AP, l2, CtrORFP, BoxORFP at 0.8 recall, the
   vector-map compliance metrics) beside the constant-velocity and constant-turn-rate baselines
   from the true track on the same actors,
4. print the comparison table and write Rerun replays (.rrd) of a scene and of the predictions.

Every step is the project's own command line, so what runs here is what users run. Re-running
reuses finished steps (a complete dataset is left alone; a finished training run is kept).

Usage:
    python examples/pipeline.py [--out out/demo] [--scenes 12] [--pretrain-steps 600] [--steps 600]
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

MODELS = {"vanilla": ["--loss", "vanilla"], "ellipse": ["--loss", "ellipse", "--truncation", "1"]}
# (key in the evaluation JSON, label, scale): AP and ORFP are fractions there, shown in percent.
ROWS = [
    ("ap", "AP@0.5 [%]", 100.0),
    ("l2_avg", "l2 Avg [m]", 1.0),
    ("l2_3s", "l2 @3s [m]", 1.0),
    ("ctr_orfp_avg", "CtrORFP Avg [%]", 100.0),
    ("ctr_orfp_3s", "CtrORFP @3s [%]", 100.0),
    ("box_orfp_avg", "BoxORFP Avg [%]", 100.0),
    ("box_orfp_3s", "BoxORFP @3s [%]", 100.0),
    ("dac_3s", "DAC @3s [%]", 100.0),
    ("offroad_traj", "OffRoad traj [%]", 100.0),
    ("edge_dist_3s", "Edge dist @3s [m]", 1.0),
]
# The kinematic baselines from the true track, and constant velocity from the model's own
# detected box (the true velocity): the model's l2 against the last one is its prediction alone.
BASELINES = {
    "const. vel.": "constant_velocity",
    "const. turn": "constant_turn_rate",
    "cv from det.": "constant_velocity_from_detection",
}


def run(cmd: list[str]) -> None:
    """Run one pipeline step, echoing the command; stop the pipeline if it fails."""
    print(f"\n$ {shlex.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd)
    if proc.returncode != 0:
        sys.exit(f"pipeline: step failed with exit code {proc.returncode}: {shlex.join(cmd)}")
    print(f"  ({time.perf_counter() - t0:.1f} s)", flush=True)


def fmt(value: object, scale: float) -> str:
    return "n/a" if value is None else f"{float(value) * scale:.3f}"  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    parser.add_argument("--scenario", default="urban", help="scenario name (default urban)")
    parser.add_argument("--scenes", type=int, default=12, help="scenes to generate (default 12)")
    parser.add_argument(
        "--duration", type=float, default=20.0, help="scene length [s] (default 20)"
    )
    parser.add_argument(
        "--pretrain-steps",
        type=int,
        default=600,
        help="steps of the shared vanilla pretraining (default 600)",
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=600,
        help="second-stage steps (batch 8) per model on the frozen pretraining (default 600)",
    )
    parser.add_argument("--workers", type=int, default=2, help="generation workers (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="dataset and training seed (default 0)")
    args = parser.parse_args(argv)

    out = Path(args.out)
    data = out / "data"
    py = sys.executable
    t_start = time.perf_counter()
    run([py, "-m", "scenegym.cli", "generate", "--scenario", args.scenario, "--scenes",
         str(args.scenes), "--seed", str(args.seed), "--out", str(data), "--workers",
         str(args.workers), "--duration", str(args.duration)])  # fmt: skip
    run([py, "-m", "scenegym.cli", "info", str(data)])
    replays = [out / "scene0.rrd"]
    run([py, "-m", "scenegym.cli", "replay", str(data), "--scene", "0", "--out", str(replays[0])])

    results: dict[str, dict] = {}
    pretrain = out / "runs" / "pretrain"
    train_flags = ["--data", str(data), "--seed", str(args.seed), "--stride", "2", "--resume",
                   "--model.history-roi"]  # fmt: skip
    if not (pretrain / "DONE").exists():
        run([py, "-m", "agents.cli", "train", "--out", str(pretrain), "--steps",
             str(args.pretrain_steps), "--loss", "vanilla", *train_flags])  # fmt: skip
        (pretrain / "DONE").write_text("ok\n")
    for name, flags in MODELS.items():
        run_dir = out / "runs" / name
        if not (run_dir / "checkpoint.pt").exists() or not (run_dir / "DONE").exists():
            run([py, "-m", "agents.cli", "train", "--out", str(run_dir), "--steps",
                 str(args.steps), "--init", str(pretrain / "checkpoint.pt"), *train_flags,
                 "--freeze-first-stage", "--batch-size", "8", *flags])  # fmt: skip
            (run_dir / "DONE").write_text("ok\n")
        metrics_path = out / f"eval_{name}.json"
        rrd = out / f"predictions_{name}.rrd"
        run([py, "-m", "agents.cli", "evaluate", "--ckpt", str(run_dir), "--data", str(data),
             "--split", "val", "--out", str(metrics_path), "--rrd", str(rrd)])  # fmt: skip
        replays.append(rrd)
        results[name] = json.loads(metrics_path.read_text())

    print(
        "\nEllipse loss vs vanilla (validation split, true positives at 0.8 recall), beside the "
        "kinematic baselines from the true track on vanilla's true positives\n"
    )
    columns = dict(results)
    for label, key in BASELINES.items():
        columns[label] = results["vanilla"].get("baselines", {}).get(key, {})
    names = list(columns)
    print(f"| {'metric':<17} | " + " | ".join(f"{n:>11}" for n in names) + " |")
    print(f"|{'-' * 19}|" + "|".join("-" * 13 for _ in names) + "|")
    for key, label, scale in ROWS:
        cells = " | ".join(f"{fmt(columns[n].get(key), scale):>11}" for n in names)
        print(f"| {label:<17} | {cells} |")
    for n in results:
        if not results[n].get("reached_recall", True):
            print(f"note: {n} never reached 0.8 recall (max {results[n].get('max_recall')})")
    print(
        "\nPer class (the table above is on vehicles, as the paper's), each at its own 0.8 recall\n"
    )
    print("| model   | class      | AP [%]  | max recall [%] | actors | l2 @3s [m] | const. vel. |")
    print("|---------|------------|---------|----------------|--------|------------|-------------|")
    for n, r in results.items():
        for cls, m in (r.get("per_class") or {}).items():
            ap = fmt(m.get("ap"), 100.0) if m.get("num_gt") else "n/a"
            print(
                f"| {n:<7} | {cls:<10} | {ap:>7} | {fmt(m.get('max_recall'), 100.0):>14} | "
                f"{m.get('num_gt', 0):>6} | {fmt(m.get('l2_3s'), 1.0):>10} | "
                f"{fmt(m.get('constant_velocity_l2_3s'), 1.0):>11} |"
            )
    print("\nRerun replays (open with `rerun FILE`):")
    for path in replays:
        print(f"  {path}")
    print(f"\npipeline finished in {(time.perf_counter() - t_start) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
