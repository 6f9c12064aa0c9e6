"""Speed and memory of the ellipse loss: the local-window version against the dense reference.

Measured in one run:

* ``fast vs dense``: forward + backward of 16 actors x 30 waypoints at the paper grid
  (938 x 625 cells, 0.16 m), float32, truncation 1; the ratio of the dense time to the fast time
  (target >= 300x), for the CPU kernel and for the torch-op path that other devices use.
* ``fast``: forward + backward of 64 actors x 30 waypoints at both presets, float32 and
  bfloat16, truncated at 1 and untruncated: median time and peak memory (the largest total of
  live tensor bytes allocated inside the call, from the torch profiler's memory events; on CUDA
  the allocator's peak), for the CPU kernel (whose only allocations are O(N T) arrays) and for
  the torch-op path (O(N T window), in chunks).

Boxes are vehicle-sized (l in [3.5, 5.5] m, w in [1.6, 2.2] m) with random headings, spread
over the grid; the drivable mask is made of random 4 m blocks.

Usage::

    python benchmarks/bench_losses.py [--repeats 20] [--dense-repeats 2] [--json]
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import platform
import statistics
import time
from typing import Any

import torch

from agents.losses import ellipse_loss, ellipse_loss_dense
from agents.losses.ellipse import window_cells
from scenegym.geometry import Grid
from scenegym.presets import get_preset
from scenegym.progress import progress as progress_bar

#: The fast version on its torch-op backend, as used on GPUs.
ellipse_loss_torch = functools.partial(ellipse_loss, backend="torch")


def make_inputs(
    grid: Grid, n_actors: int, horizon: int, dtype: torch.dtype, seed: int = 0, device: str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Waypoints ``[N, T, 5]`` and a drivable mask ``[n_x, n_y]`` for the benchmark."""
    g = torch.Generator().manual_seed(seed)
    wp = torch.empty(n_actors, horizon, 5, dtype=torch.float64)
    wp[..., 0] = grid.x_min + (grid.x_max - grid.x_min) * (
        0.1 + 0.8 * torch.rand(n_actors, 1, generator=g)
    )
    wp[..., 1] = grid.y_min + (grid.y_max - grid.y_min) * (
        0.1 + 0.8 * torch.rand(n_actors, 1, generator=g)
    )
    heading = math.pi * (2 * torch.rand(n_actors, 1, generator=g) - 1)
    speed = 10.0 * torch.rand(n_actors, 1, generator=g)  # m/s
    t = 0.1 * torch.arange(1, horizon + 1)
    wp[..., 0] += speed * t * torch.cos(heading)
    wp[..., 1] += speed * t * torch.sin(heading)
    wp[..., 2] = 3.5 + 2.0 * torch.rand(n_actors, 1, generator=g)
    wp[..., 3] = 1.6 + 0.6 * torch.rand(n_actors, 1, generator=g)
    wp[..., 4] = heading + 0.05 * torch.randn(n_actors, horizon, generator=g)
    block = max(1, round(4.0 / grid.cell))
    coarse = torch.rand(grid.n_x // block + 1, grid.n_y // block + 1, generator=g) > 0.4
    mask = coarse.repeat_interleave(block, 0).repeat_interleave(block, 1)[: grid.n_x, : grid.n_y]
    return wp.to(device=device, dtype=dtype), mask.to(device=device, dtype=torch.float32)


def _step(fn, wp: torch.Tensor, mask: torch.Tensor, grid: Grid, truncation: float | None) -> None:
    w = wp.detach().requires_grad_(True)
    fn(w, mask, grid, truncation=truncation).sum().backward()
    if w.is_cuda:
        torch.cuda.synchronize()


def time_call(fn, wp, mask, grid, truncation, repeats: int, warmup: int = 2) -> float:
    """Median wall time [s] of forward + backward."""
    for _ in range(warmup):
        _step(fn, wp, mask, grid, truncation)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _step(fn, wp, mask, grid, truncation)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def peak_memory(fn, wp, mask, grid, truncation) -> int:
    """Peak bytes of live tensors allocated during one forward + backward."""
    if wp.is_cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
        _step(fn, wp, mask, grid, truncation)
        return int(torch.cuda.max_memory_allocated() - base)
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        _step(fn, wp, mask, grid, truncation)
    events = sorted(
        (e.start_ns(), e.nbytes())
        for e in prof.profiler.kineto_results.events()
        if e.name() == "[memory]"
    )
    live = peak = 0
    for _, nbytes in events:
        live += nbytes
        peak = max(peak, live)
    return int(peak)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=20, help="timed repeats of the fast version")
    parser.add_argument(
        "--dense-repeats", type=int, default=2, help="timed repeats of the dense one"
    )
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    parser.add_argument("--json", action="store_true", help="print a JSON object on the last line")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.dense_repeats < 1:
        parser.error("--repeats and --dense-repeats must be positive")

    paper = get_preset("paper").grid
    cpu = get_preset("cpu").grid
    rows: list[dict[str, Any]] = []
    configs = [("cpu", cpu), ("paper", paper)]
    jobs = [
        (name, grid, dtype, trunc)
        for name, grid in configs
        for dtype in (torch.float32, torch.bfloat16)
        for trunc in (1.0, None)
    ]
    bar = progress_bar(total=1 + len(jobs), desc="bench_losses", leave=False)

    wp, mask = make_inputs(paper, 16, 30, torch.float32, device=args.device)
    fast_t = time_call(ellipse_loss, wp, mask, paper, 1.0, args.repeats)
    torch_t = time_call(ellipse_loss_torch, wp, mask, paper, 1.0, max(3, args.repeats // 4))
    dense_t = time_call(ellipse_loss_dense, wp, mask, paper, 1.0, args.dense_repeats, warmup=0)
    with torch.no_grad():
        err = float(
            (ellipse_loss(wp, mask, paper) - ellipse_loss_dense(wp, mask, paper)).abs().max()
        )
    compare = {
        "grid": "paper",
        "actors": 16,
        "waypoints": 30,
        "dtype": "float32",
        "truncation": 1.0,
        "fast_ms": 1e3 * fast_t,
        "dense_ms": 1e3 * dense_t,
        "speedup": dense_t / fast_t,
        "fast_torch_path_ms": 1e3 * torch_t,
        "speedup_torch_path": dense_t / torch_t,
        "max_abs_diff": err,
        "window_cells": window_cells(wp, paper, truncation=1.0),
        "grid_cells": paper.n_x * paper.n_y,
    }
    bar.update()
    for name, grid, dtype, trunc in jobs:
        wp, mask = make_inputs(grid, 64, 30, dtype, device=args.device)
        reps = args.repeats if trunc is not None else max(3, args.repeats // 4)  # ~20x the cells
        t = time_call(ellipse_loss, wp, mask, grid, trunc, reps)
        mem = peak_memory(ellipse_loss, wp, mask, grid, trunc)
        t_torch = time_call(ellipse_loss_torch, wp, mask, grid, trunc, max(3, args.repeats // 4))
        mem_torch = peak_memory(ellipse_loss_torch, wp, mask, grid, trunc)
        rows.append(
            {
                "grid": name,
                "actors": 64,
                "waypoints": 30,
                "dtype": str(dtype).replace("torch.", ""),
                "truncation": trunc,
                "fast_ms": 1e3 * t,
                "peak_mib": mem / 2**20,
                "torch_path_ms": 1e3 * t_torch,
                "torch_path_peak_mib": mem_torch / 2**20,
                "window_cells": window_cells(wp, grid, truncation=trunc),
            }
        )
        bar.update()
    bar.close()

    print(
        f"ellipse loss, forward + backward, {args.device}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {platform.processor() or platform.machine()}"
    )
    print()
    print("fast vs dense (paper grid 938 x 625, 16 x 30 waypoints, float32, truncation 1)")
    print(
        f"  fast   {compare['fast_ms']:10.2f} ms   ({compare['window_cells']:.0f} cells/waypoint)"
    )
    print(f"  dense  {compare['dense_ms']:10.2f} ms   ({compare['grid_cells']} cells/waypoint)")
    print(f"  speedup {compare['speedup']:9.0f} x   (target >= 300 x), max |diff| {err:.2e}")
    print(
        f"  fast, torch-op path (as on GPU) {compare['fast_torch_path_ms']:.2f} ms: "
        f"{compare['speedup_torch_path']:.0f} x"
    )
    print()
    print("fast, 64 x 30 waypoints")
    print(
        f"  {'grid':6} {'dtype':9} {'trunc':6} {'time [ms]':>10} {'peak [MiB]':>11} "
        f"{'cells':>7} {'torch-path [ms]':>16} {'torch-path peak [MiB]':>22}"
    )
    for r in rows:
        trunc = "none" if r["truncation"] is None else f"{r['truncation']:g}"
        print(
            f"  {r['grid']:6} {r['dtype']:9} {trunc:6} {r['fast_ms']:10.2f} "
            f"{r['peak_mib']:11.1f} {r['window_cells']:7.0f} {r['torch_path_ms']:16.2f} "
            f"{r['torch_path_peak_mib']:22.1f}"
        )
    result = {
        "benchmark": "bench_losses",
        "device": args.device,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "compare": compare,
        "fast": rows,
    }
    if args.json:
        print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
