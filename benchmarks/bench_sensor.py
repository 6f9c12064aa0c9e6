"""Sensor benchmark: one LiDAR sweep against Open3D's RaycastingScene (Embree), plus the BEV parts.

(a) One sweep of the paper preset's 64 x 2083 rays in an urban scene (40 or more actors and the
    map's static structures): our numba caster (``LidarSource.cast``: building the frame's boxes,
    culling windows, casting; the default, one thread, and ``parallel=True`` on numba's threads)
    against Open3D's ``RaycastingScene.cast_rays`` (Embree, all threads)
    casting the same rays at the same geometry as triangles (12 per box, a large ground quad),
    measured in the same run. Embree's scene build and ray set-up are not timed (in its favour).
    ``lidar_vs_embree`` = our rays/s (default caster) / Embree's rays/s; ``hit_agreement`` = fraction of rays where
    both report no hit or ranges within 1 cm. The full sweep (noise, dropout, materials,
    intensity) is timed too.
(b), (c) ``run_raster_bench()`` and ``run_featurize_bench()`` from ``benchmarks/bench_bev.py``,
    merged under ``raster`` and ``featurize`` when that file is there.

Usage: ``python benchmarks/bench_sensor.py [--quick] [--json] [--no-bev]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np
import shapely

from scenegym.presets import get_preset
from scenegym.progress import progress as progress_bar
from scenegym.scene import Scene
from scenegym.sensors import Boxes3D, LidarSource, make_lidar_source

MIN_ACTORS = 40
HERE = Path(__file__).resolve().parent


def _scene(preset: str) -> tuple[Scene, str]:
    try:
        import scenegym

        # Two seconds are enough: one frame's geometry is cast (the busiest of 20).
        scene = scenegym.generate_scene("urban", seed=0, preset=preset, duration_s=2.0)
        return scene, "generate_scene('urban', seed=0, duration_s=2)"
    except (ImportError, AttributeError, NotImplementedError, ModuleNotFoundError) as exc:
        sys.path.insert(0, str(HERE))
        from bench_bev import synthetic_city_scene

        return synthetic_city_scene(preset), f"synthetic city (world unavailable: {exc!r})"


def _pick_frame(scene: Scene) -> int:
    """The frame with the most valid actors within 80 m of the SDV."""
    ego = scene.boxes[:, scene.ego_index, :2]
    d = np.linalg.norm(scene.boxes[..., :2] - ego[:, None], axis=-1)
    near = (scene.valid & (d < 80.0)).sum(axis=1)
    return int(np.argmax(near))


def _add_actors(scene: Scene, frame: int, n_min: int, seed: int = 0) -> tuple[Scene, int]:
    """Add static cars on the drivable region near the SDV until ``n_min`` actors are valid."""
    have = int(scene.valid[frame].sum()) - 1
    need = n_min - have
    if need <= 0:
        return scene, 0
    rng = np.random.default_rng(seed)
    ego = scene.boxes[frame, scene.ego_index]
    from scenegym.geometry import box_corners

    occupied = [shapely.Polygon(c) for c in box_corners(scene.boxes[frame, scene.valid[frame]])]
    drivable = scene.drivable
    shapely.prepare(drivable)
    new = []
    while len(new) < need:
        r, a = rng.uniform(6, 70), rng.uniform(-math.pi, math.pi)
        b = np.array([ego[0] + r * math.cos(a), ego[1] + r * math.sin(a), 4.5, 1.9, 0.0])
        b[4] = rng.uniform(-math.pi, math.pi)
        poly = shapely.Polygon(box_corners(b))
        if not drivable.contains(poly) or any(poly.intersects(o) for o in occupied):
            continue
        occupied.append(poly)
        new.append(b)
    extra = np.repeat(np.array(new)[None], scene.n_frames, axis=0)
    f = scene.n_frames
    boxes = np.concatenate([scene.boxes, extra], axis=1)
    valid = np.concatenate([scene.valid, np.ones((f, need), bool)], axis=1)
    z = np.concatenate([scene.z, np.tile([0.0, 1.55], (need, 1))])
    classes = np.concatenate([scene.classes, rng.integers(0, 2, need)])
    scene = dataclasses.replace(
        scene,
        boxes=boxes,
        valid=valid,
        z=z,
        classes=classes,
        parked=np.concatenate([scene.parked, np.ones(need, bool)]),
        actor_ids=np.concatenate([scene.actor_ids, 10_000 + np.arange(need)]),
        speeds=np.concatenate([scene.speeds, np.zeros((f, need))], axis=1),
        lidar_source=None,
    )
    return scene, need


def _triangles(prims: Boxes3D, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """12 triangles per box plus a 4 km ground quad, coordinates relative to ``centre``."""
    from scenegym.geometry import box_corners

    corners = box_corners(prims.boxes) - centre[:2]  # (P, 4, 2)
    p = len(prims)
    z0 = prims.z[:, 0] - centre[2]
    z1 = z0 + prims.z[:, 1]
    verts = np.empty((p, 8, 3))
    verts[:, :4, :2] = corners
    verts[:, 4:, :2] = corners
    verts[:, :4, 2] = z0[:, None]
    verts[:, 4:, 2] = z1[:, None]
    faces = np.array(
        [
            [0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6],  # bottom, top
            [0, 4, 5], [0, 5, 1], [1, 5, 6], [1, 6, 2],
            [2, 6, 7], [2, 7, 3], [3, 7, 4], [3, 4, 0],
        ]
    )  # fmt: skip
    tris = (faces[None] + 8 * np.arange(p)[:, None, None]).reshape(-1, 3)
    g = 2000.0
    ground = np.array(
        [[-g, -g, -centre[2]], [g, -g, -centre[2]], [g, g, -centre[2]], [-g, g, -centre[2]]]
    )
    verts = np.concatenate([verts.reshape(-1, 3), ground])
    tris = np.concatenate([tris, 8 * p + np.array([[0, 1, 2], [0, 2, 3]])])
    return verts.astype(np.float32), tris.astype(np.uint32)


def run_lidar_bench(repeat: int = 30) -> dict[str, Any]:
    """(a): our caster vs Open3D/Embree on one paper-preset sweep; see the module docstring."""
    import open3d as o3d
    import open3d.core as o3c

    pr = get_preset("paper")
    lidar = pr.lidar
    scene, source = _scene("paper")
    frame = _pick_frame(scene)
    scene, added = _add_actors(scene, frame, MIN_ACTORS)
    src = make_lidar_source(
        scene.map, scene.boxes, scene.valid, scene.z, scene.classes, scene.ego_index, lidar, 0
    )
    assert isinstance(src, LidarSource)
    prims = src.primitives(frame)
    origin, heading = src.sensor_pose(frame)

    # Embree: the same boxes as triangles, rays from the sensor (sensor-centred coordinates
    # keep float32 exact to well under a millimetre).
    verts, tris = _triangles(prims, origin)
    rc = o3d.t.geometry.RaycastingScene()  # nthreads=0: all threads
    rc.add_triangles(o3c.Tensor(verts), o3c.Tensor(tris))
    rc1 = o3d.t.geometry.RaycastingScene(nthreads=1)
    rc1.add_triangles(o3c.Tensor(verts), o3c.Tensor(tris))
    el = src.beam_angles[:, None]
    phi = src.azimuths[None, :] + heading
    dirs = np.stack(
        np.broadcast_arrays(np.cos(el) * np.cos(phi), np.cos(el) * np.sin(phi), np.sin(el)),
        axis=-1,
    ).reshape(-1, 3)
    rays = o3c.Tensor(np.concatenate([np.zeros_like(dirs), dirs], axis=1).astype(np.float32))
    n_rays = dirs.shape[0]

    hits, _ = src.cast(frame)
    t_embree = rc.cast_rays(rays)["t_hit"].numpy().reshape(hits.t.shape).astype(np.float64)
    t_embree[t_embree > lidar.max_range] = np.inf
    ours = hits.t
    both_none = ~np.isfinite(ours) & ~np.isfinite(t_embree)
    both_hit = np.isfinite(ours) & np.isfinite(t_embree)
    diff = np.abs(np.where(both_hit, ours, 0.0) - np.where(both_hit, t_embree, 0.0))
    close = both_hit & (diff < 0.01)
    agreement = float((both_none | close).mean())

    # Timed in blocks (rounds of ours / Embree / full sweep), not call by call: both runtimes
    # keep their worker threads spinning for a while after a parallel call (OpenMP for numba,
    # TBB for Embree), which on two cores would slow whichever runs next by several times.
    threads = numba.get_num_threads()
    par = make_lidar_source(
        scene.map, scene.boxes, scene.valid, scene.z, scene.classes, scene.ego_index, lidar, 0
    )
    par.parallel = True
    calls = {
        "ours": lambda: src.cast(frame),
        "embree": lambda: rc.cast_rays(rays),
        "full": lambda: src.sweep(frame),
        "ours_parallel": lambda: par.cast(frame),
        "embree_1t": lambda: rc1.cast_rays(rays),
    }
    timings: dict[str, list[float]] = {key: [] for key in calls}
    rounds = 3
    for _ in progress_bar(range(rounds), desc="lidar sweeps", leave=False):
        for key, fn in calls.items():
            time.sleep(0.05)
            fn()
            for _ in range(max(1, repeat // rounds)):
                t0 = time.perf_counter()
                fn()
                timings[key].append(1e3 * (time.perf_counter() - t0))
    ms = {k: statistics.median(v) for k, v in timings.items()}
    best = {k: min(v) for k, v in timings.items()}
    ours_rps = n_rays / (ms["ours"] * 1e-3)
    embree_rps = n_rays / (ms["embree"] * 1e-3)
    n_actor_parts = int((prims.owner >= 0).sum())
    return {
        "scene": source,
        "frame": frame,
        "actors_valid": int(scene.valid[frame].sum()) - 1,
        "actors_added": added,
        "boxes": len(prims),
        "actor_parts": n_actor_parts,
        "structures": len(prims) - n_actor_parts,
        "triangles": int(tris.shape[0]),
        "rays": n_rays,
        "ours_ms": ms["ours"],
        "embree_ms": ms["embree"],
        "full_sweep_ms": ms["full"],
        "ours_parallel_ms": ms["ours_parallel"],
        "embree_1thread_ms": ms["embree_1t"],
        "lidar_vs_embree_1thread": ms["embree_1t"] / ms["ours"],
        "full_sweep_best_ms": best["full"],
        "lidar_parallel_vs_embree": ms["embree"] / ms["ours_parallel"],
        "lidar_vs_embree_best": best["embree"] / best["ours"],
        "numba_threads": threads,
        "load_average_1min": os.getloadavg()[0],
        "ours_best_ms": best["ours"],
        "embree_best_ms": best["embree"],
        "ours_rays_per_s": ours_rps,
        "embree_rays_per_s": embree_rps,
        "lidar_vs_embree": ours_rps / embree_rps,
        "full_sweep_vs_embree": ms["embree"] / ms["full"],
        "hit_agreement": agreement,
        "max_range_diff_m": float(diff[both_hit].max()) if both_hit.any() else 0.0,
        "returns_fraction": float(np.isfinite(ours).mean()),
        "target": 5.0,
        "meets_target": bool(ours_rps / embree_rps >= 5.0),
    }


def _bev_parts(quick: bool) -> dict[str, Any]:
    path = HERE / "bench_bev.py"
    if not path.exists():
        return {"note": "benchmarks/bench_bev.py not found: raster/featurize benchmarks not run"}
    sys.path.insert(0, str(HERE))
    import bench_bev

    repeat = 2 if quick else 5
    out: dict[str, Any] = {}
    for key, name in (("raster", "run_raster_bench"), ("featurize", "run_featurize_bench")):
        fn = getattr(bench_bev, name, None)
        if fn is None:
            out[key] = {"note": f"bench_bev.{name} missing"}
        else:
            out[key] = fn(repeat=repeat)
    return out


def _table(r: dict[str, Any]) -> str:
    lines = [
        f"LiDAR sweep, paper preset: {r['rays']} rays, scene {r['scene']}, frame {r['frame']}",
        f"  {r['actors_valid']} actors ({r['actors_added']} added), {r['actor_parts']} actor "
        f"boxes + {r['structures']} structures = {r['boxes']} boxes, {r['triangles']} triangles",
        f"{'caster':<28}{'ms (median)':>12}{'ms (best)':>11}{'Mrays/s':>10}",
        f"{'ours (numba, 1 thread)':<28}{r['ours_ms']:>12.2f}{r['ours_best_ms']:>11.2f}"
        f"{r['ours_rays_per_s'] / 1e6:>10.1f}",
        f"{'Open3D RaycastingScene':<28}{r['embree_ms']:>12.2f}{r['embree_best_ms']:>11.2f}"
        f"{r['embree_rays_per_s'] / 1e6:>10.1f}",
        f"{'ours, {} numba threads'.format(r['numba_threads']):<28}{r['ours_parallel_ms']:>12.2f}",
        f"{'Open3D, 1 thread':<28}{r['embree_1thread_ms']:>12.2f}",
        f"{'ours, full sweep (noise..)':<28}{r['full_sweep_ms']:>12.2f}{r['full_sweep_best_ms']:>11.2f}",
        f"lidar_vs_embree = {r['lidar_vs_embree']:.2f}x (target 5x), full sweep vs Embree cast = "
        f"{r['full_sweep_vs_embree']:.2f}x, hits agree (1 cm) on {100 * r['hit_agreement']:.3f}% "
        "of rays",
        f"(best-of-run ratio {r['lidar_vs_embree_best']:.1f}x; 1-min load average "
        f"{r['load_average_1min']:.1f} on {os.cpu_count()} CPUs: other processes disturb timings)",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--no-bev", action="store_true", help="skip the BEV parts (b), (c)")
    args = parser.parse_args(argv)
    lidar = run_lidar_bench(repeat=10 if args.quick else 30)
    print(_table(lidar))
    result: dict[str, Any] = {"lidar": lidar, "lidar_vs_embree": lidar["lidar_vs_embree"]}
    if args.no_bev:
        result["bev_note"] = "skipped (--no-bev)"
    else:
        bev = _bev_parts(args.quick)
        result.update(bev)
        if "note" in bev:
            print(bev["note"])
        else:
            for key in ("raster", "featurize"):
                if "ratios" in bev[key]:
                    print(f"{key}: {bev[key]['ratios']}")
                for name, v in bev[key].get("presets", {}).items():
                    if "featurize_ms" in v:
                        print(
                            f"featurize {name}: {v['featurize_ms']:.1f} ms (target {v['target_ms']})"
                        )
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
