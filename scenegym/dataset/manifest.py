"""Generation config, manifest and atomic file writes of a dataset directory."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np

from scenegym.dataset.errors import DatasetError, SchemaVersionError
from scenegym.dataset.schema import SCHEMA_VERSION
from scenegym.presets import PRESETS

__all__ = [
    "MANIFEST_NAME",
    "PLAN_NAME",
    "GenerateConfig",
    "scene_seed",
    "sha256_file",
    "write_atomic",
    "read_manifest",
    "shard_paths",
]

MANIFEST_NAME = "manifest.json"
#: Written first by ``generate``: marks a partial directory and the arguments it was started with.
PLAN_NAME = ".scenegym-generate.json"
FORMAT_NAME = "scenegym-dataset"


def scene_seed(seed: int, index: int) -> int:
    """Seed of scene ``index`` of a dataset generated with ``seed`` (independent of workers).

    Uses NumPy's ``SeedSequence(seed, spawn_key=(index,))`` so that nearby indices give unrelated
    streams. Returns an int in ``[0, 2**31)``.
    """
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(index),))
    return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1)


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """What a dataset is generated from; everything that changes the bytes of a shard.

    Attributes:
        scenario: scenario name (or TOML path) passed to ``scenegym.world.generate_scene``.
        scenes: number of scenes.
        seed: dataset seed; scene ``i`` uses ``scene_seed(seed, i)``.
        preset: ``"cpu"`` or ``"paper"``.
        scenes_per_shard: scenes per shard (the last shard may hold fewer).
        duration_s: length of each scene [s].
    """

    scenario: str
    scenes: int
    seed: int
    preset: str = "cpu"
    scenes_per_shard: int = 8
    duration_s: float = 20.0

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str) or not self.scenario:
            raise ValueError(f"scenario must be a non-empty name, got {self.scenario!r}")
        if int(self.scenes) != self.scenes or self.scenes < 1:
            raise ValueError(f"scenes must be a positive integer, got {self.scenes!r}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if int(self.scenes_per_shard) != self.scenes_per_shard or self.scenes_per_shard < 1:
            raise ValueError(
                f"scenes_per_shard must be a positive integer, got {self.scenes_per_shard!r}"
            )
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be positive [s], got {self.duration_s!r}")
        object.__setattr__(self, "duration_s", float(self.duration_s))

    @property
    def n_shards(self) -> int:
        return -(-self.scenes // self.scenes_per_shard)

    def shard_scenes(self, shard: int) -> range:
        """Global scene indices of ``shard``."""
        if not 0 <= shard < self.n_shards:
            raise ValueError(f"shard must be in [0, {self.n_shards}), got {shard}")
        start = shard * self.scenes_per_shard
        return range(start, min(start + self.scenes_per_shard, self.scenes))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> GenerateConfig:
        names = {f.name for f in dataclasses.fields(GenerateConfig)}
        return GenerateConfig(**{k: v for k, v in d.items() if k in names})


def shard_paths(root: Path, shard: int) -> tuple[Path, Path]:
    """``(frames, maps)`` paths of shard ``shard`` under ``root``."""
    name = f"shard-{shard:05d}.parquet"
    return root / "frames" / name, root / "maps" / name


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary name beside ``path``, fsync, then rename over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    try:  # make the rename durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def dumps(obj: Any) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode()


def read_manifest(root: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check ``manifest.json`` of a dataset directory.

    Raises:
        FileNotFoundError: ``root`` does not exist.
        DatasetError: ``root`` is not a (complete) scenegym dataset.
        SchemaVersionError: the manifest has another schema version.
    """
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"dataset directory {str(root)!r} does not exist")
    if not root.is_dir():
        raise DatasetError(f"{str(root)!r} is not a directory")
    path = root / MANIFEST_NAME
    if not path.exists():
        if (root / PLAN_NAME).exists():
            raise DatasetError(
                f"{str(root)!r} is an incomplete scenegym dataset (generation was interrupted); "
                "re-run the same 'scenegym generate' command to complete it"
            )
        raise DatasetError(f"{str(root)!r} is not a scenegym dataset (no {MANIFEST_NAME})")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{str(path)!r} is not valid JSON: {e}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise DatasetError(
            f"{str(path)!r} is not a scenegym manifest (format {FORMAT_NAME!r} expected)"
        )
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise SchemaVersionError(
            f"{str(root)!r} has schema version {version!r}, but this scenegym reads version "
            f"{SCHEMA_VERSION}; regenerate the dataset with this version"
        )
    return manifest
