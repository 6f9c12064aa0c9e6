"""Generate a dataset directory: scenes -> Parquet shards -> manifest (DESIGN.md sections 9-10).

The unit of work is a shard (``scenes_per_shard`` consecutive scenes). A shard depends only on the
``GenerateConfig`` and its index (scene ``i`` is generated with ``scene_seed(seed, i)``), and is
written to a temporary name then renamed, so shards are byte-identical whatever the number of
workers or the backend, and a killed run can be completed by running it again. The manifest is
written last: its presence marks a complete dataset.

Before anything is written every argument is checked and the scenario resolved; the plan marker
then records the directory's identity (the config and the scenario's resolved content), and a
re-run with another identity is refused, naming what differs. Workers run the resolved scenario,
not its file, so editing the file during a run changes nothing. Pool workers die with the
process that started them (``PR_SET_PDEATHSIG`` on Linux, and a thread watching the parent).
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import ctypes
import dataclasses
import importlib
import importlib.util
import json
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from scenegym.cli_support import OutputPathError, check_output_path
from scenegym.dataset.errors import DatasetError
from scenegym.dataset.manifest import (
    FORMAT_NAME,
    MANIFEST_NAME,
    PLAN_NAME,
    GenerateConfig,
    differences,
    dumps,
    identity,
    read_manifest,
    read_plan,
    scene_seed,
    sha256_file,
    shard_name,
    shard_paths,
    summarize_differences,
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
from scenegym.progress import progress as progress_bar
from scenegym.scenario import Scenario, load_scenario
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
#: Shards queued per worker beyond the one it runs (bounds memory for huge datasets).
_QUEUED_PER_WORKER = 2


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
    config: GenerateConfig,
    shard: int,
    timings: dict[str, float] | None = None,
    *,
    scenario: Scenario | None = None,
) -> Iterable[tuple[int, Scene]]:
    """Generate the scenes of ``shard`` lazily (one at a time, to bound memory).

    ``scenario`` is the resolved ``config.scenario`` (loaded now if None).
    """
    resolved = load_scenario(config.scenario) if scenario is None else scenario
    for index in config.shard_scenes(shard):
        t0 = time.perf_counter()
        scene = generate_scene(
            resolved,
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


def no_hugepage_advice() -> bool:
    """Stop numpy advising transparent huge pages for its large arrays in this process, unless
    ``NUMPY_MADVISE_HUGEPAGE`` is set (then numpy's choice stands). Returns whether numpy still
    advises them.

    A scene allocates a few hundred MB of arrays for its map rasters (0.1 m cells over the whole
    map). Where the kernel's ``transparent_hugepage/defrag`` is ``madvise`` (common on VMs), a
    page fault in an advised region compacts memory synchronously when no huge page is free
    (numpy/numpy#31590): allocating and touching 30 MB measured 6-810 ms with the advice and
    15-20 ms without it on the project's 2-core machine. The setting changes no array's values.
    """
    multiarray: Any = importlib.import_module("numpy._core.multiarray")
    if "NUMPY_MADVISE_HUGEPAGE" not in os.environ:
        multiarray._set_madvise_hugepage(False)
    return bool(multiarray._get_madvise_hugepage())


def write_shard(
    root: str | os.PathLike[str],
    config: GenerateConfig | dict[str, Any],
    shard: int,
    timings: dict[str, float] | None = None,
    *,
    scenario: Scenario | None = None,
) -> bool:
    """Generate and write shard ``shard`` of ``root`` unless it is already there.

    Idempotent: both files are written to temporary names and renamed (maps first, so the frames
    file marks the shard as done). ``scenario`` is the resolved ``config.scenario`` (loaded now
    if None). Returns True if it wrote the shard.
    """
    if isinstance(config, dict):
        config = GenerateConfig.from_dict(config)
    frames_path, maps_path = shard_paths(Path(root), shard)
    no_hugepage_advice()
    if _shard_complete(frames_path, maps_path):
        return False
    scenes = generate_shard_scenes(config, shard, timings, scenario=scenario)
    frames_bytes, maps_bytes = encode_shard(scenes, timings)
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


def _scenario_config(scenario: str | Scenario) -> dict[str, Any]:
    """The resolved content of a scenario as JSON values (part of a directory's identity)."""
    resolved = load_scenario(scenario) if isinstance(scenario, str) else scenario
    return json.loads(json.dumps(dataclasses.asdict(resolved), default=str))


def _build_manifest(
    root: Path, config: GenerateConfig, scenario_config: dict[str, Any] | None = None
) -> dict[str, Any]:
    shards = [_shard_entry(root, config, k) for k in range(config.n_shards)]
    if scenario_config is None:
        scenario_config = _scenario_config(config.scenario)
    return {
        "format": FORMAT_NAME,
        "schema_version": SCHEMA_VERSION,
        "config": config.to_dict(),
        "scenario_config": scenario_config,
        "writer": {"scenegym": __version__, "pyarrow": pa.__version__},
        "totals": {
            "scenes": config.scenes,
            "frames": int(sum(s["rows"] for s in shards)),
            "bytes": int(sum(s["bytes"] + s["map_bytes"] for s in shards)),
        },
        "shards": shards,
    }


def _is_temporary(name: str) -> bool:
    return name.startswith(".") and ".tmp-" in name


def _clean_temporaries(root: Path) -> None:
    for sub in ("frames", "maps", "."):
        d = root / sub
        if d.is_dir():
            for p in d.iterdir():
                if _is_temporary(p.name):
                    p.unlink(missing_ok=True)


def _has_shards(root: Path) -> bool:
    """Whether any shard file (complete or not, temporaries aside) is under ``root``."""
    for sub in ("frames", "maps"):
        d = root / sub
        if d.is_dir() and any(not _is_temporary(p.name) for p in d.iterdir()):
            return True
    return False


def _check_out(root: Path) -> None:
    """Refuse an ``out`` that cannot be a writable directory, before anything is written."""
    try:
        check_output_path(root, directory=True, label="--out")
    except OutputPathError as e:
        raise DatasetError(str(e)) from None


def _refusal(root: Path, kind: str, lines: list[str], advice: str) -> DatasetError:
    return DatasetError(
        f"--out {str(root)!r} {kind} generated with other settings: "
        f"{summarize_differences(lines)}; {advice}"
    )


def _prepare(root: Path, config: GenerateConfig, scenario_config: dict[str, Any]) -> str | None:
    """Check ``root`` against ``config`` and the scenario's content, then create it and write its
    plan; returns ``"complete"`` if there is nothing to do (then nothing is written)."""
    _check_out(root)
    current = identity(config, scenario_config)
    delete = f"or delete {str(root)!r} to regenerate it with these settings"
    if (root / MANIFEST_NAME).exists():
        manifest = read_manifest(root)
        recorded = {
            "config": manifest.get("config"),
            "scenario_config": manifest.get("scenario_config"),
        }
        lines = differences(recorded, current)
        if lines:
            raise _refusal(
                root, "already holds a dataset", lines, f"choose another --out, {delete}"
            )
        for shard in manifest["shards"]:
            for key, size_key in (("frames", "bytes"), ("maps", "map_bytes")):
                path = root / shard[key]
                if not path.exists() or path.stat().st_size != shard[size_key]:
                    raise DatasetError(
                        f"{str(root)!r} is a complete dataset whose shard {shard[key]} is missing "
                        f"or was modified; run 'scenegym info {root}' and regenerate it elsewhere"
                    )
        with contextlib.suppress(OSError):  # left by a run killed after the manifest
            (root / PLAN_NAME).unlink(missing_ok=True)
        return "complete"
    plan = read_plan(root)
    if plan is not None and _has_shards(root):
        if "scenario_config" not in plan or "config" not in plan:
            raise DatasetError(
                f"--out {str(root)!r} holds a partial dataset whose plan does not record the "
                "scenario's content (written by an older scenegym, or damaged), so its shards "
                f"cannot be checked against these settings; choose another --out, {delete}"
            )
        lines = differences(plan, current)
        if lines:
            raise _refusal(
                root,
                "holds a partial dataset",
                lines,
                f"re-run with the settings it was started with to complete it, choose another "
                f"--out, {delete}",
            )
    elif plan is None and root.exists() and any(root.iterdir()):
        raise DatasetError(
            f"--out {str(root)!r} is a non-empty directory that is not a scenegym dataset; "
            "choose an empty or new directory"
        )
    # A plan without shards (a run stopped before its first shard) is simply replaced.
    record = {"format": FORMAT_NAME, **current}
    try:
        root.mkdir(parents=True, exist_ok=True)
        write_atomic(root / PLAN_NAME, dumps(record))
    except OSError as e:
        where = f" ({e.filename})" if e.filename and str(e.filename) != str(root) else ""
        raise DatasetError(
            f"--out {str(root)!r} cannot be created or written: {e.strerror or e}{where}"
        ) from None
    _clean_temporaries(root)
    return None


_PR_SET_PDEATHSIG = 1


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(parent: int) -> None:
    """Pool worker start-up: die with the parent, leave Ctrl-C to it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
    if os.getppid() != parent:  # the parent died before the death signal was armed
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _stop_pool(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """Cancel what is queued and terminate the workers now (an error or a signal)."""
    procs = list((pool._processes or {}).values())  # taken before shutdown forgets them
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.terminate()
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
    # Let the pool's manager thread see its workers gone and close its wake-up pipe before the
    # interpreter exits: concurrent.futures' exit hook would otherwise write to that pipe while
    # the thread closes it (Python 3.11: "OSError: Bad file descriptor" and a traceback).
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        with contextlib.suppress(Exception):
            manager.join(timeout=5)


def _ray_task(root: str, config: dict[str, Any], shard: int, scenario: Scenario) -> int:
    write_shard(root, config, shard, scenario=scenario)
    return shard


def _run_local(
    root: Path,
    config: GenerateConfig,
    scenario: Scenario,
    todo: list[int],
    workers: int,
    advance: Callable[[int], None],
) -> None:
    size = min(workers, len(todo))
    if size <= 1:
        for k in todo:
            write_shard(root, config, k, scenario=scenario)
            advance(k)
        return
    # spawn: the parent may hold threads (torch, numba) that fork would copy in a broken state.
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=size,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_worker_init,
        initargs=(os.getpid(),),
    )
    try:
        shards = iter(todo)
        pending: dict[concurrent.futures.Future[bool], int] = {}

        def submit() -> None:
            k = next(shards, None)
            if k is not None:
                fut = pool.submit(write_shard, str(root), config.to_dict(), k, scenario=scenario)
                pending[fut] = k

        for _ in range(size * (1 + _QUEUED_PER_WORKER)):
            submit()
        while pending:
            done, _ = concurrent.futures.wait(
                pending, return_when=concurrent.futures.FIRST_COMPLETED
            )
            for fut in sorted(done, key=pending.__getitem__):
                fut.result()
                advance(pending.pop(fut))
                submit()
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _run_ray(
    root: Path,
    config: GenerateConfig,
    scenario: Scenario,
    todo: list[int],
    workers: int,
    address: str | None,
    advance: Callable[[int], None],
) -> None:
    try:
        import ray
    except ImportError as e:  # installed (checked before anything was written) but broken
        raise DatasetError(f"backend 'ray' could not import ray: {e}") from None
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=3)(_ray_task)
        cpus = int(ray.cluster_resources().get("CPU", workers))
        shards = iter(todo)
        pending: dict[Any, int] = {}

        def submit() -> None:
            k = next(shards, None)
            if k is not None:
                pending[task.remote(str(root), config.to_dict(), k, scenario)] = k

        for _ in range(max(cpus, 1) * (1 + _QUEUED_PER_WORKER)):
            submit()
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                ray.get(ref)
                advance(pending.pop(ref))
                submit()
    finally:
        if started:
            ray.shutdown()


def _remaining_shards(root: Path, config: GenerateConfig) -> list[int]:
    """Shards not yet complete under ``root``: one listing per folder, and the footers of only
    the shards present (so that a fresh run of millions of shards starts at once)."""
    present = []
    for sub in ("frames", "maps"):
        d = root / sub
        present.append(set(os.listdir(d)) if d.is_dir() else set())
    frames_names, maps_names = present
    todo = []
    for k in range(config.n_shards):
        name = shard_name(k)
        if name in frames_names and name in maps_names and _shard_complete(*shard_paths(root, k)):
            continue
        todo.append(k)
    return todo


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
        out: the dataset directory (created if needed). A complete directory of the same config
            and scenario content is left alone; a partial one is completed; anything else (another
            config, an edited scenario file, a foreign directory) is refused.
        config: what to generate.
        workers: processes (local) or CPUs of the local Ray instance; does not change the bytes.
        backend: ``"local"`` (a process pool) or ``"ray"`` (one Ray task per shard; on a cluster
            ``out`` must be on a filesystem every node sees).
        ray_address: address of a running Ray cluster (``ray.init(address=...)``); None starts a
            local instance with ``workers`` CPUs.
        progress: show a progress bar (scenes) on stderr.

    Every argument is checked, and the scenario resolved, before anything is written.

    Raises:
        ValueError: bad ``workers``, ``backend`` or ``config`` (a scene too short for a training
            sample, an unknown or invalid scenario), the message naming the field.
        DatasetError: ``out`` cannot be created or written, holds something else, or holds a
            dataset of another config or scenario content (the message names what differs).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend (--backend) must be one of {list(BACKENDS)}, got {backend!r}")
    integral = isinstance(workers, (int, np.integer)) or (
        isinstance(workers, float) and workers.is_integer()
    )
    if isinstance(workers, bool) or not integral or workers < 1:
        raise ValueError(f"workers (--workers) must be a positive integer, got {workers!r}")
    workers = int(workers)
    if not isinstance(config, GenerateConfig):
        raise ValueError(f"config must be a GenerateConfig, got {type(config).__name__}")
    config.check_generate()
    scenario = load_scenario(config.scenario)
    if backend == "ray" and importlib.util.find_spec("ray") is None:
        raise DatasetError("backend 'ray' needs ray: pip install 'scenegym[ray]'")
    scenario_config = _scenario_config(scenario)
    root = Path(out)
    if _prepare(root, config, scenario_config) == "complete":
        return GenerateResult("complete", (), read_manifest(root))
    todo = _remaining_shards(root, config)
    remaining = set(todo)
    done_scenes = sum(
        len(config.shard_scenes(k)) for k in range(config.n_shards) if k not in remaining
    )
    with progress_bar(
        total=config.scenes,
        initial=done_scenes,
        unit="scene",
        desc=f"generate {Path(config.scenario).stem}",
        disable=not progress,
        file=sys.stderr,
    ) as bar:

        def advance(k: int) -> None:
            bar.update(len(config.shard_scenes(k)))

        if backend == "local":
            _run_local(root, config, scenario, todo, workers, advance)
        elif todo:
            _run_ray(root, config, scenario, todo, workers, ray_address, advance)
    manifest = _build_manifest(root, config, scenario_config)
    write_atomic(root / MANIFEST_NAME, dumps(manifest))
    (root / PLAN_NAME).unlink(missing_ok=True)
    return GenerateResult("generated", tuple(todo), manifest)
