"""Sharded Parquet datasets of generated scenes (DESIGN.md sections 9-10).

``generate_dataset`` writes a directory (``scenegym generate``), ``open_dataset`` reads it back as
``Scene`` objects, and ``SceneDataset`` serves training samples to a torch ``DataLoader``.
"""

from __future__ import annotations

from typing import Any

from scenegym.dataset.errors import ChecksumError, DatasetError, SchemaVersionError, ShardError
from scenegym.dataset.manifest import GenerateConfig, read_manifest, scene_seed
from scenegym.dataset.reader import StoredDataset, open_dataset
from scenegym.dataset.schema import ROW_GROUP_FRAMES, SCHEMA_VERSION
from scenegym.dataset.writer import GenerateResult, encode_shard, generate_dataset, write_shard
from scenegym.targets import A_MAX, make_targets

__all__ = [
    "A_MAX",
    "ChecksumError",
    "DatasetError",
    "SchemaVersionError",
    "ShardError",
    "GenerateConfig",
    "GenerateResult",
    "ROW_GROUP_FRAMES",
    "SCHEMA_VERSION",
    "SceneDataset",
    "StoredDataset",
    "encode_shard",
    "generate_dataset",
    "make_sample",
    "make_targets",
    "open_dataset",
    "read_manifest",
    "scene_seed",
    "write_shard",
]


def __getattr__(name: str) -> Any:
    # torch is imported only by those who need training samples (keeps the CLI quick).
    if name in ("SceneDataset", "make_sample"):
        from scenegym.dataset import samples

        return getattr(samples, name)
    raise AttributeError(f"module 'scenegym.dataset' has no attribute {name!r}")
