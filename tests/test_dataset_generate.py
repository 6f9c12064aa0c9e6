"""``scenegym generate`` on generated scenes: byte-identical shards whatever the workers or the
backend, kill-and-resume, idempotence, refusals, and the readers on real scenes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scenegym.dataset import GenerateConfig, generate_dataset, open_dataset, scene_seed
from scenegym.dataset.cli import generate_main, info_main
from scenegym.dataset.manifest import MANIFEST_NAME, PLAN_NAME

# Short scenes keep this quick: 4.0 s = 40 frames, enough for T_h + T_f + a few samples.
ARGS = ["--scenario", "urban", "--scenes", "3", "--seed", "5", "--scenes-per-shard", "1"]
ARGS += ["--duration", "4.0", "--quiet"]
CONFIG = GenerateConfig("urban", 3, 5, "cpu", 1, 4.0)


def files_of(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` by relative path."""
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "clean"
    assert generate_main([*ARGS, "--out", str(out)]) == 0
    return out


def test_clean_run_layout(clean: Path) -> None:
    names = set(files_of(clean))
    assert names == {MANIFEST_NAME} | {
        f"{kind}/shard-{k:05d}.parquet" for kind in ("frames", "maps") for k in range(3)
    }
    ds = open_dataset(clean)
    assert ds.manifest["config"] == CONFIG.to_dict()
    assert ds.manifest["scenario_config"]["name"] == "urban"
    for i in range(3):
        scene = ds.scene(i)
        assert scene.seed == scene_seed(5, i) and scene.scenario == "urban"
        assert scene.n_frames == 40


def test_stored_scene_equals_generated(clean: Path) -> None:
    from scenegym.world import generate_scene

    stored = open_dataset(clean).scene(1)
    ref = generate_scene("urban", seed=scene_seed(5, 1), preset="cpu", duration_s=4.0)
    valid = ref.valid
    np.testing.assert_array_equal(stored.valid, valid)
    np.testing.assert_array_equal(stored.boxes[valid], ref.boxes[valid])
    np.testing.assert_array_equal(stored.speeds[valid], ref.speeds[valid])
    for name in ("parked", "z", "classes", "actor_ids"):
        np.testing.assert_array_equal(getattr(stored, name), getattr(ref, name))
    assert stored.ego_index == ref.ego_index
    for frame in (0, 17, 39):
        r_s, i_s = stored.range_image(frame)
        r_r, i_r = ref.range_image(frame)
        assert np.max(np.abs(r_s - r_r)) <= 0.005 + 1e-5
        np.testing.assert_array_equal(i_s, i_r)
    assert stored.map.drivable.equals(ref.map.drivable)


def test_two_workers_same_bytes(clean: Path, tmp_path: Path) -> None:
    out = tmp_path / "w2"
    assert generate_main([*ARGS, "--out", str(out), "--workers", "2"]) == 0
    assert files_of(out) == files_of(clean)


def test_complete_directory_does_nothing(clean: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = {p: p.stat().st_mtime_ns for p in clean.rglob("*")}
    assert generate_main([*ARGS, "--out", str(clean)]) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in clean.rglob("*")} == before


def test_killed_run_resumes_to_same_bytes(clean: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "scenegym.cli", "generate", *ARGS, "--out", str(out)]
    proc = subprocess.Popen(cmd, start_new_session=True)
    deadline = time.monotonic() + 120
    try:  # kill it as soon as the first shard exists (mid-run: the others are not written)
        while not list((out / "frames").glob("shard-*.parquet")):
            assert proc.poll() is None, "generate ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert not (out / MANIFEST_NAME).exists() and (out / PLAN_NAME).exists()
    with pytest.raises(ValueError, match="incomplete"):
        open_dataset(out)
    # a kill in the middle of a write leaves a temporary file; a damaged final file is redone
    (out / "maps").mkdir(exist_ok=True)
    (out / "frames" / ".shard-00002.parquet.tmp-999-1").write_bytes(b"partial")
    (out / "maps" / "shard-00002.parquet").write_bytes(b"PAR1 not a complete file")
    assert generate_main([*ARGS, "--out", str(out)]) == 0
    assert files_of(out) == files_of(clean)


def test_refusals(clean: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # other arguments on a complete directory
    other = [a if a != "4.0" else "5.0" for a in ARGS]
    assert generate_main([*other, "--out", str(clean)]) == 2
    assert "already holds a dataset generated with" in capsys.readouterr().err
    # a foreign non-empty directory
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "x.txt").write_text("mine")
    assert generate_main([*ARGS, "--out", str(tmp_path / "foreign")]) == 2
    assert "not a scenegym dataset" in capsys.readouterr().err
    # an unknown scenario fails before anything is written
    bad = ["--scenario", "mars", "--scenes", "1", "--seed", "0", "--out", str(tmp_path / "m")]
    assert generate_main(bad) == 2
    err = capsys.readouterr().err
    assert "mars" in err and "urban" in err
    assert not (tmp_path / "m").exists()
    # a complete directory whose shard went missing is not silently "complete"
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(clean, broken)
    (broken / "maps" / "shard-00001.parquet").unlink()
    assert generate_main([*ARGS, "--out", str(broken)]) == 2
    assert "maps/shard-00001.parquet" in capsys.readouterr().err
    with pytest.raises(ValueError, match="workers"):
        generate_dataset(tmp_path / "w", CONFIG, workers=0)
    with pytest.raises(ValueError, match="backend"):
        generate_dataset(tmp_path / "w", CONFIG, backend="dask")


def test_info_on_generated(clean: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert info_main([str(clean)]) == 0
    out = capsys.readouterr().out
    assert "scenes" in out and "120" in out and "car" in out


def test_ray_backend_same_bytes(clean: Path, tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = tmp_path / "ray"
        result = generate_dataset(out, CONFIG, workers=2, backend="ray", progress=False)
        assert result.status == "generated" and result.shards_written == (0, 1, 2)
        assert files_of(out) == files_of(clean)
        frames = ray.data.read_parquet(str(out / "frames")).select_columns(["scene_id", "frame"])
        rows = frames.take_all()
        assert len(rows) == 120 and sorted({r["scene_id"] for r in rows}) == [0, 1, 2]
    finally:
        ray.shutdown()


def test_training_samples_from_generated(clean: Path) -> None:
    import torch

    from scenegym.dataset import SceneDataset

    train = SceneDataset(clean, split="train", stride=2, val_fraction=0.34)
    val = SceneDataset(clean, split="val", stride=2, val_fraction=0.34)
    assert train.scenes == [0, 1] and val.scenes == [2]
    assert [f for s, f in train.index if s == 0] == [4, 6, 8]  # frames T_h-1 .. F-1-T_f
    batch = next(iter(torch.utils.data.DataLoader(train, batch_size=3)))
    assert batch["lidar"].shape == (3, 40, 200, 200) and batch["lidar"].sum() > 0
    assert batch["gt_valid"].any() and batch["drivable"].sum() > 0
    valid = batch["gt_future_valid"]
    parked = batch["gt_parked"][:, :, None].expand_as(valid)
    # moving traffic mostly stays on the road (I* = 1); parked cars are off-road by design
    assert float(batch["gt_inside"][valid & ~parked].mean()) > 0.5
    if (valid & parked).any():
        assert float(batch["gt_inside"][valid & parked].mean()) < 0.5


def test_corrupted_generated_shard(clean: Path, tmp_path: Path) -> None:
    import shutil

    from scenegym.dataset import ChecksumError, SceneDataset

    root = tmp_path / "ds"
    shutil.copytree(clean, root)
    path = root / "frames" / "shard-00002.parquet"
    data = bytearray(path.read_bytes())
    data[100] ^= 1
    path.write_bytes(bytes(data))
    assert info_main([str(root)]) == 1
    with pytest.raises(ChecksumError, match="frames/shard-00002.parquet"):
        SceneDataset(root)
    from scenegym.envs import ScenePredictionEnv

    with pytest.raises(ChecksumError, match="frames/shard-00002.parquet"):
        ScenePredictionEnv(dataset=root)


def test_env_on_generated_dataset(clean: Path) -> None:
    import warnings

    import gymnasium
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("scenegym/ScenePrediction-v0", dataset=str(clean), max_detections=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    _, info = env.reset(seed=0, options={"scene": 2})
    assert info["scene_index"] == 2 and info["scene_seed"] == scene_seed(5, 2)
    env.close()
