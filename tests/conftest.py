"""Shared fixtures: one hand-built ``Scene`` factory, the hand-built dataset, random geometry,
and for the learner a tiny model, a tiny generated dataset and synthetic training batches.

Tests get the helpers as fixtures that return functions or values (``scene_factory``,
``hand_scene``, ``write_hand_dataset``, ``random_map_polygon``, ``random_pose``, ``tiny_model``,
``tiny_model_args``, ``tiny_data``, ``synthetic_batch``, ``repo_root``), so that no test module
imports another. They are session-scoped and stateless, so module-scoped fixtures may use them too.
"""

from __future__ import annotations

import fcntl
import math
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
import torch
from shapely.geometry import LineString, Polygon

from agents.config import ModelConfig
from scenegym.dataset import GenerateConfig, SceneDataset, encode_shard
from scenegym.dataset.manifest import MANIFEST_NAME, dumps, shard_paths, write_atomic
from scenegym.dataset.writer import _build_manifest
from scenegym.presets import LidarConfig, get_preset
from scenegym.scene import MAP_LAYERS, MapLayers, Scene, Structures
from scenegym.sensors import make_lidar_source

LidarFn = Callable[[int], tuple[np.ndarray, np.ndarray]]


def _share_the_cores() -> None:
    """Under xdist, give each worker (and the processes it starts) its share of the cores:
    with torch's default of one thread per core, ``-n 2`` on 2 cores runs 4 spinning threads
    and the learner's tests slow down several times. (numba's pool is left alone: sizing it
    per worker made numba refuse its own configuration in later tests.)"""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers <= 1:
        return
    share = max(1, (os.cpu_count() or 1) // workers)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # the processes tests start
        os.environ.setdefault(var, str(share))
    torch.set_num_threads(share)


_share_the_cores()

REPO = Path(__file__).resolve().parents[1]

#: A network small enough for the tests (a few ms per step), and the same as CLI flags.
TINY_MODEL = ModelConfig(widths=(8, 12, 16), fpn_channels=12, traj_hidden=32, roi_samples=(4, 4))
TINY_MODEL_ARGS = [
    "--model.widths",
    "8",
    "12",
    "16",
    "--model.fpn-channels",
    "12",
    "--model.traj-hidden",
    "32",
    "--model.roi-samples",
    "4",
    "4",
]


def build_map(
    layers: Mapping[str, Any] | None = None, structures: Structures | None = None
) -> MapLayers:
    """A ``MapLayers`` from some of the ``MAP_LAYERS`` (the others empty) and structures."""
    layers = dict(layers or {})
    unknown = sorted(set(layers) - set(MAP_LAYERS))
    if unknown:
        raise ValueError(f"unknown map layers {unknown}; expected some of {list(MAP_LAYERS)}")
    full = {name: layers.get(name, shapely.GeometryCollection()) for name in MAP_LAYERS}
    return MapLayers(full, structures if structures is not None else Structures.empty())


class CachedLidar:
    """Memoizes a LiDAR source so that tests reading a sweep twice cast it once."""

    def __init__(self, source: LidarFn) -> None:
        self.source, self.cache = source, {}
        # The sensor's column firing times (rolling shutter), read by ``Scene.lidar``.
        self.column_times = getattr(source, "column_times", None)

    def __call__(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        if frame not in self.cache:
            self.cache[frame] = self.source(frame)
        rng, inten = self.cache[frame]
        return rng.copy(), inten.copy()


def build_scene(
    boxes: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    layers: Mapping[str, Any] | MapLayers | None = None,
    structures: Structures | None = None,
    lidar: LidarConfig | LidarFn | None = None,
    beam_angles: np.ndarray | None = None,
    azimuths: np.ndarray | None = None,
    sensor_offset: np.ndarray | None = None,
    cache_lidar: bool = False,
    parked: np.ndarray | None = None,
    classes: np.ndarray | None = None,
    z: np.ndarray | None = None,
    speeds: np.ndarray | float | None = None,
    actor_ids: np.ndarray | None = None,
    ego_index: int = 0,
    scenario: str = "test",
    seed: int = 0,
    preset: str = "cpu",
    metadata: dict[str, Any] | None = None,
) -> Scene:
    """A hand-built ``Scene`` around ``boxes`` (float64 ``[F, A, 5]``, NaN where not valid).

    Args:
        valid: bool ``[F, A]``; default: where the box is finite.
        layers: a ``MapLayers``, or some of the ``MAP_LAYERS`` (the others empty); default: an
            empty map.
        structures: the map's static structures (with a layer dict); default: none.
        lidar: a ``LidarConfig`` (the real sensor, ``make_lidar_source`` seeded with ``seed``;
            its beam, azimuth and mount tables), or a ``frame -> (range, intensity)`` callable
            (then ``beam_angles``, ``azimuths`` and ``sensor_offset`` are required), or None for
            a scene without a sensor.
        cache_lidar: memoize the sweeps (``CachedLidar``).
        parked: bool ``[A]``; default: none parked.
        classes: int ``[A]``; default: all cars (0).
        z: ``[A, 2]`` ``(z_bottom, h)``; default: ``(0, 1.6)`` for every actor.
        speeds: ``[F, A]`` or one number for every entry; default: 0.
        actor_ids: int ``[A]``; default: ``0 .. A-1``.
        metadata: default: empty.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    f, a = boxes.shape[:2]
    valid = np.isfinite(boxes).all(axis=-1) if valid is None else np.asarray(valid, dtype=bool)
    if isinstance(layers, MapLayers):
        if structures is not None:
            raise ValueError("pass structures with a layer dict, not with a MapLayers")
        scene_map = layers
    else:
        scene_map = build_map(layers, structures)
    z = np.tile([0.0, 1.6], (a, 1)) if z is None else np.asarray(z, dtype=np.float64)
    classes = np.zeros(a, np.int64) if classes is None else np.asarray(classes, dtype=np.int64)
    if speeds is None or np.isscalar(speeds):
        speeds = np.full((f, a), 0.0 if speeds is None else float(speeds))
    source: LidarFn | None
    if isinstance(lidar, LidarConfig):
        if beam_angles is not None or azimuths is not None or sensor_offset is not None:
            raise ValueError("a LidarConfig brings its own beam, azimuth and mount tables")
        source = make_lidar_source(scene_map, boxes, valid, z, classes, ego_index, lidar, seed)
        beam_angles, azimuths = lidar.beam_angles(), lidar.azimuths()
        sensor_offset = np.array([lidar.mount_x, 0.0, lidar.mount_height])
    elif lidar is not None:
        if beam_angles is None or azimuths is None or sensor_offset is None:
            raise ValueError("a LiDAR callable needs beam_angles, azimuths and sensor_offset")
        source = lidar
    else:
        source = None
    if cache_lidar and source is not None:
        source = CachedLidar(source)
    return Scene(
        scenario=scenario,
        seed=seed,
        preset=preset,
        map=scene_map,
        boxes=boxes,
        valid=valid,
        parked=np.zeros(a, dtype=bool) if parked is None else np.asarray(parked, dtype=bool),
        z=z,
        classes=classes,
        actor_ids=np.arange(a, dtype=np.int64)
        if actor_ids is None
        else np.asarray(actor_ids, np.int64),
        speeds=np.asarray(speeds, dtype=np.float64),
        ego_index=ego_index,
        lidar_source=source,
        beam_angles=None if beam_angles is None else np.asarray(beam_angles, dtype=np.float64),
        azimuths=None if azimuths is None else np.asarray(azimuths, dtype=np.float64),
        sensor_offset=None if sensor_offset is None else np.asarray(sensor_offset, np.float64),
        metadata={} if metadata is None else dict(metadata),
    )


def _hand_scene(seed: int = 0, n_frames: int = 45, n_actors: int = 6) -> Scene:
    """A straight two-way road with a parking strip, moving cars, one parked car, two buildings.

    The real cpu LiDAR (memoized), scenario ``urban``; actor 1 appears late, actor 2 leaves
    early, the last actor is parked on the strip (off-road by design).
    """
    rng = np.random.default_rng(seed)
    layers = {
        "drivable": shapely.box(-200, -7, 200, 7),
        "lane_surfaces": shapely.MultiPolygon([shapely.box(-200, -7, 200, 7)]),
        "lane_boundaries": shapely.MultiLineString(
            [[(-200, -7), (200, -7)], [(-200, 7), (200, 7)]]
        ),
        "markings": shapely.LineString([(-200, 0), (200, 0)]),
        "centerlines": shapely.MultiLineString(
            [[(-200, -3.5), (200, -3.5)], [(200, 3.5), (-200, 3.5)]]
        ),
        "parking": shapely.box(-200, 7, 200, 10),
        "sidewalks": shapely.box(-200, 10, 200, 13),
    }
    structures = Structures(
        np.array([[5.0, 20.0, 12.0, 8.0, 0.1], [-15.0, -18.0, 6.0, 6.0, 0.0]]),
        np.array([[0.0, 9.0], [0.0, 4.0]]),
        np.array([5, 6], dtype=np.int64),
    )
    f, a = n_frames, n_actors
    t = np.arange(f) * 0.1
    boxes = np.zeros((f, a, 5))
    speeds = np.zeros((f, a))
    for k in range(a):
        lane_y = -3.5 if k % 2 == 0 else 3.5
        v = rng.uniform(5, 12) * (1 if k % 2 == 0 else -1)
        boxes[:, k, 0] = -20 + 9 * k + v * t
        boxes[:, k, 1] = lane_y
        boxes[:, k, 4] = 0.0 if v > 0 else np.pi
        speeds[:, k] = abs(v)
    boxes[:, 0, 0] = 8.0 * t  # the SDV
    boxes[:, 0, 1] = -3.5
    boxes[:, 0, 4] = 0.0
    speeds[:, 0] = 8.0
    parked = np.zeros(a, bool)
    parked[a - 1] = True
    boxes[:, a - 1] = [12.0, 8.5, 4.5, 1.9, 0.0]
    speeds[:, a - 1] = 0.0
    boxes[:, :, 2] = 4.5
    boxes[:, :, 3] = 1.9
    valid = np.ones((f, a), bool)
    valid[:3, 1] = False
    valid[30:, 2] = False
    boxes[~valid] = np.nan
    speeds[~valid] = np.nan
    return build_scene(
        boxes,
        valid=valid,
        layers=layers,
        structures=structures,
        lidar=get_preset("cpu").lidar,
        cache_lidar=True,
        parked=parked,
        classes=np.arange(a) % 4,
        speeds=speeds,
        actor_ids=np.arange(a, dtype=np.int64) + 100 * seed,
        scenario="urban",
        seed=seed,
        metadata={"note": "hand-built", "n": seed},
    )


def _write_hand_dataset(root: Path, scenes: list[Scene], scenes_per_shard: int = 2) -> Path:
    """Write scenes as a dataset directory the way ``generate`` does (shards, then manifest)."""
    config = GenerateConfig("urban", len(scenes), 0, "cpu", scenes_per_shard, 4.5)
    for k in range(config.n_shards):
        ids = config.shard_scenes(k)
        frames_bytes, maps_bytes = encode_shard([(i, scenes[i]) for i in ids])
        frames_path, maps_path = shard_paths(root, k)
        write_atomic(maps_path, maps_bytes)
        write_atomic(frames_path, frames_bytes)
    write_atomic(root / MANIFEST_NAME, dumps(_build_manifest(root, config)))
    return root


def _random_map_polygon(rng: np.random.Generator, extent: float = 90.0) -> shapely.Geometry:
    """A road-like region: union of buffered random polylines (many holes), plus a square
    with holes and a separate island."""
    lines = [LineString(rng.uniform(-extent, extent, (4, 2))) for _ in range(14)]
    roads = shapely.union_all(
        [ln.buffer(rng.uniform(0.05, 6.0), quad_segs=int(rng.integers(1, 6))) for ln in lines]
    )
    c = rng.uniform(-30, 30, 2)
    holes = [
        [(c[0] + 2, c[1] + 2), (c[0] + 5, c[1] + 2.5), (c[0] + 4, c[1] + 6)],
        [(c[0] - 6, c[1] - 6), (c[0] - 2, c[1] - 6.3), (c[0] - 3, c[1] - 1)],
    ]
    sq = Polygon(
        [(c[0] - 9, c[1] - 9), (c[0] + 9, c[1] - 9), (c[0] + 9, c[1] + 9), (c[0] - 9, c[1] + 9)],
        holes,
    )
    return shapely.union_all([roads, sq])


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    """``(x, y, theta)`` within 20 m of the origin, any heading."""
    return np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-np.pi, np.pi)])


@pytest.fixture(scope="session")
def scene_factory() -> Callable[..., Scene]:
    """``build_scene(boxes, *, valid=None, layers=None, structures=None, lidar=None, ...)``."""
    return build_scene


@pytest.fixture(scope="session")
def hand_scene() -> Callable[..., Scene]:
    """``hand_scene(seed=0, n_frames=45, n_actors=6)``: the straight road of the dataset tests."""
    return _hand_scene


@pytest.fixture(scope="session")
def write_hand_dataset() -> Callable[..., Path]:
    """``write_hand_dataset(root, scenes, scenes_per_shard=2)``: a dataset directory."""
    return _write_hand_dataset


@pytest.fixture(scope="session")
def random_map_polygon() -> Callable[..., shapely.Geometry]:
    """``random_map_polygon(rng, extent=90.0)``: a valid polygon region with holes."""
    return _random_map_polygon


@pytest.fixture(scope="session")
def random_pose() -> Callable[[np.random.Generator], np.ndarray]:
    """``random_pose(rng)``: an ``(x, y, theta)`` pose."""
    return _random_pose


def _synthetic_batch(b: int = 2, n_actors: int = 6, seed: int = 0, m: int | None = None) -> dict:
    """A batch with the training-sample shapes whose LiDAR shows the actors' boxes."""
    cfg = TINY_MODEL
    grid = get_preset(cfg.preset).grid
    t_f = get_preset(cfg.preset).t_future
    g = torch.Generator().manual_seed(seed)
    a_max = 64
    boxes = torch.zeros(b, a_max, 5)
    boxes[:, :n_actors, 0] = torch.rand(b, n_actors, generator=g) * 50 - 25
    boxes[:, :n_actors, 1] = torch.rand(b, n_actors, generator=g) * 50 - 25
    boxes[:, :n_actors, 2] = 4.5
    boxes[:, :n_actors, 3] = 2.0
    boxes[:, :n_actors, 4] = torch.rand(b, n_actors, generator=g) * 6 - 3
    valid = torch.zeros(b, a_max, dtype=torch.bool)
    valid[:, :n_actors] = True
    steps = torch.arange(1, t_f + 1, dtype=torch.float32)
    speed = torch.rand(b, a_max, 1, generator=g) * 1.0
    future = boxes[:, :, None].repeat(1, 1, t_f, 1)
    future[..., 0] += boxes[:, :, None, 4].cos() * speed * steps
    future[..., 1] += boxes[:, :, None, 4].sin() * speed * steps
    xs, ys = grid.cell_centers()
    cx = torch.tensor(xs, dtype=torch.float32)[:, None]
    cy = torch.tensor(ys, dtype=torch.float32)[None, :]
    occ = torch.zeros(b, *grid.shape)
    for i in range(b):
        for a in range(n_actors):
            x, y, l, w, th = boxes[i, a].tolist()
            u = math.cos(th) * (cx - x) + math.sin(th) * (cy - y)
            v = -math.sin(th) * (cx - x) + math.cos(th) * (cy - y)
            occ[i] = torch.maximum(occ[i], ((u.abs() <= l / 2) & (v.abs() <= w / 2)).float())
    lidar = occ[:, None].repeat(1, cfg.lidar_channels, 1, 1)
    raster = torch.zeros(b, cfg.map_channels if m is None else m, *grid.shape)
    raster[:, 0] = 1.0
    return {
        "lidar": lidar,
        "map": raster,
        "drivable": torch.ones(b, *grid.shape),
        "gt_boxes": boxes,
        "gt_valid": valid,
        "gt_future": future,
        "gt_future_valid": valid[:, :, None].repeat(1, 1, t_f),
        "gt_inside": torch.ones(b, a_max, t_f),
    }


#: The tiny dataset: ``(scenes, seed, duration [s])``.
TINY_DATA = (2, 0, 4.0)


def _generate_tiny(
    out: Path, scenes: int = TINY_DATA[0], seed: int = TINY_DATA[1], duration: float = TINY_DATA[2]
) -> Path:
    """``scenegym generate`` a tiny urban dataset in a subprocess (as a user would)."""
    cmd = [sys.executable, "-m", "scenegym.cli", "generate", "--scenario", "urban"]
    cmd += ["--scenes", str(scenes), "--seed", str(seed), "--out", str(out)]
    cmd += ["--duration", str(duration), "--scenes-per-shard", "2", "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"scenegym generate failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return out


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root (for subprocesses that run the package from source)."""
    return REPO


@pytest.fixture(scope="session")
def tiny_model() -> ModelConfig:
    """A ``ModelConfig`` small enough for the tests."""
    return TINY_MODEL


@pytest.fixture(scope="session")
def tiny_model_args() -> list[str]:
    """``tiny_model`` as ``agents train`` flags."""
    return list(TINY_MODEL_ARGS)


def _generator_digest() -> str:
    """A digest of the source that decides what ``scenegym generate`` writes (the package and
    the scenarios): the tiny dataset's cache key, so that a change of the world is never tested
    on data generated before it."""
    import hashlib

    h = hashlib.sha256(repr(TINY_DATA).encode())
    for path in sorted([*(REPO / "scenegym").rglob("*.py"), *(REPO / "scenarios").glob("*.toml")]):
        h.update(path.relative_to(REPO).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


@pytest.fixture(scope="session")
def tiny_data(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny generated urban dataset (2 scenes of 4 s), shared by the learner's tests.

    It is kept in pytest's cache between runs when the cache is enabled, under a digest of the
    generator's source (:func:`_generator_digest`; a cached copy that no longer opens is
    regenerated too), else in a temporary directory. The xdist workers share the cached copy: a
    file lock makes one of them generate it while the others wait.
    """
    cache = getattr(request.config, "cache", None)
    if cache is None:
        return _generate_tiny(tmp_path_factory.mktemp("tiny") / "urban")
    folder = Path(cache.mkdir(f"agents-tiny-urban-{_generator_digest()}"))
    root = folder / "urban"
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            SceneDataset(root, split="all")
        except Exception:
            shutil.rmtree(root, ignore_errors=True)
            _generate_tiny(root)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return root


@pytest.fixture(scope="session")
def synthetic_batch() -> Callable[..., dict[str, torch.Tensor]]:
    """``synthetic_batch(b=2, n_actors=6, seed=0, m=None)``: a batch with the training-sample
    shapes (tiny model, cpu preset) whose LiDAR shows the actors' boxes."""
    return _synthetic_batch
