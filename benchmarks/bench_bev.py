"""BEV benchmarks: exact rasterization and per-sample featurization, both presets.

- ``run_raster_bench()``: our exact rasterizer (``scenegym.raster.rasterize``) against
  ``cv2.fillPoly`` alone (the same rings, 8 sub-pixel bits; not exact: its mismatching cells
  are counted) and ``shapely.contains_xy`` on every cell centre (prepared geometry; the exact
  reference), per map layer and summed over the layers of one sample.
- ``run_featurize_bench()``: ``featurize`` per sample with the sweeps' point clouds already
  computed (``sweeps=``), its parts, and the total including ``scene.lidar`` for every sweep.

The map is ``scenegym.generate_scene("urban", seed=0, preset=...)`` where the world generator
is available, else a synthetic city (blocks, curved ring road, lanes, parking, sidewalks) with
the LiDAR of ``scenegym.sensors.make_lidar_source``. Both functions return plain dicts; the
sensors benchmark (``benchmarks/bench_sensor.py``) imports them.

Usage: ``python benchmarks/bench_bev.py [--quick] [--json]`` (``--json``: one JSON object on the
last line).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Point

from scenegym.bev import (
    BEV_MAP_LAYERS,
    default_half_width,
    drivable_mask,
    featurize,
    map_raster,
    prepared_layer,
    voxelize_history,
    voxelize_history_indices,
)
from scenegym.presets import get_preset
from scenegym.progress import progress as progress_bar
from scenegym.raster import RasterGeometry, cell_centres_world, rasterize
from scenegym.scene import MapLayers, Scene, Structures

__all__ = ["run_raster_bench", "run_featurize_bench", "synthetic_city_scene"]

RASTER_LAYERS: tuple[str, ...] = ("drivable", *BEV_MAP_LAYERS)


def synthetic_city_scene(preset: str, n_frames: int = 12, seed: int = 0) -> Scene:
    """A synthetic urban scene: a 5 x 5 block grid with a curved ring road, 2 lanes per
    direction, junctions, parking lots, sidewalks, buildings, 48 actors and the SDV driving
    along a street; LiDAR from ``scenegym.sensors.make_lidar_source``.

    Args:
        preset: preset name (the LiDAR configuration).
        n_frames: frames at 10 Hz.
        seed: actor placement and sensor noise seed.
    """
    from scenegym.sensors import make_lidar_source

    rng = np.random.default_rng(seed)
    pr = get_preset(preset)
    block, half_road, lane = 90.0, 7.0, 3.5
    coords = np.arange(-2, 3) * block  # street centre lines
    ext = 2.6 * block
    streets = [LineString([(c, -ext), (c, ext)]) for c in coords]
    streets += [LineString([(-ext, c), (ext, c)]) for c in coords]
    ring = Point(0, 0).buffer(1.5 * block, quad_segs=32).exterior  # curved arterial
    streets.append(LineString(ring.coords))
    roads = shapely.union_all([shapely.buffer(s, half_road, cap_style="flat") for s in streets])
    junctions = shapely.union_all(
        [shapely.box(x - half_road, y - half_road, x + half_road, y + half_road)
         for x in coords for y in coords]
    )  # fmt: skip
    parking = shapely.union_all(
        [shapely.box(x + 12, y + 10, x + 40, y + 25) for x in coords[:-1] for y in coords[:-1]]
    )
    drivable = shapely.union_all([roads, parking])
    bounds, centres = [], []
    for s in streets:
        for off in (-half_road, -lane, lane, half_road):
            bounds.append(s.offset_curve(off))
        for off in (-1.5 * lane, -0.5 * lane, 0.5 * lane, 1.5 * lane):
            centres.append(s.offset_curve(off))
    sidewalks = shapely.union_all(
        [shapely.buffer(s, half_road + 3.0, cap_style="flat") for s in streets]
    )
    sidewalks = sidewalks.difference(drivable)
    markings = MultiLineString(
        [[(x - half_road, y + half_road + 1.0), (x + half_road, y + half_road + 1.0)]
         for x in coords for y in coords]
    )  # fmt: skip
    layers = {
        "drivable": drivable,
        "lane_surfaces": roads,
        "lane_boundaries": shapely.union_all(bounds),
        "markings": markings,
        "centerlines": shapely.union_all(centres),
        "junctions": junctions,
        "parking": parking,
        "sidewalks": sidewalks,
    }
    # Buildings inside the blocks (away from the ring road and the streets).
    bxy = []
    for x in coords[:-1]:
        for y in coords[:-1]:
            for dx in (30.0, 60.0):
                for dy in (50.0, 75.0):
                    bxy.append((x + dx, y + dy))
    bxy = np.array(bxy)
    sb = np.column_stack(
        [bxy, np.full(len(bxy), 18.0), np.full(len(bxy), 12.0), np.zeros(len(bxy))]
    )
    sz = np.column_stack([np.zeros(len(bxy)), rng.uniform(6, 20, len(bxy))])
    structures = Structures(sb, sz, np.full(len(bxy), 5, dtype=np.int64))
    scene_map = MapLayers(layers=layers, structures=structures)

    a = 48
    f = n_frames
    boxes = np.full((f, a, 5), np.nan)
    t = np.arange(f) * 0.1
    boxes[:, 0] = np.column_stack(
        [-30.0 + 10.0 * t, np.full(f, -1.75), np.full(f, 4.6), np.full(f, 1.9), np.zeros(f)]
    )
    for k in range(1, a):
        street = coords[rng.integers(0, len(coords))]
        along = rng.uniform(-120, 120)
        side = rng.choice([-1.5, -0.5, 0.5, 1.5]) * lane
        speed = rng.uniform(0, 12)
        if k % 2:
            x, y, th = along + speed * t, street + side, 0.0
            boxes[:, k] = np.column_stack(
                [x, np.full(f, y), np.full(f, 4.5), np.full(f, 1.9), np.full(f, th)]
            )
        else:
            x, y, th = street + side, along + speed * t, math.pi / 2
            boxes[:, k] = np.column_stack(
                [np.full(f, x), y, np.full(f, 4.5), np.full(f, 1.9), np.full(f, th)]
            )
    valid = np.ones((f, a), dtype=bool)
    z = np.tile([0.0, 1.6], (a, 1))
    classes = np.zeros(a, dtype=np.int64)
    src = make_lidar_source(scene_map, boxes, valid, z, classes, 0, pr.lidar, seed)
    return Scene(
        scenario="synthetic_city",
        seed=seed,
        preset=pr.name,
        map=scene_map,
        boxes=boxes,
        valid=valid,
        parked=np.zeros(a, dtype=bool),
        z=z,
        classes=classes,
        actor_ids=np.arange(a, dtype=np.int64),
        speeds=np.full((f, a), 5.0),
        ego_index=0,
        lidar_source=src,
        beam_angles=pr.lidar.beam_angles(),
        azimuths=pr.lidar.azimuths(),
        sensor_offset=np.array([pr.lidar.mount_x, 0.0, pr.lidar.mount_height]),
    )


@functools.lru_cache(maxsize=4)
def bench_scene(preset: str) -> tuple[Scene, str]:
    """The benchmark scene: the generated urban scene where available, else the synthetic city."""
    try:
        import scenegym

        # 1.5 s = 15 frames: enough for a full paper history (T_h = 10) at frame 11.
        scene = scenegym.generate_scene("urban", seed=0, preset=preset, duration_s=1.5)
        return scene, "generate_scene('urban', seed=0, duration_s=1.5)"
    except (ImportError, AttributeError, NotImplementedError, ModuleNotFoundError):
        return synthetic_city_scene(preset), "synthetic city (world generator unavailable)"


def _time(
    fn: Callable[[], Any], repeat: int, best: bool = False, clock: Callable[[], float] | None = None
) -> float:
    """Median (or with ``best``, minimum) time of ``fn()`` [ms] over ``repeat`` runs after one
    warm-up run; wall clock unless ``clock`` is given (``time.process_time``: this process's
    CPU time, the steadier estimate on a shared, loaded machine)."""
    clock = clock or time.perf_counter
    fn()
    times = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return 1e3 * (min(times) if best else statistics.median(times))


def _fillpoly(rg: RasterGeometry, pose: np.ndarray, grid: Any, shift: int = 8) -> np.ndarray:
    """cv2.fillPoly alone on the same rings (sub-pixel shift; not exact at the boundary)."""
    out = np.zeros(grid.shape, dtype=np.uint8)
    if rg.n_rings == 0:
        return out
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx = rg.coords[:, 0] - pose[0]
    dy = rg.coords[:, 1] - pose[1]
    u = (c * dx + s * dy - grid.x_min) / grid.cell - 0.5
    v = (-s * dx + c * dy - grid.y_min) / grid.cell - 0.5
    # cv2 points are (column, row) = (j, i): our raster is [n_x, n_y] with i along x.
    pts = np.round(np.column_stack([v, u]) * (1 << shift)).astype(np.int32)
    rings = np.split(pts, rg.ring_offsets[1:-1])
    cv2.fillPoly(out, rings, 1, lineType=cv2.LINE_8, shift=shift)
    return out


def _poses(scene: Scene, n: int) -> list[np.ndarray]:
    frames = np.linspace(0, scene.n_frames - 1, n).round().astype(int)
    return [scene.ego_pose(int(f)) for f in frames]


def _bench_layer(rg: RasterGeometry, poses: list[np.ndarray], grid: Any, repeat: int) -> dict:
    """Time one prepared layer over a few poses: ours, cv2.fillPoly alone, contains_xy."""
    geom = rg.geometry
    shapely.prepare(geom)  # the fastest contains_xy (indexed point-in-polygon)
    xw_yw = [cell_centres_world(grid, p) for p in poses]
    ours = [rasterize(rg, p, grid) for p in poses]
    refs = [shapely.contains_xy(geom, *xy).astype(np.uint8) for xy in xw_yw]
    fills = [_fillpoly(rg, p, grid) for p in poses]
    n = len(poses)
    return {
        "vertices": int(rg.coords.shape[0]),
        "ours_ms": _time(lambda: [rasterize(rg, p, grid) for p in poses], repeat) / n,
        "fillpoly_ms": _time(lambda: [_fillpoly(rg, p, grid) for p in poses], repeat) / n,
        "contains_xy_ms": _time(
            lambda: [shapely.contains_xy(geom, *xy) for xy in xw_yw], max(1, repeat // 2)
        )
        / n,
        "ours_wrong_cells": int(sum((a != b).sum() for a, b in zip(ours, refs))),
        "fillpoly_wrong_cells": int(sum((a != b).sum() for a, b in zip(fills, refs))),
        "coverage": float(np.mean([r.mean() for r in refs])),
    }


def run_raster_bench(presets: tuple[str, ...] = ("paper", "cpu"), repeat: int = 5) -> dict:
    """Rasterization: ours vs cv2.fillPoly alone vs shapely.contains_xy, per layer and per sample.

    Args:
        presets: presets to run (grids).
        repeat: timed runs per measurement (median).

    Returns:
        ``{"presets": {name: {...}}, "ratios": {...}}`` with per-preset ``layers`` (per layer:
        ``ours_ms``, ``fillpoly_ms``, ``contains_xy_ms``, ``fillpoly_wrong_cells``,
        ``ours_wrong_cells``; times per raster, median over 3 poses), the sums over a
        sample's layers (drivable + ``BEV_MAP_LAYERS``) and the ratios
        ``contains_xy_over_ours`` and ``fillpoly_over_ours`` (> 1: ours is faster).
    """
    result: dict[str, Any] = {"presets": {}}
    for name in presets:
        grid = get_preset(name).grid
        scene, source = bench_scene(name)
        hw = default_half_width(grid)
        poses = _poses(scene, 3)
        layers = {
            layer: _bench_layer(prepared_layer(scene.map, layer, hw), poses, grid, repeat)
            for layer in progress_bar(RASTER_LAYERS, desc=f"raster {name}", leave=False)
        }
        tot = {
            k: sum(v[k] for v in layers.values())
            for k in ("ours_ms", "fillpoly_ms", "contains_xy_ms")
        }
        result["presets"][name] = {
            "grid": list(grid.shape),
            "map": source,
            "layers": layers,
            "sample_ours_ms": tot["ours_ms"],
            "sample_fillpoly_ms": tot["fillpoly_ms"],
            "sample_contains_xy_ms": tot["contains_xy_ms"],
            "drivable_ours_ms": layers["drivable"]["ours_ms"],
            "contains_xy_over_ours": tot["contains_xy_ms"] / tot["ours_ms"],
            "fillpoly_over_ours": tot["fillpoly_ms"] / tot["ours_ms"],
            "ours_wrong_cells": int(sum(v["ours_wrong_cells"] for v in layers.values())),
            "fillpoly_wrong_cells": int(sum(v["fillpoly_wrong_cells"] for v in layers.values())),
        }
    result["ratios"] = {
        f"{name}_{key}": result["presets"][name][key]
        for name in presets
        for key in ("contains_xy_over_ours", "fillpoly_over_ours")
    }
    return result


def _bench_featurize(name: str, repeat: int) -> dict:
    """Time featurize and its parts on one preset's benchmark scene."""
    pr = get_preset(name)
    scene, source = bench_scene(name)
    frame = min(scene.n_frames - 1, pr.t_history + 1)
    frames = [frame - t for t in range(pr.t_history) if frame - t >= 0]
    t0 = time.perf_counter()
    clouds = {f: scene.lidar(f) for f in frames}
    lidar_ms = 1e3 * (time.perf_counter() - t0)
    pose = scene.ego_pose(frame)
    poses = np.array([scene.ego_pose(max(frame - t, 0)) for t in range(pr.t_history)])
    sweeps = [clouds.get(frame - t) for t in range(pr.t_history)]
    s = featurize(scene, frame, pr, sweeps=clouds)
    reuse = np.zeros_like(s.lidar)
    as_float = np.zeros(s.lidar.shape, dtype=np.float32)
    feat_ms = _time(lambda: featurize(scene, frame, pr, sweeps=clouds), repeat)
    feat_best_ms = _time(lambda: featurize(scene, frame, pr, sweeps=clouds), repeat, best=True)
    feat_cpu_ms = _time(
        lambda: featurize(scene, frame, pr, sweeps=clouds), repeat, clock=time.process_time
    )
    return {
        "scene": source,
        "lidar_shape": list(s.lidar.shape),
        "map_shape": list(s.map.shape),
        "points_per_sweep": int(np.mean([c.shape[0] for c in clouds.values()])),
        "featurize_ms": feat_ms,
        "featurize_best_ms": feat_best_ms,
        "featurize_cpu_ms": feat_cpu_ms,
        "featurize_reuse_ms": _time(
            lambda: featurize(scene, frame, pr, sweeps=clouds, lidar_out=reuse), repeat
        ),
        "featurize_float32_out_ms": _time(
            lambda: featurize(scene, frame, pr, sweeps=clouds, lidar_out=as_float), repeat
        ),
        "voxelize_ms": _time(lambda: voxelize_history(sweeps, poses, pr), repeat),
        "voxelize_indices_ms": _time(lambda: voxelize_history_indices(sweeps, poses, pr), repeat),
        "map_raster_ms": _time(lambda: map_raster(scene.map, pose, pr.grid), repeat),
        "drivable_ms": _time(lambda: drivable_mask(scene.map, pose, pr.grid), repeat),
        "lidar_points_ms": lidar_ms,
        "total_ms": feat_ms + lidar_ms,
    }


def run_featurize_bench(presets: tuple[str, ...] = ("paper", "cpu"), repeat: int = 5) -> dict:
    """Featurization per sample for each preset.

    Args:
        presets: presets to run.
        repeat: timed runs per measurement (median).

    Returns:
        ``{"presets": {name: {...}}}`` with ``featurize_ms`` (point clouds given, fresh
        output arrays; ``featurize_best_ms`` the fastest run, ``featurize_cpu_ms`` the median
        process CPU time), ``featurize_reuse_ms`` (into a
        reused uint8 lidar buffer),
        ``featurize_float32_out_ms`` (into a float32 buffer), ``voxelize_ms``,
        ``voxelize_indices_ms`` (the sparse form: no dense array),
        ``map_raster_ms``, ``drivable_ms``, ``lidar_points_ms`` (all ``scene.lidar`` calls of
        one sample, i.e. LiDAR casting + point conversion) and ``total_ms`` (the two added),
        the points per sweep, the target and whether ``featurize_ms`` met it.
    """
    targets = {"paper": 50.0, "cpu": 10.0}
    result: dict[str, Any] = {"presets": {}}
    for name in progress_bar(presets, desc="featurize", leave=False):
        r = _bench_featurize(name, repeat)
        target = targets.get(name)
        r["target_ms"] = target
        r["meets_target"] = None if target is None else bool(r["featurize_ms"] < target)
        result["presets"][name] = r
    return result


def _table(raster: dict, feat: dict) -> str:
    lines = []
    for name, r in raster["presets"].items():
        lines.append(f"\nrasterization, preset {name} grid {tuple(r['grid'])}, map: {r['map']}")
        lines.append(
            f"{'layer':<16}{'verts':>7}{'ours ms':>9}{'fillPoly':>10}{'contains':>10}"
            f"{'wrong(ours)':>13}{'wrong(fill)':>13}"
        )
        for layer, v in r["layers"].items():
            lines.append(
                f"{layer:<16}{v['vertices']:>7}{v['ours_ms']:>9.2f}{v['fillpoly_ms']:>10.2f}"
                f"{v['contains_xy_ms']:>10.1f}{v['ours_wrong_cells']:>13}"
                f"{v['fillpoly_wrong_cells']:>13}"
            )
        lines.append(
            f"{'sample (sum)':<16}{'':>7}{r['sample_ours_ms']:>9.2f}"
            f"{r['sample_fillpoly_ms']:>10.2f}{r['sample_contains_xy_ms']:>10.1f}"
            f"   contains_xy/ours = {r['contains_xy_over_ours']:.0f}x,"
            f" fillPoly/ours = {r['fillpoly_over_ours']:.2f}x"
        )
    lines.append("\nfeaturize per sample (ms)")
    lines.append(
        f"{'preset':<8}{'featurize':>11}{'best':>7}{'cpu':>7}{'reuse':>8}{'f32 out':>9}"
        f"{'voxelize':>10}{'sparse':>8}{'map':>8}{'drivable':>10}"
        f"{'lidar pts':>11}{'total':>9}{'target':>8}  points/sweep"
    )
    for name, f in feat["presets"].items():
        lines.append(
            f"{name:<8}{f['featurize_ms']:>11.1f}{f['featurize_best_ms']:>7.1f}"
            f"{f['featurize_cpu_ms']:>7.1f}"
            f"{f['featurize_reuse_ms']:>8.1f}"
            f"{f['featurize_float32_out_ms']:>9.1f}{f['voxelize_ms']:>10.1f}"
            f"{f['voxelize_indices_ms']:>8.1f}{f['map_raster_ms']:>8.1f}"
            f"{f['drivable_ms']:>10.2f}{f['lidar_points_ms']:>11.1f}{f['total_ms']:>9.1f}"
            f"{f['target_ms']:>8.0f}  {f['points_per_sweep']}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--preset", action="append", choices=["paper", "cpu"], help="presets")
    args = parser.parse_args(argv)
    presets = tuple(args.preset) if args.preset else ("paper", "cpu")
    repeat = 2 if args.quick else 5
    raster = run_raster_bench(presets, repeat)
    feat = run_featurize_bench(presets, repeat)
    print(_table(raster, feat))
    if args.json:
        print(json.dumps({"raster": raster, "featurize": feat}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
