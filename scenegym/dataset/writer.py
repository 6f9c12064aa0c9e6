"""Generate a dataset directory: scenes -> Parquet shards -> manifest (DESIGN.md sections 9-10).

The unit of work is a shard (``scenes_per_shard`` consecutive scenes). A shard depends only on the
``GenerateConfig`` and its index (scene ``i`` is generated with ``scene_seed(seed, i)``), and is
written to a temporary name then renamed, so shards are byte-identical whatever the number of
workers or the backend, and a killed run can be completed by running it again. The manifest is
written last: its presence marks a complete dataset.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from scenegym.dataset.errors import DatasetError
from scenegym.dataset.manifest import (
    FORMAT_NAME,
    MANIFEST_NAME,
    PLAN_NAME,
    GenerateConfig,
    dumps,
    read_manifest,
    scene_seed,
    sha256_file,
    shard_paths,
    write_atomic,
)
from scenegym.dataset.schema import (
    FRAMES_SCHEMA,
    MAPS_SCHEMA,
    SCHEMA_VERSION,
    frames_metadata,
    geo_metadata,
    lidar_tables,
    maps_geometries,
    read_metadata,
    scene_record,
    scene_to_tables,
    write_parquet_bytes,
)
from scenegym.scenario import load_scenario
from scenegym.scene import ACTOR_CLASSES, Scene
from scenegym.version import __version__
from scenegym.world import generate_scene

__all__ = [
    "BACKENDS",
    "GenerateResult",
    "encode_shard",
    "generate_shard_scenes",
    "write_shard",
    "generate_dataset",
]

BACKENDS = ("local", "ray")


@dataclasses.dataclass(frozen=True)
class GenerateResult:
    """What ``generate_dataset`` did.

    Attributes:
        status: ``"complete"`` (the directory was already complete: nothing done) or
            ``"generated"``.
        shards_written: indices of the shards written by this call.
        manifest: the manifest of the (now complete) directory.
    """

    status: str
    shards_written: tuple[int, ...]
    manifest: dict[str, Any]


def _class_counts(scene: Scene) -> dict[str, int]:
    counts = collections.Counter(int(c) for c in scene.classes)
    return {name: int(counts.get(i, 0)) for i, name in enumerate(ACTOR_CLASSES)}


def encode_shard(
    scenes: Iterable[tuple[int, Scene]], timings: dict[str, float] | None = None
) -> tuple[bytes, bytes]:
    """Serialize scenes into the bytes of a frames shard and a maps shard.

    Args:
        scenes: ``(scene_id, scene)`` pairs in increasing ``scene_id``; every scene must carry a
            sensor with the same beam and azimuth tables.
        timings: if given, ``"encode"`` and ``"lidar"`` seconds are added to it (the LiDAR is
            cast lazily while encoding; ``"encode"`` excludes it).

    Returns:
        ``(frames_bytes, maps_bytes)``.
    """
    frames, maps, records, geoms = [], [], [], []
    lidar = None
    for scene_id, scene in scenes:
        t0 = time.perf_counter()
        tables = lidar_tables(scene)
        if lidar is None:
            lidar = tables
        elif tables != lidar:
            raise ValueError(
                f"scene {scene_id}: its LiDAR tables differ from the first scene of the shard"
            )
        lidar_before = timings.get("lidar", 0.0) if timings is not None else 0.0
        ft, mt = scene_to_tables(scene, scene_id, timings)
        record = scene_record(scene, scene_id)
        record["class_counts"] = _class_counts(scene)
        record["n_parked"] = int(np.count_nonzero(scene.parked))
        records.append(record)
        frames.append(ft)
        maps.append(mt)
        geoms.extend(maps_geometries(mt))
        if timings is not None:  # encode excludes the LiDAR casting done while encoding
            lidar_s = timings.get("lidar", 0.0) - lidar_before
            timings["encode"] = timings.get("encode", 0.0) + time.perf_counter() - t0 - lidar_s
    if lidar is None:
        raise ValueError("a shard needs at least one scene")
    t0 = time.perf_counter()
    frames_table = pa.concat_tables(frames).replace_schema_metadata(frames_metadata(lidar, records))
    maps_table = pa.concat_tables(maps).replace_schema_metadata(geo_metadata(geoms))
    assert frames_table.schema.equals(FRAMES_SCHEMA) and maps_table.schema.equals(MAPS_SCHEMA)
    out = (
        write_parquet_bytes(frames_table, frames=True),
        write_parquet_bytes(maps_table, frames=False),
    )
    if timings is not None:
        timings["encode"] = timings.get("encode", 0.0) + time.perf_counter() - t0
    return out


def generate_shard_scenes(
    config: GenerateConfig, shard: int, timings: dict[str, float] | None = None
) -> Iterable[tuple[int, Scene]]:
    """Generate the scenes of ``shard`` lazily (one at a time, to bound memory)."""
    for index in config.shard_scenes(shard):
        t0 = time.perf_counter()
        scene = generate_scene(
            config.scenario,
            seed=scene_seed(config.seed, index),
            preset=config.preset,
            duration_s=config.duration_s,
        )
        if timings is not None:
            timings["world"] = timings.get("world", 0.0) + time.perf_counter() - t0
        yield index, scene


def _shard_complete(frames_path: Path, maps_path: Path) -> bool:
    if not (frames_path.exists() and maps_path.exists()):
        return False
    try:  # renamed files are complete; a footer that does not parse was damaged afterwards
        pq.read_metadata(frames_path)
        pq.read_metadata(maps_path)
    except (OSError, pa.ArrowException):
        return False
    return True


def write_shard(
    root: str | os.PathLike[str],
    config: GenerateConfig | dict[str, Any],
    shard: int,
    timings: dict[str, float] | None = None,
) -> bool:
    """Generate and write shard ``shard`` of ``root`` unless it is already there.

    Idempotent: both files are written to temporary names and renamed (maps first, so the frames
    file marks the shard as done). Returns True if it wrote the shard.
    """
    if isinstance(config, dict):
        config = GenerateConfig.from_dict(config)
    frames_path, maps_path = shard_paths(Path(root), shard)
    if _shard_complete(frames_path, maps_path):
        return False
    frames_bytes, maps_bytes = encode_shard(generate_shard_scenes(config, shard, timings), timings)
    t0 = time.perf_counter()
    write_atomic(maps_path, maps_bytes)
    write_atomic(frames_path, frames_bytes)
    if timings is not None:
        timings["write"] = timings.get("write", 0.0) + time.perf_counter() - t0
    return True


def _shard_entry(root: Path, config: GenerateConfig, shard: int) -> dict[str, Any]:
    frames_path, maps_path = shard_paths(root, shard)
    frames_meta = pq.read_metadata(frames_path)
    maps_meta = pq.read_metadata(maps_path)
    meta = read_metadata(frames_meta.schema.to_arrow_schema())
    scenes = config.shard_scenes(shard)
    ids = [r["scene_id"] for r in meta["scenes"]]
    if ids != list(scenes):
        raise DatasetError(f"shard {frames_path.name} holds scenes {ids}, expected {list(scenes)}")
    return {
        "index": shard,
        "frames": frames_path.relative_to(root).as_posix(),
        "maps": maps_path.relative_to(root).as_posix(),
        "scenes": [scenes.start, scenes.stop],
        "rows": frames_meta.num_rows,
        "map_rows": maps_meta.num_rows,
        "bytes": frames_path.stat().st_size,
        "map_bytes": maps_path.stat().st_size,
        "sha256": sha256_file(frames_path),
        "map_sha256": sha256_file(maps_path),
    }


def _scenario_config(name: str) -> dict[str, Any] | None:
    scenario = load_scenario(name)
    if dataclasses.is_dataclass(scenario):
        return json.loads(json.dumps(dataclasses.asdict(scenario), default=str))
    return None


def _build_manifest(root: Path, config: GenerateConfig) -> dict[str, Any]:
    shards = [_shard_entry(root, config, k) for k in range(config.n_shards)]
    return {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "config": config.to_dict(),
        "scenario_config": _scenario_config(config.scenario),
        "writer": {"scenegym": __version__, "pyarrow": pa.__version__},
        "totals": {
            "scenes": config.scenes,
            "frames": int(sum(s["rows"] for s in shards)),
            "bytes": int(sum(s["bytes"] + s["map_bytes"] for s in shards)),
        },
        "shards": shards,
    }


def _clean_temporaries(root: Path) -> None:
    for sub in ("frames", "maps", "."):
        d = root / sub
        if d.is_dir():
            for p in d.iterdir():
                if p.name.startswith(".") and ".tmp-" in p.name:
                    p.unlink(missing_ok=True)


def _prepare(root: Path, config: GenerateConfig) -> str | None:
    """Check ``root`` against ``config``; returns ``"complete"`` if there is nothing to do."""
    if root.exists() and not root.is_dir():
        raise DatasetError(f"--out {str(root)!r} exists and is not a directory")
    if (root / MANIFEST_NAME).exists():
        manifest = read_manifest(root)
        if manifest["config"] != config.to_dict():
            raise DatasetError(
                f"{str(root)!r} already holds a dataset generated with {manifest['config']}, "
                f"not {config.to_dict()}; choose another --out"
            )
        for shard in manifest["shards"]:
            for key, size_key in (("frames", "bytes"), ("maps", "map_bytes")):
                path = root / shard[key]
                if not path.exists() or path.stat().st_size != shard[size_key]:
                    raise DatasetError(
                        f"{str(root)!r} is a complete dataset whose shard {shard[key]} is missing "
                        f"or was modified; run 'scenegym info {root}' and regenerate it elsewhere"
                    )
        (root / PLAN_NAME).unlink(missing_ok=True)  # left by a run killed after the manifest
        return "complete"
    plan_path = root / PLAN_NAME
    if plan_path.exists():
        try:
            plan = json.loads(plan_path.read_text())
        except json.JSONDecodeError:
            plan = None
        if plan is not None and plan.get("config") != config.to_dict():
            raise DatasetError(
                f"{str(root)!r} holds a partial dataset started with {plan.get('config')}, "
                f"not {config.to_dict()}; re-run with those arguments or choose another --out"
            )
    elif root.exists() and any(root.iterdir()):
        raise DatasetError(
            f"--out {str(root)!r} is a non-empty directory that is not a scenegym dataset; "
            "choose an empty or new directory"
        )
    root.mkdir(parents=True, exist_ok=True)
    write_atomic(plan_path, dumps({"format": FORMAT_NAME, "config": config.to_dict()}))
    _clean_temporaries(root)
    return None


def _ray_task(root: str, config: dict[str, Any], shard: int) -> int:
    write_shard(root, config, shard)
    return shard


def _run_local(
    root: Path,
    config: GenerateConfig,
    todo: list[int],
    workers: int,
    advance: Callable[[int], None],
) -> None:
    if workers == 1 or len(todo) == 1:
        for k in todo:
            write_shard(root, config, k)
            advance(k)
        return
    import concurrent.futures as cf
    import multiprocessing as mp

    # spawn: the parent may hold threads (torch, numba) that fork would copy in a broken state.
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as pool:
        futures = {pool.submit(write_shard, str(root), config.to_dict(), k): k for k in todo}
        for fut in cf.as_completed(futures):
            fut.result()
            advance(futures[fut])


def _run_ray(
    root: Path,
    config: GenerateConfig,
    todo: list[int],
    workers: int,
    address: str | None,
    advance: Callable[[int], None],
) -> None:
    try:
        import ray
    except ImportError:
        raise DatasetError("backend 'ray' needs ray: pip install 'scenegym[ray]'") from None
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=3)(_ray_task)
        pending = {task.remote(str(root), config.to_dict(), k): k for k in todo}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                ray.get(ref)
                advance(pending.pop(ref))
    finally:
        if started:
            ray.shutdown()


def generate_dataset(
    out: str | os.PathLike[str],
    config: GenerateConfig,
    *,
    workers: int = 1,
    backend: str = "local",
    ray_address: str | None = None,
    progress: bool = True,
) -> GenerateResult:
    """Generate (or complete) the dataset directory ``out``.

    Args:
        out: the dataset directory (created if needed). A complete directory with the same
            config is left alone; a partial one is completed; anything else is refused.
        config: what to generate.
        workers: processes (local) or CPUs of the local Ray instance; does not change the bytes.
        backend: ``"local"`` (a process pool) or ``"ray"`` (one Ray task per shard; on a cluster
            ``out`` must be on a filesystem every node sees).
        ray_address: address of a running Ray cluster (``ray.init(address=...)``); None starts a
            local instance with ``workers`` CPUs.
        progress: show a tqdm bar (scenes) on stderr.

    Raises:
        ValueError: bad ``workers`` or ``backend``.
        DatasetError: ``out`` holds something else.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    root = Path(out)
    if _prepare(root, config) == "complete":
        return GenerateResult("complete", (), read_manifest(root))
    todo = [k for k in range(config.n_shards) if not _shard_complete(*shard_paths(root, k))]
    from tqdm.auto import tqdm

    done_scenes = config.scenes - sum(len(config.shard_scenes(k)) for k in todo)
    with tqdm(
        total=config.scenes,
        initial=done_scenes,
        unit="scene",
        desc=f"generate {config.scenario}",
        disable=not progress,
        file=sys.stderr,
    ) as bar:

        def advance(k: int) -> None:
            bar.update(len(config.shard_scenes(k)))

        if backend == "local":
            _run_local(root, config, todo, int(workers), advance)
        else:
            _run_ray(root, config, todo, int(workers), ray_address, advance)
    manifest = _build_manifest(root, config)
    write_atomic(root / MANIFEST_NAME, dumps(manifest))
    (root / PLAN_NAME).unlink(missing_ok=True)
    return GenerateResult("generated", tuple(todo), manifest)
