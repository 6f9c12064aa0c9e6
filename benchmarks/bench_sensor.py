"""Sensor benchmark: one LiDAR sweep against Open3D's RaycastingScene (Embree), plus the BEV parts.

(a) One sweep of the paper preset's 64 x 2083 rays in an urban scene (40 or more actors, at
    least 20 pedestrians on the sidewalks and 6 cyclists, added where the traffic has fewer, and
    the map's static structures) with the rolling shutter on: actors and the ego move during the
    sweep, every column is cast at its own time; poles are cylinders, trees a trunk and a sparse
    crown. Our numba caster (``LidarSource.cast``: building the frame's primitives and the
    sensor's per-column poses, culling windows, casting; the default, one thread, and
    ``parallel=True`` on numba's threads) against Open3D's ``RaycastingScene.cast_rays`` (Embree,
    all threads) casting the same rays (the moving sensor's origin and heading per column) at
    the same primitives as triangles (12 per box) and the same ground: the relief our caster
    marches (curbs, camber: ``scenegym.sensors.ground``) as the triangles of its stair surface
    within the sensor's range (``relief_triangles``), measured in the same run. Open3D's Embree
    has no motion blur, so it casts at the geometry of the frame time (its cost does not depend
    on where the boxes are); its scene build and ray set-up are not timed (in its favour).
    ``lidar_vs_embree`` = our rays/s (default caster) / Embree's rays/s (target 10);
    ``full_sweep_vs_embree`` = Embree's cast time / our full sweep's (noise, detection,
    reflectivity, intensity, shutter; target 5). ``hit_agreement`` = fraction of rays where both
    report no hit or ranges within 1 cm, for the same boxes all solid and the shutter off;
    ``reference_agreement`` the same against the brute-force reference for the real sweep
    (within 1 mm); ``relief_hit_agreement`` the same with the relief, within 1 mm, 10 and
    50 cm (ours samples the relief at cell-sized steps, Embree meets the stairs exactly).
    ``*_flat_ground`` are the ratios against Embree casting at a flat ground quad instead
    (the figure reported before the relief was meshed for it). ``breakdown_ms`` says where the
    time goes.
(b), (c) ``run_raster_bench()`` and ``run_featurize_bench()`` from ``benchmarks/bench_bev.py``,
    merged under ``raster`` and ``featurize`` when that file is there.

Usage: ``python benchmarks/bench_sensor.py [--quick] [--json] [--no-bev] [--no-reference]``.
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
from scenegym.scene import VEHICLE_CLASSES, Scene
from scenegym.sensors import Boxes3D, GroundConfig, LidarSource, cast_rays, make_lidar_source
from scenegym.sensors.raycast import CYLINDER, FOLIAGE

MIN_ACTORS = 40
MIN_PEDESTRIANS = 20
MIN_CYCLISTS = 6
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


def _add_actors(
    scene: Scene,
    frame: int,
    n_min: int,
    seed: int = 0,
    *,
    classes: tuple[str, ...] = ("car", "suv"),
    region: str = "drivable",
    size: tuple[float, float, float] = (4.5, 1.9, 1.55),
    speed: float = 0.0,
    radius: tuple[float, float] = (6.0, 70.0),
    counted: tuple[str, ...] | None = None,
) -> tuple[Scene, int]:
    """Add actors of ``classes`` on the map layer ``region`` near the SDV until ``n_min`` actors
    of ``counted`` (default ``classes``) are valid at ``frame`` within ``radius[1]`` of the SDV,
    the SDV not counted; they move along their heading at ``speed`` [m/s]."""
    from scenegym.geometry import box_corners
    from scenegym.scene import ACTOR_CLASSES

    kinds = [ACTOR_CLASSES.index(c) for c in classes]
    count = [ACTOR_CLASSES.index(c) for c in (counted or classes)]
    # Those within the placement radius of the SDV count (the sensor cannot see farther ones).
    ego_xy = scene.boxes[frame, scene.ego_index, :2]
    near = np.linalg.norm(scene.boxes[frame, :, :2] - ego_xy, axis=1) <= radius[1]
    have = int((scene.valid[frame] & near & np.isin(scene.classes, count)).sum())
    have -= int(scene.classes[scene.ego_index] in count)
    need = n_min - have
    if need <= 0:
        return scene, 0
    rng = np.random.default_rng(seed)
    ego = scene.boxes[frame, scene.ego_index]
    occupied = [shapely.Polygon(c) for c in box_corners(scene.boxes[frame, scene.valid[frame]])]
    area = scene.map.layers[region]
    shapely.prepare(area)
    new: list[np.ndarray] = []
    for _ in range(200 * need):
        if len(new) == need:
            break
        r, a = rng.uniform(*radius), rng.uniform(-math.pi, math.pi)
        b = np.array([ego[0] + r * math.cos(a), ego[1] + r * math.sin(a), size[0], size[1], 0.0])
        b[4] = rng.uniform(-math.pi, math.pi)
        poly = shapely.Polygon(box_corners(b))
        if not area.contains(poly) or any(poly.intersects(o) for o in occupied):
            continue
        occupied.append(poly)
        new.append(b)
    need = len(new)
    if need == 0:
        return scene, 0
    f = scene.n_frames
    extra = np.repeat(np.array(new)[None], f, axis=0)
    t = (np.arange(f) - frame)[:, None] * scene.dt * speed
    extra[..., 0] += t * np.cos(extra[..., 4])
    extra[..., 1] += t * np.sin(extra[..., 4])
    boxes = np.concatenate([scene.boxes, extra], axis=1)
    valid = np.concatenate([scene.valid, np.ones((f, need), bool)], axis=1)
    z = np.concatenate([scene.z, np.tile([0.0, size[2]], (need, 1))])
    new_classes = np.asarray(kinds, np.int64)[rng.integers(0, len(kinds), need)]
    scene = dataclasses.replace(
        scene,
        boxes=boxes,
        valid=valid,
        z=z,
        classes=np.concatenate([scene.classes, new_classes]),
        parked=np.concatenate([scene.parked, np.full(need, speed == 0.0)]),
        actor_ids=np.concatenate([scene.actor_ids, 10_000 + scene.n_actors + np.arange(need)]),
        speeds=np.concatenate([scene.speeds, np.full((f, need), speed)], axis=1),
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


def _runs(key: np.ndarray, skip: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of equal values along the rows of ``key`` ``[R, C]``: ``(row, start, end)`` of
    each (end exclusive), leaving out runs whose value is ``skip``."""
    starts = np.ones(key.shape, dtype=bool)
    starts[:, 1:] = key[:, 1:] != key[:, :-1]
    rows, cols = np.nonzero(starts)
    ends = np.empty_like(cols)
    ends[:-1] = np.where(rows[1:] == rows[:-1], cols[1:], key.shape[1])
    ends[-1:] = key.shape[1]
    if skip is not None:
        keep = key[rows, cols] != skip
        rows, cols, ends = rows[keep], cols[keep], ends[keep]
    return rows, cols, ends


def _quads(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``[4Q, 3]`` and triangles ``[2Q, 3]`` of quads given by corners ``[Q, 4, 3]``."""
    q = corners.shape[0]
    tris = np.array([[0, 1, 2], [0, 2, 3]])[None] + 4 * np.arange(q)[:, None, None]
    return corners.reshape(-1, 3), tris.reshape(-1, 3)


def relief_triangles(
    ground: Any, centre: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """The ground relief within ``radius`` [m] of ``centre`` (``[3]``, world frame) as the
    triangles of its stair geometry, coordinates relative to ``centre``: every cell is a flat
    top at its height (runs of equal height along a row merged into one quad) with vertical
    walls where neighbouring cells differ (walls along a row merged where the pair of heights
    stays the same). ``ground`` is a ``scenegym.sensors.ground.GroundRaster``; the caster
    samples exactly these cells' heights, so Embree casts against the surface ours marches."""
    from scenegym.sensors.ground import STEP

    cell = ground.cell
    n_y, n_x = ground.heights.shape
    i0 = max(int((centre[0] - radius - ground.x0) / cell), 0)
    j0 = max(int((centre[1] - radius - ground.y0) / cell), 0)
    i1 = min(int((centre[0] + radius - ground.x0) / cell) + 1, n_x)
    j1 = min(int((centre[1] + radius - ground.y0) / cell) + 1, n_y)
    if i1 <= i0 or j1 <= j0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    h = ground.heights[j0:j1, i0:i1].astype(np.int64)
    x = lambda i: ground.x0 + (i0 + i) * cell - centre[0]  # noqa: E731
    y = lambda j: ground.y0 + (j0 + j) * cell - centre[1]  # noqa: E731

    def quads(xa, ya, za, xb, yb, zb, vertical):  # type: ignore[no-untyped-def]
        """``[Q, 4, 3]`` corners of axis-aligned quads from ``(xa, ya, za)`` to
        ``(xb, yb, zb)``: level (z = za) or vertical (over x or y from za up to zb)."""
        if vertical:
            c = [(xa, ya, za), (xb, yb, za), (xb, yb, zb), (xa, ya, zb)]
        else:
            c = [(xa, ya, za), (xb, ya, za), (xb, yb, za), (xa, yb, za)]
        return np.stack([np.stack(np.broadcast_arrays(*p), -1) for p in c], axis=1)

    def steps(lo_h, hi_h):  # type: ignore[no-untyped-def]
        lo = np.minimum(lo_h, hi_h) * STEP - centre[2]
        return lo, np.maximum(lo_h, hi_h) * STEP - centre[2]

    # Tops: runs of equal height along rows.
    r, a, b = _runs(h)
    z = h[r, a] * STEP - centre[2]
    parts = [quads(x(a), y(r), z, x(b), y(r + 1), z, False)]
    # Walls between columns i and i + 1 (runs along the columns).
    key_x = np.where(h[:, 1:] != h[:, :-1], h[:, :-1] * 65536 + h[:, 1:], -1).T  # [C - 1, R]
    c, ya, yb = _runs(key_x, skip=-1)
    lo, hi = steps(h[ya, c], h[ya, c + 1])
    parts.append(quads(x(c + 1), y(ya), lo, x(c + 1), y(yb), hi, True))
    # Walls between rows j and j + 1 (runs along the rows).
    key_y = np.where(h[1:] != h[:-1], h[:-1] * 65536 + h[1:], -1)
    rr, xa, xb = _runs(key_y, skip=-1)
    lo, hi = steps(h[rr, xa], h[rr + 1, xa])
    parts.append(quads(x(xa), y(rr + 1), lo, x(xb), y(rr + 1), hi, True))
    verts, tris = _quads(np.concatenate(parts))
    return verts.astype(np.float32), tris.astype(np.uint32)


def _embree_rays(src: LidarSource, frame: int) -> np.ndarray:
    """float32 ``[B * Az, 6]`` rays of the sweep (per-column origins and headings of the rolling
    shutter), origins relative to the sensor at the frame time."""
    origins, headings = src.sensor_poses(frame)
    centre, _ = src.sensor_pose(frame)
    el = src.beam_angles[:, None]
    phi = src.azimuths[None, :] + headings[None, :]
    dirs = np.stack(
        np.broadcast_arrays(np.cos(el) * np.cos(phi), np.cos(el) * np.sin(phi), np.sin(el)),
        axis=-1,
    ).reshape(-1, 3)
    orig = np.broadcast_to((origins - centre)[None], (el.shape[0],) + origins.shape).reshape(-1, 3)
    return np.concatenate([orig, dirs], axis=1).astype(np.float32)


def _time_blocks(
    calls: dict[str, Any], repeat: int
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Milliseconds per call, wall clock and process CPU time, timed in blocks (rounds of each
    call in turn), not call by call: both runtimes keep their worker threads spinning for a while
    after a parallel call (OpenMP for numba, TBB for Embree), which on two cores would slow
    whichever runs next by several times. CPU time is what a single-threaded call costs whatever
    else the machine runs (a parallel call's CPU time sums its threads, spinning included)."""
    timings: dict[str, list[float]] = {key: [] for key in calls}
    cpu: dict[str, list[float]] = {key: [] for key in calls}
    rounds = 3
    for _ in progress_bar(range(rounds), desc="lidar sweeps", leave=False):
        for key, fn in calls.items():
            time.sleep(0.05)
            fn()
            for _ in range(max(1, repeat // rounds)):
                c0 = time.process_time()
                t0 = time.perf_counter()
                fn()
                timings[key].append(1e3 * (time.perf_counter() - t0))
                cpu[key].append(1e3 * (time.process_time() - c0))
    return timings, cpu


def run_lidar_bench(repeat: int = 30, reference: bool = True) -> dict[str, Any]:
    """(a): our caster vs Open3D/Embree on one paper-preset sweep; see the module docstring."""
    import open3d as o3d
    import open3d.core as o3c

    pr = get_preset("paper")
    lidar = pr.lidar
    scene, source = _scene("paper")
    frame = _pick_frame(scene)
    scene, added = _add_actors(scene, frame, MIN_ACTORS, counted=VEHICLE_CLASSES)
    # Walkers on the sidewalks and cyclists on the road, moving, where the traffic has fewer.
    scene, added_peds = _add_actors(
        scene, frame, MIN_PEDESTRIANS, 1, classes=("pedestrian",), region="sidewalks",
        size=(0.73, 0.67, 1.74), speed=1.4, radius=(3.0, 40.0),
    )  # fmt: skip
    scene, added_cyc = _add_actors(
        scene, frame, MIN_CYCLISTS, 2, classes=("cyclist",), size=(1.75, 0.65, 1.7),
        speed=5.0, radius=(4.0, 50.0),
    )  # fmt: skip
    # Embree gets the relief as the stair surface our caster marches: a level map's (curbs,
    # camber). A sloped terrain's swell would be millions of stair triangles; ours is timed on
    # it separately (``sloped_terrain_ms``, the same scene on a 1-4% swell).
    level = GroundConfig(slope_share=0.0)
    src = make_lidar_source(
        scene.map, scene.boxes, scene.valid, scene.z, scene.classes, scene.ego_index, lidar, 0,
        ground=level,
    )  # fmt: skip
    sloped = make_lidar_source(
        scene.map, scene.boxes, scene.valid, scene.z, scene.classes, scene.ego_index, lidar, 0,
        ground=GroundConfig(slope_share=1.0),
    )  # fmt: skip
    assert isinstance(src, LidarSource) and isinstance(sloped, LidarSource)
    prims = src.primitives(frame)
    origin, heading = src.sensor_pose(frame)

    # Embree: the same primitives as triangles (their boxes, 12 triangles each), the same rays
    # (the moving sensor's origin and heading per column). Open3D's Embree has no motion blur,
    # so it gets the geometry at the frame time: its cost does not depend on where the boxes
    # are. Sensor-centred coordinates keep float32 exact to well under a millimetre.
    verts, tris = _triangles(prims, origin)
    rc = o3d.t.geometry.RaycastingScene()  # nthreads=0: all threads
    rc.add_triangles(o3c.Tensor(verts), o3c.Tensor(tris))
    rc1 = o3d.t.geometry.RaycastingScene(nthreads=1)
    rc1.add_triangles(o3c.Tensor(verts), o3c.Tensor(tris))
    rays = o3c.Tensor(_embree_rays(src, frame))
    n_rays = int(rays.shape[0])
    # The same geometry as ours: the boxes and the ground's relief (curbs, camber) as the
    # triangles of the stair surface our caster marches, within the range of the sensor.
    relief_v, relief_t = relief_triangles(src.ground, origin, float(lidar.max_range) + 5.0)
    verts_r = np.concatenate([verts, relief_v])
    tris_r = np.concatenate([tris, relief_t + np.uint32(len(verts))])
    rc_relief = o3d.t.geometry.RaycastingScene()
    rc_relief.add_triangles(o3c.Tensor(verts_r), o3c.Tensor(tris_r))
    rc_relief1 = o3d.t.geometry.RaycastingScene(nthreads=1)
    rc_relief1.add_triangles(o3c.Tensor(verts_r), o3c.Tensor(tris_r))

    # Geometry check against Embree: the same boxes, all solid, every column at the frame time.
    static = dataclasses.replace(lidar, rolling_shutter=False)
    src_static = make_lidar_source(
        scene.map, scene.boxes, scene.valid, scene.z, scene.classes, scene.ego_index, static, 0
    )
    solid = Boxes3D(prims.boxes, prims.z, prims.material, prims.owner)
    hits_static = cast_rays(
        solid, origin, heading, src.beam_angles, src.azimuths, float(lidar.max_range)
    )
    static_rays = o3c.Tensor(_embree_rays(src_static, frame))
    t_embree = rc.cast_rays(static_rays)["t_hit"].numpy().reshape(hits_static.t.shape)
    t_embree = t_embree.astype(np.float64)
    t_embree[t_embree > lidar.max_range] = np.inf
    ours = hits_static.t
    both_none = ~np.isfinite(ours) & ~np.isfinite(t_embree)
    both_hit = np.isfinite(ours) & np.isfinite(t_embree)
    diff = np.abs(np.where(both_hit, ours, 0.0) - np.where(both_hit, t_embree, 0.0))
    close = both_hit & (diff < 0.01)
    agreement = float((both_none | close).mean())
    # ... and with the relief: ours marches it at cell-sized steps (a ray that clips a cell's
    # corner between two samples passes it), Embree meets the stair surface exactly.
    hits_relief = cast_rays(
        solid, origin, heading, src.beam_angles, src.azimuths, float(lidar.max_range),
        ground=src.ground,
    )  # fmt: skip
    t_relief = rc_relief.cast_rays(static_rays)["t_hit"].numpy().reshape(hits_static.t.shape)
    t_relief = t_relief.astype(np.float64)
    t_relief[t_relief > lidar.max_range] = np.inf
    fin_r = np.isfinite(hits_relief.t) & np.isfinite(t_relief)
    none_r = ~np.isfinite(hits_relief.t) & ~np.isfinite(t_relief)
    d_relief = np.abs(np.where(fin_r, hits_relief.t - t_relief, 0.0))
    relief_agreement = {
        f"{int(100 * tol)}cm" if tol >= 0.1 else f"{int(1000 * tol)}mm": float(
            (none_r | (fin_r & (d_relief < tol))).mean()
        )
        for tol in (0.01, 0.1, 0.5)
    }

    # The real sweep (rolling shutter, moving actors and ego, cylinders, foliage) against the
    # brute-force reference.
    hits, _ = src.cast(frame)
    ref_agreement: float | None = None
    ref_max_diff: float | None = None
    if reference:
        ref, _ = src.cast(frame, method="reference")
        same_none = np.isfinite(ref.t) == np.isfinite(hits.t)
        fin = np.isfinite(ref.t) & np.isfinite(hits.t)
        d_ref = np.abs(np.where(fin, ref.t - hits.t, 0.0))
        ref_agreement = float((same_none & (d_ref < 1e-3)).mean())
        ref_max_diff = float(d_ref.max())

    from scenegym.scene import ACTOR_CLASSES

    ped, cyc = ACTOR_CLASSES.index("pedestrian"), ACTOR_CLASSES.index("cyclist")
    owners = prims.owner[hits.prim[hits.prim >= 0]]
    vru_returns = {
        name: int(np.isin(owners, np.flatnonzero(scene.classes == k)).sum())
        for name, k in (("pedestrian", ped), ("cyclist", cyc))
    }
    threads = numba.get_num_threads()
    par = make_lidar_source(
        scene.map, scene.boxes, scene.valid, scene.z, scene.classes, scene.ego_index, lidar, 0,
        ground=level,
    )  # fmt: skip
    par.parallel = True
    origins, headings = src.sensor_poses(frame)
    kwargs = {
        "column_times": src.column_times,
        "foliage_key": 1,
        "foliage_density": lidar.foliage_density,
        "ground": src.ground,
    }
    args = (prims, origins, headings, src.beam_angles, src.azimuths, float(lidar.max_range))
    sweep_fields = (frame, hits, prims)
    calls = {
        "ours": lambda: src.cast(frame),
        "ours_sloped": lambda: sloped.cast(frame),
        "embree": lambda: rc.cast_rays(rays),
        "embree_relief": lambda: rc_relief.cast_rays(rays),
        "embree_relief_1t": lambda: rc_relief1.cast_rays(rays),
        "full": lambda: src.sweep(frame),
        "ours_parallel": lambda: par.cast(frame),
        "embree_1t": lambda: rc1.cast_rays(rays),
        "primitives": lambda: src.primitives(frame),
        "sensor_poses": lambda: src.sensor_poses(frame),
        "kernel": lambda: cast_rays(*args, **kwargs),  # type: ignore[arg-type]
        "finish": lambda: src._finish(*sweep_fields, noise=True),
    }
    timings, cpu_times = _time_blocks(calls, repeat)
    ms = {k: statistics.median(v) for k, v in timings.items()}
    cpu = {k: statistics.median(v) for k, v in cpu_times.items()}
    best = {k: min(v) for k, v in timings.items()}
    ours_rps = n_rays / (ms["ours"] * 1e-3)
    embree_rps = n_rays / (ms["embree_relief"] * 1e-3)
    n_actor_parts = int((prims.owner >= 0).sum())
    return {
        "scene": source,
        "frame": frame,
        "rolling_shutter": bool(lidar.rolling_shutter),
        "actors_valid": int(scene.valid[frame].sum()) - 1,
        "actors_moving": int(np.unique(prims.owner[prims.moving & (prims.owner >= 0)]).size),
        "actors_added": added,
        "pedestrians": int((scene.valid[frame] & (scene.classes == ped)).sum()),
        "cyclists": int((scene.valid[frame] & (scene.classes == cyc)).sum()),
        "pedestrians_added": added_peds,
        "cyclists_added": added_cyc,
        "vru_returns": vru_returns,
        "boxes": len(prims),
        "actor_parts": n_actor_parts,
        "structures": len(prims) - n_actor_parts,
        "cylinders": int((prims.kind == CYLINDER).sum()),
        "foliage": int((prims.kind == FOLIAGE).sum()),
        "triangles": int(tris.shape[0]),
        "rays": n_rays,
        "relief_triangles": int(relief_t.shape[0]),
        "ours_ms": ms["ours"],
        "embree_ms": ms["embree_relief"],
        "embree_flat_ground_ms": ms["embree"],
        "embree_relief_1thread_ms": ms["embree_relief_1t"],
        "full_sweep_ms": ms["full"],
        "sloped_terrain_ms": ms["ours_sloped"],
        "sloped_terrain_grade": float(sloped.ground.terrain.grade),  # type: ignore[union-attr]
        "ours_parallel_ms": ms["ours_parallel"],
        "embree_1thread_ms": ms["embree_relief_1t"],
        "embree_flat_ground_1thread_ms": ms["embree_1t"],
        "breakdown_ms": {
            "primitives": ms["primitives"],
            "sensor_poses": ms["sensor_poses"],
            "cast_kernel_with_windows": ms["kernel"],
            "finish": ms["finish"],
        },
        "lidar_vs_embree_1thread": ms["embree_relief_1t"] / ms["ours"],
        "cpu_ms": {
            k: cpu[k] for k in ("ours", "full", "embree_relief_1t", "embree_1t", "kernel", "finish")
        },
        "lidar_vs_embree_1thread_cpu": cpu["embree_relief_1t"] / cpu["ours"],
        "full_sweep_vs_embree_1thread_cpu": cpu["embree_relief_1t"] / cpu["full"],
        "full_sweep_best_ms": best["full"],
        "lidar_parallel_vs_embree": ms["embree"] / ms["ours_parallel"],
        "lidar_vs_embree_best": best["embree_relief"] / best["ours"],
        "full_sweep_vs_embree_best": best["embree_relief"] / best["full"],
        "numba_threads": threads,
        "load_average_1min": os.getloadavg()[0],
        "ours_best_ms": best["ours"],
        "embree_best_ms": best["embree_relief"],
        "ours_rays_per_s": ours_rps,
        "embree_rays_per_s": embree_rps,
        "lidar_vs_embree": ours_rps / embree_rps,
        "full_sweep_vs_embree": ms["embree_relief"] / ms["full"],
        "lidar_vs_embree_flat_ground": ms["embree"] / ms["ours"],
        "full_sweep_vs_embree_flat_ground": ms["embree"] / ms["full"],
        "hit_agreement": agreement,
        "relief_hit_agreement": relief_agreement,
        "max_range_diff_m": float(diff[both_hit].max()) if both_hit.any() else 0.0,
        "reference_agreement": ref_agreement,
        "reference_max_range_diff_m": ref_max_diff,
        "returns_fraction": float(np.isfinite(hits.t).mean()),
        "target": 10.0,
        "meets_target": bool(ours_rps / embree_rps >= 10.0),
        "full_sweep_target": 5.0,
        "meets_full_sweep_target": bool(ms["embree_relief"] / ms["full"] >= 5.0),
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
    br = r["breakdown_ms"]
    lines = [
        f"LiDAR sweep, paper preset: {r['rays']} rays, scene {r['scene']}, frame {r['frame']}, "
        f"rolling shutter {'on' if r['rolling_shutter'] else 'off'}",
        f"  {r['actors_valid']} actors ({r['actors_added']} added, {r['actors_moving']} moving; "
        f"{r['pedestrians']} pedestrians, {r['pedestrians_added']} added, {r['cyclists']} "
        f"cyclists, {r['cyclists_added']} added; rays hitting them {r['vru_returns']}), "
        f"{r['actor_parts']} actor boxes + {r['structures']} structure primitives "
        f"({r['cylinders']} cylinders, {r['foliage']} crowns) = {r['boxes']}, "
        f"{r['triangles']} triangles + {r['relief_triangles']} of the ground relief",
        f"{'caster':<28}{'ms (median)':>12}{'ms (best)':>11}{'Mrays/s':>10}",
        f"{'ours (numba, 1 thread)':<28}{r['ours_ms']:>12.2f}{r['ours_best_ms']:>11.2f}"
        f"{r['ours_rays_per_s'] / 1e6:>10.1f}",
        f"{'Open3D RaycastingScene':<28}{r['embree_ms']:>12.2f}{r['embree_best_ms']:>11.2f}"
        f"{r['embree_rays_per_s'] / 1e6:>10.1f}",
        f"{'Open3D, flat ground':<28}{r['embree_flat_ground_ms']:>12.2f}",
        f"{'ours, {} numba threads'.format(r['numba_threads']):<28}{r['ours_parallel_ms']:>12.2f}",
        f"{'Open3D, 1 thread':<28}{r['embree_1thread_ms']:>12.2f}",
        f"{'ours, full sweep (noise..)':<28}{r['full_sweep_ms']:>12.2f}{r['full_sweep_best_ms']:>11.2f}",
        f"{'ours, sloped terrain':<28}{r['sloped_terrain_ms']:>12.2f}"
        f"   ({100 * r['sloped_terrain_grade']:.1f}% steepest grade; not given to Open3D)",
        f"  where the time goes (ms): primitives {br['primitives']:.2f}, sensor poses "
        f"{br['sensor_poses']:.2f}, windows + cast {br['cast_kernel_with_windows']:.2f}, finish "
        f"{br['finish']:.2f}",
        f"lidar_vs_embree = {r['lidar_vs_embree']:.2f}x (target 10x), full sweep vs Embree cast = "
        f"{r['full_sweep_vs_embree']:.2f}x (target 5x), hits agree with Embree (1 cm) on "
        f"{100 * r['hit_agreement']:.3f}% of rays on a flat ground, with the relief on "
        + ", ".join(f"{100 * v:.2f}% ({k})" for k, v in r["relief_hit_agreement"].items())
        + (
            f", with the reference (1 mm) on {100 * r['reference_agreement']:.3f}%"
            if r["reference_agreement"] is not None
            else ""
        ),
        f"CPU time (ms): ours {r['cpu_ms']['ours']:.2f}, full sweep {r['cpu_ms']['full']:.2f}, "
        f"Embree 1 thread {r['cpu_ms']['embree_relief_1t']:.2f}: ratios "
        f"{r['lidar_vs_embree_1thread_cpu']:.1f}x, {r['full_sweep_vs_embree_1thread_cpu']:.1f}x",
        f"flat-ground Embree: lidar {r['lidar_vs_embree_flat_ground']:.2f}x, full sweep "
        f"{r['full_sweep_vs_embree_flat_ground']:.2f}x",
        f"(best-of-run ratios {r['lidar_vs_embree_best']:.1f}x, {r['full_sweep_vs_embree_best']:.1f}x; "
        f"1-min load average {r['load_average_1min']:.1f} on {os.cpu_count()} CPUs: other "
        "processes disturb timings)",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--no-bev", action="store_true", help="skip the BEV parts (b), (c)")
    parser.add_argument(
        "--no-reference", action="store_true", help="skip the brute-force reference check"
    )
    args = parser.parse_args(argv)
    lidar = run_lidar_bench(repeat=10 if args.quick else 30, reference=not args.no_reference)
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
