"""``SceneDataset``: ``TrainingSample`` records (BEV inputs and targets) from a dataset directory."""

from __future__ import annotations

import collections
import math
import os
from typing import Any

import numpy as np
import torch

from scenegym.bev import featurize
from scenegym.dataset.reader import StoredDataset, open_dataset
from scenegym.presets import Preset, get_preset
from scenegym.records import Targets, TrainingSample
from scenegym.scene import Scene
from scenegym.sweeps import SweepHistory
from scenegym.targets import A_MAX, make_targets, sample_frames

__all__ = ["A_MAX", "SPLITS", "SceneDataset", "make_sample", "make_targets", "split_scenes"]

SPLITS = ("train", "val", "all")


def split_scenes(n_scenes: int, split: str, val_fraction: float) -> list[int]:
    """Scene indices of a split: the last ``round(val_fraction * n)`` scenes are ``val``.

    Every scene has its own seed, so the last scenes are as random as any; splitting by scene
    keeps all frames of a scene on one side. With ``val_fraction > 0`` and at least two scenes,
    ``val`` holds at least one scene and ``train`` at least one.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {list(SPLITS)}, got {split!r}")
    if not (isinstance(val_fraction, (int, float)) and 0.0 <= val_fraction < 1.0):
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction!r}")
    n_val = int(round(val_fraction * n_scenes))
    if val_fraction > 0 and n_scenes >= 2:
        n_val = min(max(n_val, 1), n_scenes - 1)
    if split == "all":
        return list(range(n_scenes))
    if split == "val":
        return list(range(n_scenes - n_val, n_scenes))
    return list(range(n_scenes - n_val))


def make_sample(
    scene: Scene,
    frame: int,
    preset: Preset | str,
    scene_index: int = 0,
    a_max: int = A_MAX,
    sweeps: dict[int, np.ndarray] | None = None,
) -> TrainingSample:
    """The training sample of ``frame`` of ``scene`` (BEV tensors via ``scenegym.bev.featurize``).

    ``sweeps`` optionally holds ``scene.lidar(f)`` point clouds by frame (a cache shared by
    consecutive samples); the sample is the same with or without it.

    Returns:
        the validated :class:`~scenegym.records.TrainingSample` (torch tensors).
    """
    preset = get_preset(preset)
    bev = featurize(scene, frame, preset, sweeps=sweeps)
    targets = make_targets(
        scene, frame, preset.grid, preset.t_future, np.asarray(bev.drivable), a_max=a_max
    )
    tensors: dict[str, Any] = {key: torch.from_numpy(value) for key, value in targets.items()}
    return TrainingSample(
        lidar=torch.from_numpy(np.asarray(bev.lidar, dtype=np.float32)),
        map=torch.from_numpy(np.asarray(bev.map, dtype=np.float32)),
        drivable=torch.from_numpy(np.asarray(bev.drivable, dtype=np.float32)),
        targets=Targets(**tensors, n_actors=targets.n_actors),
        scene_index=torch.tensor(int(scene_index), dtype=torch.int64),
        frame=torch.tensor(int(frame), dtype=torch.int64),
    ).validate()


class SceneDataset(torch.utils.data.Dataset):
    """Training samples of a dataset directory, split by scene.

    Sample ``k`` is frame ``frame`` of scene ``scene_index`` (``self.index[k]``); frames are
    ``T_h-1 .. F-1-T_f`` every ``stride`` frames. Shard checksums are verified when the dataset is
    opened, so a corrupted shard fails here with a message naming it (``ChecksumError``).

    Scenes are decoded on demand and the last few are kept per process (each DataLoader worker
    has its own cache); a sampler that visits samples of one scene together reads less.

    Args:
        root: dataset directory (or an opened ``StoredDataset``).
        split: ``"train"``, ``"val"`` or ``"all"`` (see ``split_scenes``).
        preset: BEV preset; None uses the dataset's preset.
        stride: sample every ``stride``-th frame.
        val_fraction: fraction of scenes held out for ``val``.
        a_max: actor slots per sample.
        scene_cache: scenes kept decoded per process.
        verify: check shard checksums on open.
    """

    def __init__(
        self,
        root: str | os.PathLike[str] | StoredDataset,
        split: str = "train",
        preset: Preset | str | None = None,
        stride: int = 1,
        val_fraction: float = 0.1,
        a_max: int = A_MAX,
        scene_cache: int = 4,
        verify: bool = True,
    ) -> None:
        self.store = root if isinstance(root, StoredDataset) else open_dataset(root, verify=verify)
        if isinstance(root, StoredDataset) and verify:
            self.store.verify()
        self.preset = get_preset(self.store.config.preset if preset is None else preset)
        if isinstance(a_max, bool) or int(a_max) != a_max or a_max < 1:
            raise ValueError(f"a_max must be a positive integer, got {a_max!r}")
        self.a_max = int(a_max)
        self.split = split
        self.scenes = split_scenes(len(self.store), split, val_fraction)
        frames = self.store.scene_frames()
        t_h, t_f = self.preset.t_history, self.preset.t_future
        self.index: list[tuple[int, int]] = [
            (s, f) for s in self.scenes for f in sample_frames(frames[s], t_h, t_f, stride)
        ]
        self._cache_size = max(1, int(scene_cache))
        self._scenes: collections.OrderedDict[int, Scene] = collections.OrderedDict()
        # Samples read in order share T_h - 1 of their T_h sweeps.
        self._sweeps = SweepHistory(self.preset.t_history, capacity=4 * self.preset.t_history)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_scenes"] = collections.OrderedDict()
        return state

    def __len__(self) -> int:
        return len(self.index)

    def scene(self, index: int) -> Scene:
        """Scene ``index`` of the dataset (cached)."""
        hit = self._scenes.get(index)
        if hit is not None:
            self._scenes.move_to_end(index)
            return hit
        scene = self.store.scene(index)
        self._scenes[index] = scene
        while len(self._scenes) > self._cache_size:
            self._scenes.popitem(last=False)
        return scene

    def __getitem__(self, k: int) -> TrainingSample:
        if not -len(self) <= k < len(self):
            raise IndexError(f"sample index {k} out of range for {len(self)} samples")
        scene_index, frame = self.index[k]
        scene = self.scene(scene_index)
        sweeps = self._sweeps.window(scene, frame, key=scene_index)
        return make_sample(scene, frame, self.preset, scene_index, self.a_max, sweeps=sweeps)

    def samples_per_scene(self) -> float:
        return len(self) / max(1, len(self.scenes)) if self.scenes else math.nan
