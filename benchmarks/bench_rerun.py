"""Rerun replay size and logging time for a 20 s scene at the cpu preset.

Targets (issue 7): a 20 s replay in <= 50 MB, logged in <= 2 s (10 ms per frame).

Variants, all on the same scene, in the same run:

- ``naive`` (baseline): one log call per actor for the boxes and futures (an entity per actor),
  every LiDAR return.
- ``batched-full``: ``log_scene`` (one batched Boxes3D / LineStrips3D per frame), every return.
- ``batched`` (the replay default): as above with the LiDAR thinned to one return per
  ``DEFAULT_LIDAR_VOXEL`` voxel.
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
import shapely

from scenegym.presets import get_preset
from scenegym.scene import MAP_LAYERS, MapLayers, Scene, Structures
from scenegym.viz import DEFAULT_LIDAR_VOXEL, log_scene, log_scene_static, new_recording
from scenegym.viz.log import CLASS_COLORS, SweepProjector, _boxes3d, _log_lidar
from scenegym.viz.recording import set_frame

TARGET_MB = 50.0
TARGET_S = 2.0


def synthetic_scene(seconds: float, seed: int = 0) -> Scene:
    """A hand-built grid of roads with traffic and the real sensor (when the world is absent)."""
    rng = np.random.default_rng(seed)
    roads = [shapely.box(-300, y - 7, 300, y + 7) for y in (-100, 0, 100)]
    roads += [shapely.box(x - 7, -300, x + 7, 300) for x in (-150, 0, 150)]
    drivable = shapely.union_all(roads)
    lines = [shapely.LineString([(-300, y), (300, y)]) for y in (-100, 0, 100)]
    lines += [shapely.LineString([(x, -300), (x, 300)]) for x in (-150, 0, 150)]
    layers = {name: shapely.GeometryCollection() for name in MAP_LAYERS}
    layers.update(
        drivable=drivable,
        lane_surfaces=drivable,
        lane_boundaries=drivable.boundary,
        markings=shapely.MultiLineString(lines),
        centerlines=shapely.MultiLineString(lines),
        sidewalks=shapely.difference(drivable.buffer(3.0), drivable),
    )
    n_s = 60
    sx = rng.uniform(-280, 280, n_s)
    sy = rng.choice([-50.0, 50.0, -150.0, 150.0], n_s) + rng.uniform(-20, 20, n_s)
    structures = Structures(
        np.stack([sx, sy, rng.uniform(8, 20, n_s), rng.uniform(8, 20, n_s), np.zeros(n_s)], 1),
        np.stack([np.zeros(n_s), rng.uniform(4, 15, n_s)], 1),
        np.full(n_s, 5, dtype=np.int64),
    )
    f = int(round(seconds / 0.1))
    a = 48
    t = np.arange(f) * 0.1
    boxes = np.full((f, a, 5), np.nan)
    for i in range(a):
        v = rng.uniform(5, 14) * rng.choice([-1, 1]) if i else 10.0
        lane = rng.choice([-3.5, 3.5]) if i else -3.5
        if i % 2 == 0:  # along x
            y0 = (0.0 if i < 16 else rng.choice([-100.0, 100.0])) + lane
            x0 = -150.0 if i == 0 else rng.uniform(-250, 250)
            boxes[:, i, 0], boxes[:, i, 1], boxes[:, i, 4] = x0 + v * t, y0, 0.0 if v > 0 else np.pi
        else:  # along y
            x0 = rng.choice([-150.0, 0.0, 150.0]) + lane
            y0 = rng.uniform(-250, 250)
            th = np.pi / 2 if v > 0 else -np.pi / 2
            boxes[:, i, 0], boxes[:, i, 1], boxes[:, i, 4] = x0, y0 + v * t, th
        boxes[:, i, 2:4] = (4.6, 1.9)
    valid = np.all(np.abs(boxes[..., :2]) < 300, axis=-1)
    valid[:, 0] = True
    boxes[~valid] = np.nan
    classes = rng.integers(0, 4, a).astype(np.int64)
    classes[0] = 0
    z = np.stack([np.zeros(a), np.where(classes >= 2, 3.2, 1.6)], 1)
    speeds = np.where(valid, 9.0, np.nan)
    scene_map = MapLayers(layers=layers, structures=structures)
    lidar_cfg = get_preset("cpu").lidar
    try:
        from scenegym.sensors import make_lidar_source

        source = make_lidar_source(scene_map, boxes, valid, z, classes, 0, lidar_cfg, seed)
    except ImportError:  # no sensor either: flat ground
        el = lidar_cfg.beam_angles()
        ground = np.where(el < -0.01, lidar_cfg.mount_height / np.sin(-np.minimum(el, -1e-3)), 0)
        rng_img = np.broadcast_to(ground[:, None], (el.size, lidar_cfg.n_azimuth)).copy()
        rng_img[rng_img > lidar_cfg.max_range] = 0

        def source(frame: int) -> tuple[np.ndarray, np.ndarray]:
            noise = np.random.default_rng((seed, frame)).normal(0, 0.02, rng_img.shape)
            r = np.where(rng_img > 0, rng_img + noise, 0).astype(np.float32)
            return r, np.full(r.shape, 80, np.uint8)

    return Scene(
        scenario="synthetic-grid",
        seed=seed,
        preset="cpu",
        map=scene_map,
        boxes=boxes,
        valid=valid,
        parked=np.zeros(a, bool),
        z=z,
        classes=classes,
        actor_ids=np.arange(a, dtype=np.int64),
        speeds=speeds,
        ego_index=0,
        lidar_source=source,
        beam_angles=lidar_cfg.beam_angles(),
        azimuths=lidar_cfg.azimuths(),
        sensor_offset=np.array([lidar_cfg.mount_x, 0.0, lidar_cfg.mount_height]),
    )


def load_scene(scenario: str, seconds: float, seed: int) -> tuple[Scene, str]:
    """A generated scene cut to ``seconds`` (or the synthetic one when the world is missing)."""
    try:
        import scenegym

        scene = scenegym.generate_scene(scenario, seed=seed, preset="cpu", duration_s=seconds)
        source = f"generate_scene({scenario!r}, seed={seed}, preset='cpu', duration_s={seconds})"
    except (ImportError, NotImplementedError) as exc:
        print(f"[bench_rerun] world unavailable ({exc}); using a synthetic scene", file=sys.stderr)
        return synthetic_scene(seconds, seed), "synthetic grid + sensors.make_lidar_source"
    f = int(round(seconds / scene.dt))
    if scene.n_frames < f:
        print(f"[bench_rerun] scene has {scene.n_frames} frames < {f}", file=sys.stderr)
        f = scene.n_frames
    return (
        dataclasses.replace(
            scene,
            boxes=scene.boxes[:f],
            valid=scene.valid[:f],
            speeds=scene.speeds[:f],
        ),
        source,
    )


def cached(scene: Scene) -> Scene:
    """The scene with its range images cast once, so that timing measures logging only."""
    from tqdm import tqdm

    sweeps = [scene.range_image(f) for f in tqdm(range(scene.n_frames), desc="casting LiDAR")]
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
        pts = SweepProjector.for_scene(scene)(*scene.range_image(f))
        _log_lidar(rec, pts, pose, color_by="height", lidar_voxel=None)
        stop = min(f + t_future + 1, scene.n_frames)
        for a in np.flatnonzero(scene.valid[f]):
            if a == scene.ego_index:
                continue
            aid = int(scene.actor_ids[a])
            rec.log(
                f"world/actors/gt/{aid}",
                _boxes3d(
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
    variants = ["naive", "batched-full", "batched", "batched-no-lidar"]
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
    d = results["batched"]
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
