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
from scenegym.presets import PRESETS, get_preset
from scenegym.world import n_frames_for

__all__ = [
    "FLAGS",
    "MANIFEST_NAME",
    "MAX_DURATION_S",
    "MAX_SCENES",
    "PLAN_NAME",
    "GenerateConfig",
    "differences",
    "identity",
    "read_plan",
    "summarize_differences",
    "scene_seed",
    "sha256_file",
    "write_atomic",
    "read_manifest",
    "shard_name",
    "shard_paths",
]

MANIFEST_NAME = "manifest.json"
#: Written first by ``generate``: marks a partial directory and its ``identity`` (the arguments
#: and the scenario's resolved content it was started with).
PLAN_NAME = ".scenegym-generate.json"
FORMAT_NAME = "scenegym-dataset"


def scene_seed(seed: int, index: int) -> int:
    """Seed of scene ``index`` of a dataset generated with ``seed`` (independent of workers).

    Uses NumPy's ``SeedSequence(seed, spawn_key=(index,))`` so that nearby indices give unrelated
    streams. Returns an int in ``[0, 2**31)``.
    """
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(index),))
    return int(ss.generate_state(1, dtype=np.uint32)[0] >> 1)


#: Most scenes one directory may hold (a larger dataset: several directories).
MAX_SCENES = 10**7
#: Longest scene ``generate`` makes [s] (``scenegym.world.generate_scene``'s limit).
MAX_DURATION_S = 600.0
#: The ``scenegym generate`` flag of each ``GenerateConfig`` field, for messages.
FLAGS = {
    "scenario": "--scenario",
    "scenes": "--scenes",
    "seed": "--seed",
    "preset": "--preset",
    "scenes_per_shard": "--scenes-per-shard",
    "duration_s": "--duration",
}


def _field(name: str) -> str:
    return f"{name} ({FLAGS[name]})" if name in FLAGS else name


def _integer(name: str, value: Any, lo: int, hi: int | None = None) -> int:
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if isinstance(value, float) and value.is_integer():
        ok = True
    if not ok or value < lo or (hi is not None and value > hi):
        allowed = f"an integer in [{lo}, {hi}]" if hi is not None else f"an integer >= {lo}"
        raise ValueError(f"{_field(name)} must be {allowed}, got {value!r}")
    return int(value)


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """What a dataset is generated from; everything that changes the bytes of a shard (with the
    content of the scenario, recorded beside it: see ``identity``).

    Attributes:
        scenario: scenario name (or TOML path) passed to ``scenegym.world.generate_scene``.
        scenes: number of scenes, in [1, ``MAX_SCENES``].
        seed: dataset seed; scene ``i`` uses ``scene_seed(seed, i)``.
        preset: ``"cpu"`` or ``"paper"``.
        scenes_per_shard: scenes per shard (the last shard may hold fewer).
        duration_s: length of each scene [s], in (0, ``MAX_DURATION_S``]; ``generate`` also
            needs ``min_duration_s`` (see ``check_generate``).
    """

    scenario: str
    scenes: int
    seed: int
    preset: str = "cpu"
    scenes_per_shard: int = 8
    duration_s: float = 20.0

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, str) or not self.scenario:
            raise ValueError(
                f"{_field('scenario')} must be a non-empty name, got {self.scenario!r}"
            )
        set_ = object.__setattr__
        set_(self, "scenes", _integer("scenes", self.scenes, 1, MAX_SCENES))
        set_(self, "seed", _integer("seed", self.seed, 0))
        if self.preset not in PRESETS:
            raise ValueError(
                f"{_field('preset')} must be one of {sorted(PRESETS)}, got {self.preset!r}"
            )
        set_(self, "scenes_per_shard", _integer("scenes_per_shard", self.scenes_per_shard, 1))
        d = self.duration_s
        number = isinstance(d, (int, float, np.integer, np.floating)) and not isinstance(d, bool)
        if not (number and math.isfinite(d) and 0 < d <= MAX_DURATION_S):
            raise ValueError(
                f"{_field('duration_s')} must be a number of seconds in (0, {MAX_DURATION_S:g}], "
                f"got {d!r}"
            )
        set_(self, "duration_s", float(d))

    @property
    def n_shards(self) -> int:
        return -(-self.scenes // self.scenes_per_shard)

    @property
    def n_frames(self) -> int:
        """Frames of every scene (``scenegym.world.n_frames_for(duration_s)``)."""
        return n_frames_for(self.duration_s)

    @property
    def min_duration_s(self) -> float:
        """Shortest ``duration_s`` whose scenes have a training sample with this preset: ``T_h +
        T_f + 1`` frames (the history, the current frame's future and one more)."""
        preset = get_preset(self.preset)
        return (preset.t_history + preset.t_future + 1) * preset.dt

    def check_generate(self) -> None:
        """Checks that only generating needs (an existing directory may predate them).

        Raises:
            ValueError: ``duration_s`` gives fewer than ``T_h + T_f + 1`` frames per scene.
        """
        preset = get_preset(self.preset)
        need = preset.t_history + preset.t_future + 1
        if self.n_frames < need:
            raise ValueError(
                f"{_field('duration_s')} must be at least {self.min_duration_s:.1f} s with preset "
                f"{self.preset!r} (T_h + T_f + 1 = {need} frames of {preset.dt:g} s, so that a "
                f"scene holds a training sample), got {self.duration_s:g}"
            )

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


def identity(config: GenerateConfig, scenario_config: dict[str, Any]) -> dict[str, Any]:
    """What a dataset directory holds: the config and the resolved content of its scenario.

    Runs of equal identities write the same bytes; ``generate`` records the identity in the plan
    before the first shard, and in the manifest, and refuses to add to a directory of another.
    """
    return {"config": config.to_dict(), "scenario_config": scenario_config}


def _leaves(value: Any, prefix: str) -> dict[str, Any]:
    if isinstance(value, dict) and value:
        out: dict[str, Any] = {}
        for key in value:
            out.update(_leaves(value[key], f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: value}


_ABSENT = object()


def differences(recorded: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """What differs between two ``identity`` records, one line per field, config fields first.

    A record's ``scenario_config`` of None (a manifest written before it was recorded) is not
    compared.
    """
    out = []
    old_cfg, new_cfg = recorded.get("config") or {}, current.get("config") or {}
    for name in dict.fromkeys([*new_cfg, *old_cfg]):
        a, b = old_cfg.get(name, _ABSENT), new_cfg.get(name, _ABSENT)
        if a != b:
            out.append(f"{_field(name)} is {_show(a)} in the directory, {_show(b)} now")
    old_sc, new_sc = recorded.get("scenario_config"), current.get("scenario_config")
    if old_sc is not None and new_sc is not None and old_sc != new_sc:
        old_leaves, new_leaves = _leaves(old_sc, ""), _leaves(new_sc, "")
        for name in dict.fromkeys([*new_leaves, *old_leaves]):
            a, b = old_leaves.get(name, _ABSENT), new_leaves.get(name, _ABSENT)
            if a != b:
                out.append(f"the scenario's {name} is {_show(a)} in the directory, {_show(b)} now")
    return out


def _show(value: Any) -> str:
    return "absent" if value is _ABSENT else repr(value)


def summarize_differences(lines: list[str], limit: int = 3) -> str:
    """``differences`` in one line: the first ``limit`` and how many more."""
    text = "; ".join(lines[:limit])
    if len(lines) > limit:
        text += f" (and {len(lines) - limit} more)"
    return text


def read_plan(root: Path) -> dict[str, Any] | None:
    """The plan of a partial directory (None if there is none); ``{}`` if it does not parse."""
    path = Path(root) / PLAN_NAME
    try:
        plan = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}
    return plan if isinstance(plan, dict) else {}


def shard_name(shard: int) -> str:
    """File name of shard ``shard`` (the same in ``frames/`` and ``maps/``)."""
    return f"shard-{shard:05d}.parquet"


def shard_paths(root: Path, shard: int) -> tuple[Path, Path]:
    """``(frames, maps)`` paths of shard ``shard`` under ``root``."""
    name = shard_name(shard)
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
