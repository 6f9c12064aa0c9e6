"""Stored sweeps keep the rolling shutter's per-point time and ring; old datasets are refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from scenegym.dataset import SchemaVersionError, open_dataset
from scenegym.dataset.manifest import MANIFEST_NAME
from scenegym.dataset.schema import SCHEMA_VERSION
from scenegym.presets import get_preset


def test_stored_sweeps_keep_time_ring_and_deskew(hand_scene, write_hand_dataset, tmp_path: Path):
    scene = hand_scene(seed=3, n_frames=12, n_actors=4)
    root = write_hand_dataset(tmp_path / "ds", [scene], scenes_per_shard=1)
    stored = open_dataset(root).scene(0)
    lidar = get_preset("cpu").lidar
    np.testing.assert_array_equal(stored.column_times, lidar.column_times())
    frame = 6
    want = scene.lidar(frame, fields=True, deskew=True)
    got = stored.lidar(frame, fields=True, deskew=True)
    assert got.shape == want.shape and got.shape[1] == 6
    np.testing.assert_array_equal(got[:, 4:], want[:, 4:])  # time and ring exactly
    assert np.abs(got[:, :3] - want[:, :3]).max() < 0.01  # ranges stored to 1 cm
    assert got[:, 4].min() >= -0.05 and got[:, 4].max() < 0.05
    assert set(np.unique(got[:, 5]).astype(int)) <= set(range(lidar.n_beams))


@pytest.mark.parametrize("old", [1, 3])
def test_an_old_dataset_is_refused_naming_both_versions(
    hand_scene, write_hand_dataset, tmp_path: Path, old: int
):
    # Version 4 stores the traffic lights' stop lines (the BEV traffic_lights channel).
    assert SCHEMA_VERSION == 4
    root = write_hand_dataset(tmp_path / "old", [hand_scene(n_frames=8, n_actors=4)], 1)
    manifest = json.loads((root / MANIFEST_NAME).read_text())
    manifest["schema_version"] = old
    (root / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(SchemaVersionError, match=rf"version {old}\b.*reads version 4"):
        open_dataset(root)
