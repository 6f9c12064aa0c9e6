"""Dataset throughput: generation frames/s per worker, bytes per frame, loader vs training step.

Measures, at one preset (default cpu):

1. End-to-end generation on one worker (one process): world (map + traffic), LiDAR casting,
   Parquet encoding and the atomic write, per frame; frames/s is compared with the target of
   50 frames/s per core.
2. Bytes per frame on disk (frames + maps shards) and the projected size of a 40-scene demo
   dataset of the same scene length (target: under 500 MB).
3. ``SceneDataset`` + ``DataLoader`` samples/s in one process, compared with the samples/s a
   training step consumes (forward + backward + optimizer step of ``agents.model.MultiXNet`` on a
   collated batch, or of a small conv net if agents is not installed). Target: loader >= 2x.

Usage::

    python benchmarks/bench_dataset.py [--scenes 2] [--duration 20] [--json]

Prints a table; with ``--json`` the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def bench_generation(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    from scenegym.dataset import GenerateConfig, open_dataset, write_shard
    from scenegym.dataset.manifest import MANIFEST_NAME, dumps, write_atomic
    from scenegym.dataset.writer import _build_manifest

    config = GenerateConfig(
        args.scenario, args.scenes, args.seed, args.preset, args.scenes, args.duration
    )
    # Warm up numba/JIT caches and imports on a short scene outside the timed region.
    warm = GenerateConfig(args.scenario, 1, args.seed + 1, args.preset, 1, 4.0)
    write_shard(out / "warmup", warm, 0)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    write_shard(out / "ds", config, 0, timings)
    total = time.perf_counter() - t0
    write_atomic(out / "ds" / MANIFEST_NAME, dumps(_build_manifest(out / "ds", config)))
    summary = open_dataset(out / "ds").summary()
    frames = summary["frames"]
    per_frame = frames / args.scenes
    return {
        "frames": frames,
        "seconds": total,
        "frames_per_s_per_worker": frames / total,
        "world_ms_per_frame": 1e3 * timings.get("world", 0.0) / frames,
        "lidar_ms_per_frame": 1e3 * timings.get("lidar", 0.0) / frames,
        "encode_ms_per_frame": 1e3 * timings.get("encode", 0.0) / frames,
        "write_ms_per_frame": 1e3 * timings.get("write", 0.0) / frames,
        "bytes_per_frame": summary["bytes_per_frame"],
        "demo_40_scenes_mb": 40 * per_frame * summary["bytes_per_frame"] / 1e6,
    }


def _train_step_model(preset: str) -> tuple[Any, str]:
    import torch

    try:
        from agents.config import ModelConfig
        from agents.model import MultiXNet

        return MultiXNet(ModelConfig(preset=preset)), "agents.model.MultiXNet"
    except ImportError:
        from scenegym.bev import BEV_MAP_LAYERS
        from scenegym.presets import get_preset

        p = get_preset(preset)
        c = p.n_z * p.t_history + len(BEV_MAP_LAYERS)

        class SmallNet(torch.nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.net = torch.nn.Sequential(
                    torch.nn.Conv2d(c, 32, 3, 2, 1),
                    torch.nn.ReLU(),
                    torch.nn.Conv2d(32, 64, 3, 2, 1),
                    torch.nn.ReLU(),
                    torch.nn.Conv2d(64, 8, 1),
                )

            def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
                x = torch.cat([batch["lidar"], batch["map"]], dim=1)
                return {"loss": self.net(x).square().mean()}

        return SmallNet(), "small conv net (agents not installed)"


def bench_loader(args: argparse.Namespace, root: Path) -> dict[str, Any]:
    import torch

    from scenegym.dataset import SceneDataset

    ds = SceneDataset(root, split="all", stride=1)
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=args.batch,
        shuffle=True,
        num_workers=0,
        generator=torch.Generator().manual_seed(0),
    )
    it = iter(loader)
    batch = next(it)  # warm-up (first decode, numba)
    n, t0 = 0, time.perf_counter()
    for _ in range(args.loader_batches):
        try:
            b = next(it)
        except StopIteration:
            it = iter(loader)
            b = next(it)
        n += b["lidar"].shape[0]
    loader_sps = n / (time.perf_counter() - t0)

    model, name = _train_step_model(args.preset)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step() -> None:
        losses = model(batch)
        loss = sum(v for v in losses.values())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(args.train_steps):
        step()
    train_sps = args.batch * args.train_steps / (time.perf_counter() - t0)
    return {
        "loader_samples_per_s": loader_sps,
        "train_samples_per_s": train_sps,
        "loader_over_train": loader_sps / train_sps,
        "train_model": name,
        "batch": args.batch,
        "torch_threads": torch.get_num_threads(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="urban")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--scenes", type=int, default=2)
    p.add_argument("--duration", type=float, default=20.0, help="scene length [s]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--loader-batches", type=int, default=10)
    p.add_argument("--train-steps", type=int, default=3)
    p.add_argument(
        "--dataset", default=None, help="measure the loader on this existing dataset directory"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        gen = bench_generation(args, Path(tmp))
        load = bench_loader(args, Path(args.dataset) if args.dataset else Path(tmp) / "ds")
    target_fps, target_mb = 50.0, 500.0
    rows = [
        ("generation: frames/s per worker", f"{gen['frames_per_s_per_worker']:.1f}"),
        ("  vs target 50 frames/s per core", f"{gen['frames_per_s_per_worker'] / target_fps:.2f}x"),
        ("  world [ms/frame]", f"{gen['world_ms_per_frame']:.2f}"),
        ("  LiDAR [ms/frame]", f"{gen['lidar_ms_per_frame']:.2f}"),
        ("  encode [ms/frame]", f"{gen['encode_ms_per_frame']:.2f}"),
        ("  write [ms/frame]", f"{gen['write_ms_per_frame']:.2f}"),
        ("bytes per frame", f"{gen['bytes_per_frame']:.0f}"),
        ("40-scene demo [MB]", f"{gen['demo_40_scenes_mb']:.0f} (target < {target_mb:.0f})"),
        ("loader samples/s (1 process)", f"{load['loader_samples_per_s']:.1f}"),
        (f"train step samples/s ({load['train_model']})", f"{load['train_samples_per_s']:.2f}"),
        ("  loader / train step", f"{load['loader_over_train']:.1f}x (target >= 2)"),
    ]
    width = max(len(k) for k, _ in rows)
    print(
        f"bench_dataset: {args.scenes} x {args.duration:g} s {args.scenario} scenes, "
        f"preset {args.preset}, {os.cpu_count()} CPUs"
    )
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    result = {
        "scenario": args.scenario,
        "preset": args.preset,
        **gen,
        **load,
        "fps_over_target": gen["frames_per_s_per_worker"] / target_fps,
        "demo_under_target": gen["demo_40_scenes_mb"] < target_mb,
    }
    if args.json:
        print(
            json.dumps(
                {k: (float(v) if isinstance(v, np.floating) else v) for k, v in result.items()}
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
