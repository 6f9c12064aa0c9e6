"""Speed of the rotated IoU and NMS (the first stage's decoding, the detection matching).

Each compiled kernel (:mod:`scenegym.iou_kernels`) is timed against its plain reference in the
same run, on the sizes a cpu-preset frame produces: NMS of ``--candidates`` boxes clustered
around ``--objects`` cars (neighbouring cells of one object decode to near-duplicate boxes;
``pre_nms_top_k`` is 300), stopping at ``max_detections`` (64); and the IoU matrix of 64
detections against 40 ground-truth boxes (``match_detections``). The references: shapely polygon
intersections, one pair at a time (``nms_rotated_reference``), and the vectorised numpy
IoU the project used before (kept here as the baseline). Prints a table; with
``--json`` the last line is one JSON object with milliseconds and ratios.

    python benchmarks/bench_detect.py [--candidates 300] [--objects 40] [--repeats 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from agents.model.rotated import nms_rotated, nms_rotated_reference
from scenegym.geometry import box_corners, box_iou_rotated


def clustered_boxes(candidates: int, objects: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """``[N, 5]`` car-sized boxes around ``objects`` centres (0.6 m, 0.1 rad spread) and scores."""
    g = torch.Generator().manual_seed(seed)
    centres = torch.rand(objects, 2, generator=g) * 80 - 40
    idx = torch.randint(0, objects, (candidates,), generator=g)
    xy = centres[idx] + 0.6 * torch.randn(candidates, 2, generator=g)
    lw = torch.tensor([4.5, 1.9]) + 0.2 * torch.randn(candidates, 2, generator=g)
    theta = 0.1 * torch.randn(candidates, 1, generator=g)
    return torch.cat([xy, lw, theta], 1), torch.rand(candidates, generator=g)


def _numpy_pair_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The previous vectorised IoU of aligned pairs (corners in, 24 candidates per pair)."""

    def cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    def inside(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
        edges = np.roll(poly, -1, axis=1) - poly
        rel = points[:, :, None, :] - poly[:, None, :, :]
        return (cross(edges[:, None], rel) >= -1e-9).all(axis=-1)

    ca, cb = box_corners(a), box_corners(b)
    p = ca.shape[0]
    ea, eb = np.roll(ca, -1, axis=1) - ca, np.roll(cb, -1, axis=1) - cb
    r, s = ea[:, :, None, :], eb[:, None, :, :]
    qp = cb[:, None, :, :] - ca[:, :, None, :]
    denom = cross(r, s)
    parallel = np.abs(denom) <= 1e-12
    safe = np.where(parallel, 1.0, denom)
    t, u = cross(qp, s) / safe, cross(qp, r) / safe
    ok = ~parallel & (t >= -1e-9) & (t <= 1 + 1e-9) & (u >= -1e-9) & (u <= 1 + 1e-9)
    pts = np.concatenate([ca, cb, (ca[:, :, None] + t[..., None] * r).reshape(p, 16, 2)], 1)
    keep = np.concatenate([inside(ca, cb), inside(cb, ca), ok.reshape(p, 16)], axis=1)
    count = keep.sum(axis=1)
    centre = (pts * keep[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    rel = pts - centre[:, None, :]
    angle = np.where(keep, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=1, kind="stable")
    rel = np.take_along_axis(rel, order[..., None], axis=1)
    kept = np.take_along_axis(keep, order, axis=1)
    rel = np.where(kept[..., None], rel, rel[:, :1, :])
    inter = np.where(count >= 3, np.abs(0.5 * cross(rel, np.roll(rel, -1, axis=1)).sum(1)), 0.0)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    return inter / union


def numpy_iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The previous IoU matrix: the pairs whose circumscribed circles meet, vectorised."""
    out = np.zeros((len(a), len(b)))
    ra, rb = 0.5 * np.hypot(a[:, 2], a[:, 3]), 0.5 * np.hypot(b[:, 2], b[:, 3])
    dist = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    ia, ib = np.nonzero(dist <= ra[:, None] + rb[None, :] + 1e-9)
    if ia.size:
        out[ia, ib] = _numpy_pair_iou(a[ia], b[ib])
    return np.clip(out, 0.0, 1.0)


def numpy_nms(boxes: torch.Tensor, scores: torch.Tensor, threshold: float) -> torch.Tensor:
    """The previous NMS: every near pair's IoU at once, then the greedy pass."""
    order = scores.argsort(descending=True, stable=True)
    b = boxes[order].double().numpy()
    radius = 0.5 * np.hypot(b[:, 2], b[:, 3])
    dist = np.hypot(b[:, None, 0] - b[None, :, 0], b[:, None, 1] - b[None, :, 1])
    ii, jj = np.nonzero(np.triu(dist < radius[:, None] + radius[None, :], 1))
    over = np.zeros((len(b), len(b)), dtype=bool)
    over[ii, jj] = _numpy_pair_iou(b[ii], b[jj]) > threshold
    keep = np.ones(len(b), dtype=bool)
    for i in range(len(b)):
        if keep[i]:
            keep[i + 1 :] &= ~over[i, i + 1 :]
    return order[torch.from_numpy(keep)]


def time_call(fn: Callable[[], Any], repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--candidates", type=int, default=300, help="NMS input boxes")
    parser.add_argument("--objects", type=int, default=40, help="cars they cluster around")
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per variant")
    parser.add_argument("--json", action="store_true", help="print a JSON object on the last line")
    args = parser.parse_args(argv)
    if args.candidates < 1 or args.objects < 1 or args.repeats < 1:
        parser.error("--candidates, --objects and --repeats must be positive")

    boxes, scores = clustered_boxes(args.candidates, args.objects)
    threshold, max_keep = 0.2, 64
    kept = nms_rotated(boxes, scores, threshold, max_keep=max_keep)
    reference = nms_rotated_reference(boxes, scores, threshold)[:max_keep]
    previous = numpy_nms(boxes, scores, threshold)[:max_keep]
    if kept.tolist() != reference.tolist() or previous.tolist() != reference.tolist():
        raise SystemExit("bench_detect: the NMS variants disagree")
    reps_ref = max(1, args.repeats // 10)
    nms = {
        "compiled": time_call(
            lambda: nms_rotated(boxes, scores, threshold, max_keep), args.repeats
        ),
        "numpy_all_pairs": time_call(lambda: numpy_nms(boxes, scores, threshold), args.repeats),
        "shapely_reference": time_call(
            lambda: nms_rotated_reference(boxes, scores, threshold), reps_ref
        ),
    }
    dets = boxes[kept].double().numpy()
    n_gt = min(args.objects, len(kept))
    gt, _ = clustered_boxes(n_gt, n_gt, seed=1)
    gt[:, :2] = boxes[kept[:n_gt], :2] + 0.3  # near the detections, as matched ones are
    gt_np = gt.double().numpy()
    iou = {
        "compiled": time_call(lambda: box_iou_rotated(dets, gt_np), args.repeats),
        "numpy_near_pairs": time_call(lambda: numpy_iou_matrix(dets, gt_np), args.repeats),
    }
    diff = float(np.abs(box_iou_rotated(dets, gt_np) - numpy_iou_matrix(dets, gt_np)).max())
    result = {
        "machine": platform.processor() or platform.machine(),
        "candidates": args.candidates,
        "kept": len(kept),
        "nms_ms": {k: 1e3 * v for k, v in nms.items()},
        "nms_speedup_vs_numpy": nms["numpy_all_pairs"] / nms["compiled"],
        "nms_speedup_vs_reference": nms["shapely_reference"] / nms["compiled"],
        "iou_matrix": [len(dets), len(gt_np)],
        "iou_ms": {k: 1e3 * v for k, v in iou.items()},
        "iou_speedup_vs_numpy": iou["numpy_near_pairs"] / iou["compiled"],
        "iou_max_abs_diff": diff,
    }
    print(f"rotated NMS and IoU, {result['machine']}, {torch.get_num_threads()} torch threads")
    print(
        f"NMS of {args.candidates} clustered boxes (IoU 0.2, at most {max_keep} kept: {len(kept)})"
    )
    for name, ms in result["nms_ms"].items():
        print(f"  {name:18s} {ms:9.3f} ms  {nms[name] / nms['compiled']:7.1f} x compiled")
    print(f"IoU matrix {len(dets)} x {len(gt_np)} (max |diff| {diff:.1e})")
    for name, ms in result["iou_ms"].items():
        print(f"  {name:18s} {ms:9.3f} ms  {iou[name] / iou['compiled']:7.1f} x compiled")
    if args.json:
        print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
