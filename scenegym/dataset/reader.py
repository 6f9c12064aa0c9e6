"""Read a dataset directory back: manifest, checksums, and ``Scene`` reconstruction."""

from __future__ import annotations

import collections
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from scenegym.dataset.errors import ChecksumError, DatasetError, ShardError
from scenegym.dataset.manifest import GenerateConfig, read_manifest, sha256_file
from scenegym.dataset.schema import (
    ROW_GROUP_FRAMES,
    decode_map,
    decode_range_image,
    decode_scene_metadata,
    read_metadata,
)
from scenegym.scene import ACTOR_CLASSES, MapLayers, Scene

__all__ = ["StoredDataset", "open_dataset"]

_ACTOR_COLUMNS = [
    "actor_boxes",
    "actor_z",
    "actor_class",
    "actor_id",
    "actor_valid",
    "actor_parked",
    "actor_speed",
]


def _flat(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """Values of a (possibly nested) list column as one flat numpy array, slices respected."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    while pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        arr = arr.flatten()
    return arr.to_numpy(zero_copy_only=False)


class _StoredLidar:
    """``frame -> (range [B, Az] float32 m, intensity [B, Az] uint8)`` reading a stored scene."""

    def __init__(
        self,
        store: StoredDataset,
        shard: int,
        row0: int,
        n_frames: int,
        column_times: np.ndarray | None = None,
    ) -> None:
        self.store, self.shard, self.row0, self.n_frames = store, shard, row0, n_frames
        #: float64 ``[Az]`` firing time of each column from the frame time [s].
        self.column_times = column_times

    def __call__(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        if not 0 <= int(frame) < self.n_frames:
            raise ValueError(f"frame must be in [0, {self.n_frames}), got {frame}")
        row = self.row0 + int(frame)
        cm, inten = self.store._lidar_row_group(self.shard, row // ROW_GROUP_FRAMES)
        k = row % ROW_GROUP_FRAMES
        return decode_range_image(cm[k]), inten[k].copy()


class StoredDataset:
    """A dataset directory opened for reading (see ``open_dataset``).

    Attributes:
        root: the directory.
        manifest: the parsed ``manifest.json``.
        config: the ``GenerateConfig`` it was generated from.
    """

    def __init__(self, root: str | os.PathLike[str], *, verify: bool = True, cache: int = 16):
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.config = GenerateConfig.from_dict(self.manifest["config"])
        self._cache_size = int(cache)
        self._init_caches()
        if verify:
            self.verify()

    # Pickling: file handles and caches stay behind (DataLoader workers, AsyncVectorEnv).
    def __getstate__(self) -> dict[str, Any]:
        return {"root": self.root, "manifest": self.manifest, "cache": self._cache_size}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.root = state["root"]
        self.manifest = state["manifest"]
        self.config = GenerateConfig.from_dict(self.manifest["config"])
        self._cache_size = state["cache"]
        self._init_caches()

    def _init_caches(self) -> None:
        self._lock = threading.Lock()
        self._files: dict[int, pq.ParquetFile] = {}
        self._meta: dict[int, dict[str, Any]] = {}
        self._lidar_cache: collections.OrderedDict[tuple[int, int], Any] = collections.OrderedDict()

    @property
    def shards(self) -> list[dict[str, Any]]:
        return list(self.manifest["shards"])

    def shard_name(self, shard: int) -> str:
        return self.manifest["shards"][shard]["frames"]

    def verify(self, shards: list[int] | None = None) -> None:
        """Check the sha256 of every file of ``shards`` (all by default) against the manifest.

        Raises:
            ChecksumError: naming the first shard file that does not match.
            DatasetError: a shard file is missing.
        """
        entries = self.manifest["shards"]
        for k in range(len(entries)) if shards is None else shards:
            entry = entries[k]
            for key, sha_key in (("frames", "sha256"), ("maps", "map_sha256")):
                path = self.root / entry[key]
                if not path.exists():
                    raise ShardError(f"shard {entry[key]} of {str(self.root)!r} is missing")
                digest = sha256_file(path)
                if digest != entry[sha_key]:
                    raise ChecksumError(
                        f"shard {entry[key]} of {str(self.root)!r} is corrupted: sha256 {digest} "
                        f"does not match the manifest's {entry[sha_key]}"
                    )

    def _file(self, shard: int) -> pq.ParquetFile:
        f = self._files.get(shard)
        if f is None:
            name = self.shard_name(shard)
            try:
                f = pq.ParquetFile(self.root / name)
            except (OSError, pa.ArrowException) as e:
                raise ShardError(f"shard {name} of {str(self.root)!r} is unreadable: {e}") from e
            self._files[shard] = f
        return f

    def shard_metadata(self, shard: int) -> dict[str, Any]:
        """The ``scenegym`` schema metadata of frames shard ``shard`` (LiDAR tables, scenes)."""
        meta = self._meta.get(shard)
        if meta is None:
            meta = read_metadata(self._file(shard).schema_arrow)
            rows = 0
            for rec in meta["scenes"]:
                rec["row0"] = rows
                rows += rec["n_frames"]
            self._meta[shard] = meta
        return meta

    def _read(self, shard: int, row0: int, n: int, columns: list[str]) -> pa.Table:
        f = self._file(shard)
        groups = list(range(row0 // ROW_GROUP_FRAMES, (row0 + n - 1) // ROW_GROUP_FRAMES + 1))
        try:
            table = f.read_row_groups(groups, columns=columns)
        except (OSError, pa.ArrowException) as e:
            raise ShardError(
                f"shard {self.shard_name(shard)} of {str(self.root)!r} is unreadable: {e}"
            ) from e
        return table.slice(row0 - groups[0] * ROW_GROUP_FRAMES, n)

    def _lidar_row_group(self, shard: int, group: int) -> tuple[np.ndarray, np.ndarray]:
        key = (shard, group)
        with self._lock:
            hit = self._lidar_cache.get(key)
            if hit is not None:
                self._lidar_cache.move_to_end(key)
                return hit
        lidar = self.shard_metadata(shard)["lidar"]
        shape = (-1, lidar["n_beams"], lidar["n_azimuth"])
        try:
            table = self._file(shard).read_row_group(group, columns=["range_cm", "intensity"])
        except (OSError, pa.ArrowException) as e:
            raise ShardError(
                f"shard {self.shard_name(shard)} of {str(self.root)!r} is unreadable: {e}"
            ) from e
        cm = _flat(table.column("range_cm")).reshape(shape)
        inten = _flat(table.column("intensity")).reshape(shape)
        with self._lock:
            self._lidar_cache[key] = (cm, inten)
            while len(self._lidar_cache) > self._cache_size:
                self._lidar_cache.popitem(last=False)
        return cm, inten

    def __len__(self) -> int:
        return int(self.config.scenes)

    @property
    def n_scenes(self) -> int:
        return len(self)

    def _locate(self, index: int) -> tuple[int, dict[str, Any]]:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise ValueError(f"scene index must be an integer, got {index!r}")
        if not 0 <= int(index) < len(self):
            raise ValueError(f"scene index must be in [0, {len(self)}), got {index}")
        shard = int(index) // self.config.scenes_per_shard
        for rec in self.shard_metadata(shard)["scenes"]:
            if rec["scene_id"] == int(index):
                return shard, rec
        raise DatasetError(f"scene {index} is not in shard {self.shard_name(shard)}")

    def scene_info(self, index: int) -> dict[str, Any]:
        """The stored record of scene ``index`` (seed, n_frames, n_actors, ego_index, ...)."""
        return dict(self._locate(index)[1])

    def scene_map(self, index: int) -> MapLayers:
        """The vector map of scene ``index``, decoded from its WKB rows."""
        shard, _ = self._locate(index)
        entry = self.manifest["shards"][shard]
        path = self.root / entry["maps"]
        try:
            table = pq.read_table(path, filters=[("scene_id", "=", int(index))])
        except (OSError, pa.ArrowException) as e:
            raise ShardError(
                f"shard {entry['maps']} of {str(self.root)!r} is unreadable: {e}"
            ) from e
        return decode_map(table)

    def scene(self, index: int) -> Scene:
        """Reconstruct scene ``index``; its LiDAR is decoded lazily from the stored range images.

        Ranges come back quantized to 1 cm; everything else is bit-exact.
        """
        shard, rec = self._locate(index)
        f, a = int(rec["n_frames"]), int(rec["n_actors"])
        table = self._read(shard, rec["row0"], f, _ACTOR_COLUMNS)
        lidar = self.shard_metadata(shard)["lidar"]
        boxes = _flat(table.column("actor_boxes")).astype(np.float64).reshape(f, a, 5)
        valid = _flat(table.column("actor_valid")).astype(np.bool_).reshape(f, a)
        speeds = _flat(table.column("actor_speed")).astype(np.float64).reshape(f, a)
        z = _flat(table.column("actor_z")).astype(np.float64).reshape(f, a, 2)[0]
        classes = _flat(table.column("actor_class")).astype(np.int64).reshape(f, a)[0]
        ids = _flat(table.column("actor_id")).astype(np.int64).reshape(f, a)[0]
        parked = _flat(table.column("actor_parked")).astype(np.bool_).reshape(f, a)[0]
        return Scene(
            scenario=rec["scenario"],
            seed=int(rec["seed"]),
            preset=rec["preset"],
            map=self.scene_map(index),
            boxes=boxes,
            valid=valid,
            parked=parked,
            z=z.copy(),
            classes=classes.copy(),
            actor_ids=ids.copy(),
            speeds=speeds,
            ego_index=int(rec["ego_index"]),
            dt=float(rec.get("dt", 0.1)),
            lidar_source=_StoredLidar(
                self,
                shard,
                rec["row0"],
                f,
                np.asarray(lidar["column_offsets_s"], dtype=np.float64),
            ),
            beam_angles=np.asarray(lidar["beam_angles"], dtype=np.float64),
            azimuths=np.asarray(lidar["azimuths"], dtype=np.float64),
            sensor_offset=np.asarray(lidar["sensor_offset"], dtype=np.float64),
            metadata=decode_scene_metadata(rec.get("metadata", {})),
        )

    def scene_frames(self) -> list[int]:
        """Number of frames of every scene, in scene order."""
        out = []
        for k in range(len(self.manifest["shards"])):
            out += [int(r["n_frames"]) for r in self.shard_metadata(k)["scenes"]]
        return out

    def summary(self) -> dict[str, Any]:
        """Scenes, frames, actors per class, parked actors and bytes on disk."""
        classes = dict.fromkeys(ACTOR_CLASSES, 0)
        parked = 0
        frames = 0
        for k in range(len(self.manifest["shards"])):
            for rec in self.shard_metadata(k)["scenes"]:
                frames += int(rec["n_frames"])
                parked += int(rec.get("n_parked", 0))
                for name, n in rec.get("class_counts", {}).items():
                    classes[name] = classes.get(name, 0) + int(n)
        size = sum(
            (self.root / s[key]).stat().st_size
            for s in self.manifest["shards"]
            for key in ("frames", "maps")
        )
        return {
            "scenario": self.config.scenario,
            "preset": self.config.preset,
            "scenes": len(self),
            "shards": len(self.manifest["shards"]),
            "frames": frames,
            "actors_per_class": classes,
            "actors": int(sum(classes.values())),
            "parked": parked,
            "bytes": int(size),
            "bytes_per_frame": size / max(frames, 1),
        }


def open_dataset(
    root: str | os.PathLike[str], *, verify: bool = True, cache: int = 16
) -> StoredDataset:
    """Open a dataset directory written by ``scenegym generate``.

    Args:
        root: the directory.
        verify: check every shard's sha256 against the manifest now.
        cache: decoded LiDAR row groups kept in memory (``ROW_GROUP_FRAMES`` frames each).

    Raises:
        FileNotFoundError: ``root`` does not exist.
        DatasetError: not a scenegym dataset, incomplete, or a shard is missing.
        ChecksumError: a shard is corrupted (the message names it).
        SchemaVersionError: written with another schema version.
    """
    return StoredDataset(root, verify=verify, cache=cache)
