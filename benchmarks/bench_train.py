"""Training-step speed of the default MultiXNet configuration on the CPU (or CUDA).

Variants, each timed in this run: fp32 contiguous (the baseline), fp32 channels_last, bf16
autocast + channels_last; and the loss kinds (vanilla, ellipse t=1, ellipse untruncated) at the
fastest layout. Inputs are random tensors of the training-sample shapes of the cpu preset
with a realistic number of actors. Prints a table; with ``--json`` the last
line is one JSON object with seconds per step and ratios against the baseline. Also reports the
minutes one default training (``TrainConfig().steps``) takes at the measured rate, and the cost
of the model's parts: the first-stage trajectory (MultiXNet's stage one, refined by the second)
and second-stage RoIs from the model's own detections, each switched off in a variant; and the
step of the second stage alone on a frozen first stage (``TrainConfig.freeze_first_stage``),
with and without the history RoI.

``--recall DATA`` also measures the time to 0.8 recall: it trains the default model on DATA's
train split and evaluates the validation split every ``--recall-every`` steps until the model
reaches 0.8 recall at IoU 0.5 (or ``--recall-steps``), printing steps, minutes and the l2@3s
beside the constant-velocity baseline at each check.

``--eval DATA --checkpoint CK`` also times one model's evaluation (``evaluate_model``) of the
first ``--eval-samples`` samples of DATA three ways: on its own (the baseline of that table),
through a ``FirstStageStore`` that another model of the comparison has filled with the first
stage's outputs only, and through one that also kept the decoded detections (the NMS), as
``agents compare`` now shares them.

    python benchmarks/bench_train.py [--batch-size 4] [--steps 5] [--device cpu] [--json]
    python benchmarks/bench_train.py --recall data/urban --recall-every 100 --recall-steps 1500
    python benchmarks/bench_train.py --eval data/urban_test --checkpoint runs/x/checkpoint.pt
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable

import torch

from agents.config import LossConfig, ModelConfig, TrainConfig
from agents.evaluate import evaluate_model, load_model
from agents.model import MultiXNet
from agents.train import CachedDataset, open_dataset, train
from scenegym.presets import get_preset


def make_batch(b: int, actors: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random tensors of the training-sample shapes, ``actors`` valid actors per sample."""
    cfg = ModelConfig()
    p = get_preset(cfg.preset)
    g = torch.Generator().manual_seed(seed)
    n_x, n_y = p.grid.shape
    a_max, t_f = 64, p.t_future
    boxes = torch.zeros(b, a_max, 5)
    boxes[..., 0] = torch.rand(b, a_max, generator=g) * 60 - 30
    boxes[..., 1] = torch.rand(b, a_max, generator=g) * 60 - 30
    boxes[..., 2], boxes[..., 3] = 4.5, 1.9
    boxes[..., 4] = torch.rand(b, a_max, generator=g) * 2 * math.pi - math.pi
    valid = torch.zeros(b, a_max, dtype=torch.bool)
    valid[:, :actors] = True
    future = boxes[:, :, None].repeat(1, 1, t_f, 1)
    future[..., 0] += torch.arange(1, t_f + 1) * 0.8
    drivable = (torch.rand(b, n_x, n_y, generator=g) < 0.5).float()
    return {
        "lidar": (torch.rand(b, cfg.lidar_channels, n_x, n_y, generator=g) < 0.02).float(),
        "map": (torch.rand(b, cfg.map_channels, n_x, n_y, generator=g) < 0.3).float(),
        "drivable": drivable,
        "gt_boxes": boxes,
        "gt_valid": valid,
        "gt_future": future,
        "gt_future_valid": valid[:, :, None].repeat(1, 1, t_f),
        "gt_inside": torch.ones(b, a_max, t_f),
    }


def time_steps(
    batch: dict,
    kind: str,
    truncation: str,
    channels_last: bool,
    bf16: bool,
    steps: int,
    device: str,
    model_cfg: ModelConfig | None = None,
) -> float:
    """Mean seconds per optimizer step (after one warm-up step)."""
    torch.manual_seed(0)
    loss = LossConfig(kind=kind, truncation=truncation)  # type: ignore[arg-type]
    model = MultiXNet(model_cfg or ModelConfig(), loss).to(device)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    batch = {k: v.to(device) for k, v in batch.items()}

    def step() -> None:
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=bf16):
            terms = model(batch)
        _optimize(opt, terms)

    return _mean_seconds(step, steps, device)


def _optimize(opt: torch.optim.Optimizer, terms: dict[str, torch.Tensor]) -> None:
    total = torch.stack([v.float() for v in terms.values()]).sum()
    opt.zero_grad(set_to_none=True)
    total.backward()
    opt.step()


def _mean_seconds(step: Callable[[], None], steps: int, device: str) -> float:
    """Mean seconds of ``step()`` over ``steps`` calls, after one warm-up call."""
    step()
    if device == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    if device == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - t0) / steps


def time_second_stage(
    batch: dict, kind: str, steps: int, device: str, model_cfg: ModelConfig | None = None
) -> float:
    """Mean seconds per step of the second stage alone on a frozen first stage (its outputs
    computed once, as ``agents.frozen.FirstStageCache`` keeps them): what a
    ``freeze_first_stage`` run (``agents compare``'s default) costs per step."""
    from agents.frozen import freeze_first_stage

    torch.manual_seed(0)
    model = MultiXNet(model_cfg or ModelConfig(), LossConfig(kind=kind)).to(device)  # type: ignore[arg-type]
    model.train()
    opt = torch.optim.AdamW(freeze_first_stage(model), lr=1e-3)
    batch = {k: v.to(device) for k, v in batch.items()}
    with torch.no_grad():
        feats, logits, codes, motion = model.first_stage(batch)
        dets = model.decode(logits, codes)
    head_batch = {k: v for k, v in batch.items() if k not in ("map",)}

    def step() -> None:
        _optimize(opt, model.second_stage_losses(head_batch, feats, motion, dets))

    return _mean_seconds(step, steps, device)


class _Stop(Exception):
    """Raised by the training callback at the next check."""


def time_to_recall(args: argparse.Namespace) -> dict:
    """Train the default model, evaluating the validation split every ``recall_every`` steps,
    until it reaches 0.8 recall; returns the checks and the first step that reached it."""
    train_set = CachedDataset(open_dataset(args.recall, "train", 2)).fill(progress=False)
    val = CachedDataset(open_dataset(args.recall, "val", 10))
    checks = []
    reached_at = None
    t_train = 0.0
    steps = args.recall_every
    while steps <= args.recall_steps:
        cfg = TrainConfig(
            data=args.recall,
            out=args.out,
            steps=args.recall_steps,
            resume=True,
            ckpt_every=args.recall_every,
            loss_config=LossConfig(kind="vanilla"),
            device=args.device,
            batch_size=args.batch_size,
        )
        stop = steps

        def halt(step: int, _terms: dict, stop: int = stop) -> None:
            if step >= stop:
                raise _Stop

        t0 = time.perf_counter()
        try:
            train(cfg, dataset=train_set, callback=halt, progress=False)
        except _Stop:
            pass
        t_train += time.perf_counter() - t0
        model, _ = load_model(f"{args.out}/checkpoint.pt", torch.device(args.device))
        res = evaluate_model(model, val, device=args.device, progress=False, oracle=False)
        cv = (res.get("baselines") or {}).get("constant_velocity", {}).get("l2_3s")
        checks.append(
            {
                "step": steps,
                "train_minutes": t_train / 60,
                "max_recall": res["max_recall"],
                "l2_3s": res["l2_3s"],
                "constant_velocity_l2_3s": cv,
            }
        )
        print(f"  step {steps}: max recall {res['max_recall']:.3f}, l2@3s {res['l2_3s']}, cv {cv}")
        if res["reached_recall"]:
            reached_at = steps
            break
        steps += args.recall_every
    return {"reached_at_step": reached_at, "checks": checks}


def time_evaluation(args: argparse.Namespace) -> dict:
    """Seconds of one evaluation of ``args.eval_samples`` samples: own first stage, a shared
    store keeping the first stage only, and one keeping the decoded detections too."""
    from torch.utils.data import Subset

    from agents.frozen import FirstStageStore

    data = CachedDataset(open_dataset(args.eval, "all", 10))
    subset = Subset(data, list(range(min(args.eval_samples, len(data)))))
    for i in range(len(subset)):
        subset[i]  # featurize once, outside the timings
    device = torch.device(args.device)
    model, _ = load_model(args.checkpoint, device)

    def run(first_stage: object) -> float:
        t0 = time.perf_counter()
        evaluate_model(model, subset, device=args.device, progress=False, first_stage=first_stage)
        return time.perf_counter() - t0

    own = run(None)
    store = FirstStageStore()
    run(store)  # another model of the comparison fills it
    features_only = run(lambda m, b: store(m, b))  # no ``decode``: the NMS runs again
    shared = run(store)
    return {
        "samples": len(subset),
        "seconds": {"own": own, "store_features_only": features_only, "store_with_nms": shared},
        "ratio_vs_own": {
            "store_features_only": features_only / own,
            "store_with_nms": shared / own,
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch-size", type=int, default=TrainConfig().batch_size)
    ap.add_argument("--actors", type=int, default=8, help="valid actors per sample")
    ap.add_argument("--steps", type=int, default=5, help="timed steps per variant")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    ap.add_argument("--recall", default=None, help="dataset directory: measure time to 0.8 recall")
    ap.add_argument("--recall-every", type=int, default=100, help="steps between evaluations")
    ap.add_argument("--recall-steps", type=int, default=1500, help="give up after this many")
    ap.add_argument("--out", default="runs/bench_recall", help="training directory (--recall)")
    ap.add_argument("--eval", default=None, help="dataset directory: time an evaluation")
    ap.add_argument("--checkpoint", default=None, help="the model evaluated (--eval)")
    ap.add_argument("--eval-samples", type=int, default=48, help="samples evaluated (--eval)")
    ap.add_argument("--eval-only", action="store_true", help="skip the training-step table")
    args = ap.parse_args()
    if args.eval and not args.checkpoint:
        ap.error("--eval needs --checkpoint (the model evaluated)")
    if args.eval_only:
        if not args.eval:
            ap.error("--eval-only needs --eval")
        only = time_evaluation(args)
        _print_evaluation(only)
        if args.json:
            print(json.dumps({"evaluation": only}))
        return
    batch = make_batch(args.batch_size, args.actors)
    variants = [
        ("fp32 contiguous, ellipse t=1 (baseline)", "ellipse", "1", False, False),
        ("fp32 channels_last, ellipse t=1", "ellipse", "1", True, False),
        ("bf16 autocast channels_last, ellipse t=1", "ellipse", "1", True, True),
        ("fp32 channels_last, vanilla", "vanilla", "1", True, False),
        ("fp32 channels_last, ellipse untruncated", "ellipse", "none", True, False),
        ("fp32 channels_last, point_dtr", "point_dtr", "1", True, False),
    ]
    rows = []
    for name, kind, trunc, cl, bf16 in variants:
        rows.append((name, time_steps(batch, kind, trunc, cl, bf16, args.steps, args.device)))
    parts = [
        ("channels_last ellipse, no first-stage trajectory", ModelConfig(first_stage_motion=False)),
        ("channels_last ellipse, ground-truth RoIs only", ModelConfig(roi_detections=0.0)),
    ]
    for name, mcfg in parts:
        sec = time_steps(batch, "ellipse", "1", True, False, args.steps, args.device, mcfg)
        rows.append((name, sec))
    for name, kind, mcfg in (
        ("second stage alone (frozen first stage), vanilla", "vanilla", None),
        ("second stage alone (frozen first stage), ellipse", "ellipse", None),
        ("second stage alone + history RoI, ellipse", "ellipse", ModelConfig(history_roi=True)),
    ):
        rows.append((name, time_second_stage(batch, kind, args.steps, args.device, mcfg)))
    base = rows[0][1]
    default_steps = TrainConfig().steps
    print(
        f"batch {args.batch_size}, {args.actors} actors/sample, {torch.get_num_threads()} threads, {args.device}"
    )
    print(f"{'variant':<44} {'s/step':>8} {'ratio':>7} {'min/train':>10}")
    for name, sec in rows:
        print(f"{name:<44} {sec:8.3f} {sec / base:7.2f} {sec * default_steps / 60:10.2f}")
    recall = time_to_recall(args) if args.recall else None
    ev = time_evaluation(args) if args.eval else None
    if ev is not None:
        _print_evaluation(ev)
    if args.json:
        print(
            json.dumps(
                {
                    "time_to_recall": recall,
                    "evaluation": ev,
                    "batch_size": args.batch_size,
                    "threads": torch.get_num_threads(),
                    "device": args.device,
                    "default_steps": default_steps,
                    "seconds_per_step": {n: s for n, s in rows},
                    "ratio_vs_baseline": {n: s / base for n, s in rows},
                    "minutes_per_default_training": {n: s * default_steps / 60 for n, s in rows},
                }
            )
        )


def _print_evaluation(ev: dict) -> None:
    print(f"evaluation of {ev['samples']} samples        seconds   ratio")
    own = ev["seconds"]["own"]
    for name, sec in ev["seconds"].items():
        print(f"  {name:<32} {sec:8.2f} {sec / own:7.2f}")


if __name__ == "__main__":
    main()
