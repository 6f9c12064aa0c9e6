"""Rerun replay size and logging time for a 20 s scene at the cpu preset.

Targets: a 20 s replay in <= 50 MB, logged in <= 2 s (10 ms per frame).

Variants, all on the same scene, in the same run:

- ``naive`` (baseline): one log call per actor for the boxes and futures (an entity per actor),
  every LiDAR return.
- ``batched-full``: ``log_scene`` (one batched Boxes3D / LineStrips3D per frame), every return.
- ``batched`` (``scenegym replay --no-bev``): as above with the LiDAR thinned to one return per
  ``DEFAULT_LIDAR_VOXEL`` voxel.
- ``batched-bev`` (the replay default): as ``batched`` plus the BEV inputs of every 2nd frame
  (featurized, PNG-encoded) with the ground truth drawn over them.
- ``batched-bev-all``: the BEV of every frame.
- ``batched-no-lidar``: map, SDV, boxes and futures only.

The LiDAR range images are cast once before timing (the sensor is not what is measured); the
timed part includes turning range images into points, as a replay of a stored scene does.

Usage: ``python benchmarks/bench_rerun.py [--seconds 20] [--scenario urban] [--json]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

from scenegym.presets import get_preset
from scenegym.progress import progress as progress_bar
from scenegym.scene import Scene
from scenegym.viz import DEFAULT_LIDAR_VOXEL, log_scene, log_scene_static, new_recording
from scenegym.viz.palette import CLASS_COLORS
from scenegym.viz.points import log_lidar
from scenegym.viz.recording import set_frame
from scenegym.viz.shapes import boxes3d
from scenegym.world import generate_scene

TARGET_MB = 50.0
TARGET_S = 2.0


def load_scene(scenario: str, seconds: float, seed: int) -> tuple[Scene, str]:
    """A generated scene of ``seconds`` at the cpu preset, and how it was made."""
    scene = generate_scene(scenario, seed=seed, preset="cpu", duration_s=seconds)
    source = f"generate_scene({scenario!r}, seed={seed}, preset='cpu', duration_s={seconds})"
    return scene, source


def cached(scene: Scene) -> Scene:
    """The scene with its range images cast once, so that timing measures logging only."""
    sweeps = [
        scene.range_image(f) for f in progress_bar(range(scene.n_frames), desc="casting LiDAR")
    ]
    return dataclasses.replace(scene, lidar_source=lambda frame: sweeps[frame])


def log_naive(rec: rr.RecordingStream, scene: Scene, t_future: int) -> None:
    """Baseline: the same content as ``log_scene(lidar_voxel=None)``, one log call per actor."""
    log_scene_static(rec, scene)
    for f in range(scene.n_frames):
        set_frame(rec, f, scene.dt)
        pose = scene.ego_pose(f)
        rec.log(
            "world/ego",
            rr.Transform3D(
                translation=[pose[0], pose[1], 0.0],
                rotation_axis_angle=rr.RotationAxisAngle(axis=[0, 0, 1], radians=pose[2]),
            ),
        )
        log_lidar(rec, scene.lidar(f), pose, color_by="height", lidar_voxel=None)
        stop = min(f + t_future + 1, scene.n_frames)
        for a in np.flatnonzero(scene.valid[f]):
            if a == scene.ego_index:
                continue
            aid = int(scene.actor_ids[a])
            rec.log(
                f"world/actors/gt/{aid}",
                boxes3d(
                    scene.boxes[f, a : a + 1],
                    scene.z[a : a + 1],
                    colors=[CLASS_COLORS[int(scene.classes[a])]],
                    labels=[str(aid)],
                ),
            )
            run = int(np.cumprod(scene.valid[f:stop, a]).sum())
            if run >= 2:
                c = scene.boxes[f : f + run, a, :2]
                rec.log(
                    f"world/actors/gt_future/{aid}",
                    rr.LineStrips3D([np.c_[c, np.full(run, 0.1)]]),
                )


def run_variant(name: str, scene: Scene, out: Path, t_future: int) -> dict[str, float]:
    start = time.perf_counter()
    with new_recording("bench-rerun", out) as rec:
        if name == "naive":
            log_naive(rec, scene, t_future)
        elif name == "batched-full":
            log_scene(rec, scene, lidar_voxel=None)
        elif name == "batched":
            log_scene(rec, scene, lidar_voxel=DEFAULT_LIDAR_VOXEL)
        elif name == "batched-bev":
            log_scene(rec, scene, lidar_voxel=DEFAULT_LIDAR_VOXEL, with_bev=True, bev_every=2)
        elif name == "batched-bev-all":
            log_scene(rec, scene, lidar_voxel=DEFAULT_LIDAR_VOXEL, with_bev=True)
        elif name == "batched-no-lidar":
            log_scene(rec, scene, with_lidar=False)
        else:
            raise ValueError(f"unknown variant {name!r}")
    seconds = time.perf_counter() - start
    size_mb = out.stat().st_size / 1e6
    scene_s = scene.n_frames * scene.dt
    return {
        "file_mb": size_mb,
        "mb_per_scene_s": size_mb / scene_s,
        "log_s": seconds,
        "ms_per_frame": 1e3 * seconds / scene.n_frames,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="urban")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, default=20.0, help="scene length [s]")
    p.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    args = p.parse_args(argv)

    scene, source = load_scene(args.scenario, args.seconds, args.seed)
    scene = cached(scene)
    t_future = get_preset("cpu").t_future
    pts = [scene.lidar(f).shape[0] for f in range(0, scene.n_frames, 10)]
    variants = [
        "naive",
        "batched-full",
        "batched",
        "batched-bev",
        "batched-bev-all",
        "batched-no-lidar",
    ]
    results: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in variants:
            results[name] = run_variant(name, scene, Path(tmp) / f"{name}.rrd", t_future)
    base = results["naive"]
    for r in results.values():
        r["time_ratio_vs_naive"] = r["log_s"] / base["log_s"]
        r["size_ratio_vs_naive"] = r["file_mb"] / base["file_mb"]

    scene_s = scene.n_frames * scene.dt
    print(f"scene: {source}, {scene.n_frames} frames ({scene_s:.1f} s), {scene.n_actors} actors,")
    print(f"       ~{int(np.mean(pts))} LiDAR returns per sweep; voxel {DEFAULT_LIDAR_VOXEL} m")
    header = f"{'variant':<18}{'MB':>8}{'MB/s':>8}{'log s':>8}{'ms/frame':>10}{'t/naive':>9}"
    print(header + f"{'MB/naive':>10}")
    for name, r in results.items():
        print(
            f"{name:<18}{r['file_mb']:>8.1f}{r['mb_per_scene_s']:>8.2f}{r['log_s']:>8.2f}"
            f"{r['ms_per_frame']:>10.2f}{r['time_ratio_vs_naive']:>9.2f}"
            f"{r['size_ratio_vs_naive']:>10.2f}"
        )
    d = results["batched-bev"]
    scale = 20.0 / scene_s
    ok_mb = d["file_mb"] * scale <= TARGET_MB
    ok_s = d["log_s"] * scale <= TARGET_S
    print(
        f"default replay scaled to 20 s: {d['file_mb'] * scale:.1f} MB (target <= {TARGET_MB}: "
        f"{'ok' if ok_mb else 'MISSED'}), {d['log_s'] * scale:.2f} s (target <= {TARGET_S}: "
        f"{'ok' if ok_s else 'MISSED'})"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "bench": "rerun",
                    "scene": source,
                    "frames": scene.n_frames,
                    "actors": scene.n_actors,
                    "lidar_points_per_sweep": float(np.mean(pts)),
                    "lidar_voxel_m": DEFAULT_LIDAR_VOXEL,
                    "baseline": "naive",
                    "variants": {
                        k: {m: round(v, 4) for m, v in r.items()} for k, r in results.items()
                    },
                    "target_mb": TARGET_MB,
                    "target_s": TARGET_S,
                    "meets_mb": bool(ok_mb),
                    "meets_s": bool(ok_s),
                }
            )
        )
    return 0 if math.isfinite(d["log_s"]) else 1


if __name__ == "__main__":
    sys.exit(main())
