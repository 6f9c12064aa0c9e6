"""Generate a small dataset, then iterate training batches from it with a torch DataLoader.

Usage::

    python examples/dataloader.py [--out /tmp/scenegym-demo] [--scenes 4] [--workers 2]

The same directory can be produced with::

    scenegym generate --scenario urban --scenes 4 --seed 0 --out /tmp/scenegym-demo --duration 8
"""

from __future__ import annotations

import argparse
import time

import torch

from scenegym.dataset import GenerateConfig, SceneDataset, generate_dataset


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="/tmp/scenegym-demo")
    p.add_argument("--scenario", default="urban")
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--duration", type=float, default=8.0, help="scene length [s]")
    p.add_argument("--workers", type=int, default=2, help="generation and DataLoader workers")
    p.add_argument("--batch", type=int, default=4)
    args = p.parse_args()

    # Idempotent: a complete directory is left alone, an interrupted one is completed.
    config = GenerateConfig(
        args.scenario, args.scenes, seed=0, scenes_per_shard=2, duration_s=args.duration
    )
    result = generate_dataset(args.out, config, workers=args.workers)
    print(f"{args.out}: {result.status}, {result.manifest['totals']['frames']} frames")

    train = SceneDataset(args.out, split="train", stride=2, val_fraction=0.25)
    val = SceneDataset(args.out, split="val", stride=5, val_fraction=0.25)
    print(f"train: {len(train)} samples of scenes {train.scenes}; val: {len(val)} of {val.scenes}")
    loader = torch.utils.data.DataLoader(
        train,
        batch_size=args.batch,
        shuffle=True,
        num_workers=args.workers,
        persistent_workers=args.workers > 0,
        generator=torch.Generator().manual_seed(0),
    )
    t0 = time.perf_counter()
    n = 0
    for i, batch in enumerate(loader):
        n += batch["lidar"].shape[0]
        if i == 0:
            for key, value in batch.items():
                print(f"  {key:<16} {str(value.dtype):<14} {tuple(value.shape)}")
            actors = int(batch["gt_valid"].sum())
            parked = int(batch["gt_parked"].sum())
            moving = batch["gt_future_valid"] & ~batch["gt_parked"][..., None]
            inside = float(batch["gt_inside"][moving].mean()) if moving.any() else float("nan")
            print(
                f"  first batch: {actors} actors ({parked} parked); {inside:.0%} of the moving "
                "actors' future boxes are in-road (I*)"
            )
    print(f"{n} samples in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
