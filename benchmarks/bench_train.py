"""Training-step speed of the default MultiXNet configuration on the CPU (or CUDA).

Variants, each timed in this run: fp32 contiguous (the baseline), fp32 channels_last, bf16
autocast + channels_last; and the loss kinds (vanilla, ellipse t=1, ellipse untruncated) at the
fastest layout. Inputs are random tensors of the training-sample shapes of the cpu preset
with a realistic number of actors. Prints a table; with ``--json`` the last
line is one JSON object with seconds per step and ratios against the baseline. Also reports the
minutes one default training (``TrainConfig().steps``) takes at the measured rate.

    python benchmarks/bench_train.py [--batch-size 4] [--steps 5] [--device cpu] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import torch

from agents.config import LossConfig, ModelConfig, TrainConfig
from agents.model import MultiXNet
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
) -> float:
    """Mean seconds per optimizer step (after one warm-up step)."""
    torch.manual_seed(0)
    model = MultiXNet(ModelConfig(), LossConfig(kind=kind, truncation=truncation)).to(device)  # type: ignore[arg-type]
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    batch = {k: v.to(device) for k, v in batch.items()}

    def step() -> None:
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=bf16):
            terms = model(batch)
        total = torch.stack([v.float() for v in terms.values()]).sum()
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()

    step()
    if device == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    if device == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - t0) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch-size", type=int, default=TrainConfig().batch_size)
    ap.add_argument("--actors", type=int, default=8, help="valid actors per sample")
    ap.add_argument("--steps", type=int, default=5, help="timed steps per variant")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--json", action="store_true", help="print one JSON object last")
    args = ap.parse_args()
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
    base = rows[0][1]
    default_steps = TrainConfig().steps
    print(
        f"batch {args.batch_size}, {args.actors} actors/sample, {torch.get_num_threads()} threads, {args.device}"
    )
    print(f"{'variant':<44} {'s/step':>8} {'ratio':>7} {'min/train':>10}")
    for name, sec in rows:
        print(f"{name:<44} {sec:8.3f} {sec / base:7.2f} {sec * default_steps / 60:10.2f}")
    if args.json:
        print(
            json.dumps(
                {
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


if __name__ == "__main__":
    main()
