"""Dataset storage: Parquet round trips, manifest, checksums, errors, readers, training samples.

These tests store scenes built by hand (the ``hand_scene`` fixture of conftest.py: real shapely
maps, the real LiDAR of ``scenegym.sensors``) so that storage is tested independently of the
world generator; tests/test_dataset_generate.py covers ``scenegym generate`` on generated scenes.
"""

from __future__ import annotations

import dataclasses
import io
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import shapely

from scenegym.dataset import (
    SCHEMA_VERSION,
    ChecksumError,
    DatasetError,
    GenerateConfig,
    SchemaVersionError,
    encode_shard,
    open_dataset,
    scene_seed,
)
from scenegym.dataset.cli import info_main
from scenegym.dataset.manifest import MANIFEST_NAME
from scenegym.dataset.schema import (
    ROW_GROUP_FRAMES,
    decode_range_image,
    encode_range_image,
)
from scenegym.geometry import box_corners, boxes_world_to_frame
from scenegym.presets import get_preset
from scenegym.scene import MAP_LAYERS, Scene
from scenegym.targets import make_targets, sample_frames


@pytest.fixture(scope="module")
def scenes(hand_scene: Callable[..., Scene]) -> list[Scene]:
    return [hand_scene(0), hand_scene(1, n_frames=41, n_actors=4), hand_scene(2)]


@pytest.fixture(scope="module")
def dataset_dir(
    tmp_path_factory: pytest.TempPathFactory,
    scenes: list[Scene],
    write_hand_dataset: Callable[..., Path],
) -> Path:
    return write_hand_dataset(tmp_path_factory.mktemp("hand") / "ds", scenes)


def copy_dataset(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_range_image_quantization() -> None:
    r = np.array([[0.0, 0.004, 1.234, 99.999], [np.nan, -1.0, 655.36, 800.0]], np.float32)
    cm = encode_range_image(r)
    assert cm.dtype == np.uint16
    assert cm.tolist() == [[0, 1, 123, 10000], [0, 0, 65535, 65535]]
    back = decode_range_image(cm)
    assert back.dtype == np.float32
    hit = np.isfinite(r) & (r >= 0.01) & (r < 655)
    assert np.all(np.abs(back[hit] - r[hit]) <= 0.005 + 1e-6)
    assert np.all((back > 0) == (np.nan_to_num(r) > 0))


def test_scene_seed_is_stable_and_distinct() -> None:
    seeds = [scene_seed(7, i) for i in range(100)]
    assert len(set(seeds)) == 100
    assert seeds == [scene_seed(7, i) for i in range(100)]
    assert scene_seed(7, 0) != scene_seed(8, 0)
    assert all(0 <= s < 2**31 for s in seeds)


def test_encoding_is_deterministic(scenes: list[Scene]) -> None:
    a = encode_shard([(0, scenes[0]), (1, scenes[1])])
    b = encode_shard([(0, scenes[0]), (1, scenes[1])])
    assert a == b
    meta = pq.read_metadata(io.BytesIO(a[0]))
    assert meta.num_rows == 45 + 41
    assert meta.num_row_groups == -(-(45 + 41) // ROW_GROUP_FRAMES)
    assert b"time" not in meta.metadata[b"scenegym"]  # nothing machine- or time-dependent
    assert meta.row_group(0).column(0).compression == "ZSTD"
    names = [meta.row_group(0).column(i).path_in_schema for i in range(meta.num_columns)]
    range_col = meta.row_group(0).column(names.index("range_cm.list.element"))
    assert "BYTE_STREAM_SPLIT" in range_col.encodings


def test_frames_table_layout(dataset_dir: Path, scenes: list[Scene]) -> None:
    path = dataset_dir / "frames" / "shard-00000.parquet"
    table = pq.read_table(path)
    meta = json.loads(table.schema.metadata[b"scenegym"])
    lidar = meta["lidar"]
    assert lidar["n_beams"] == 32 and lidar["n_azimuth"] == 1024 and lidar["range_unit"] == "cm"
    np.testing.assert_array_equal(lidar["beam_angles"], scenes[0].beam_angles)
    np.testing.assert_array_equal(lidar["azimuths"], scenes[0].azimuths)
    assert table.column("range_cm").type == pa.list_(pa.uint16())
    assert table.column("intensity").type == pa.list_(pa.uint8())
    row = table.slice(7, 1).to_pylist()[0]
    assert row["scene_id"] == 0 and row["frame"] == 7
    assert row["time_s"] == pytest.approx(0.7)
    np.testing.assert_allclose(row["ego_pose"], scenes[0].ego_pose(7))
    rng, inten = scenes[0].range_image(7)
    np.testing.assert_array_equal(
        np.asarray(row["range_cm"], np.uint16).reshape(32, 1024), encode_range_image(rng)
    )
    np.testing.assert_array_equal(np.asarray(row["intensity"], np.uint8).reshape(32, 1024), inten)
    assert len(row["actor_boxes"]) == scenes[0].n_actors
    assert row["actor_valid"] == scenes[0].valid[7].tolist()


def test_maps_table_is_geoparquet(dataset_dir: Path, scenes: list[Scene]) -> None:
    table = pq.read_table(dataset_dir / "maps" / "shard-00000.parquet")
    geo = json.loads(table.schema.metadata[b"geo"])
    assert geo["version"] == "1.1.0" and geo["primary_column"] == "geometry"
    col = geo["columns"]["geometry"]
    assert col["encoding"] == "WKB" and "Polygon" in col["geometry_types"]
    assert len(col["bbox"]) == 4
    layers = table.column("layer").to_pylist()
    assert layers == (list(MAP_LAYERS) + ["structures"]) * 2
    geoms = shapely.from_wkb(table.column("geometry").to_pylist())
    assert shapely.equals_exact(geoms[0], scenes[0].map.layers["drivable"], tolerance=0)
    footprint = geoms[len(MAP_LAYERS)]
    assert footprint.geom_type == "MultiPolygon" and len(footprint.geoms) == 2


def test_scene_round_trip(dataset_dir: Path, scenes: list[Scene]) -> None:
    ds = open_dataset(dataset_dir)
    assert len(ds) == 3
    for i, ref in enumerate(scenes):
        got = ds.scene(i)
        assert (got.scenario, got.seed, got.preset, got.ego_index) == (
            ref.scenario,
            ref.seed,
            ref.preset,
            ref.ego_index,
        )
        np.testing.assert_array_equal(got.boxes, ref.boxes)  # NaN where not valid, both
        for name in ("valid", "parked", "z", "classes", "actor_ids", "speeds"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
        assert got.metadata == ref.metadata
        for name in MAP_LAYERS:
            assert shapely.equals_exact(got.map.layers[name], ref.map.layers[name], tolerance=0)
        np.testing.assert_array_equal(got.map.structures.boxes, ref.map.structures.boxes)
        np.testing.assert_array_equal(got.map.structures.z, ref.map.structures.z)
        np.testing.assert_array_equal(got.map.structures.material, ref.map.structures.material)
        np.testing.assert_array_equal(got.beam_angles, ref.beam_angles)
        np.testing.assert_array_equal(got.azimuths, ref.azimuths)
        for frame in (0, 9, 10, ref.n_frames - 1):  # across row-group boundaries
            r_got, i_got = got.range_image(frame)
            r_ref, i_ref = ref.range_image(frame)
            assert r_got.dtype == np.float32 and i_got.dtype == np.uint8
            np.testing.assert_array_equal(r_got > 0, r_ref > 0)
            assert np.max(np.abs(r_got - r_ref)) <= 0.005 + 1e-5
            np.testing.assert_array_equal(i_got, i_ref)
            p_got, p_ref = got.lidar(frame), ref.lidar(frame)
            assert p_got.shape == p_ref.shape
            assert np.max(np.abs(p_got - p_ref)) < 0.01


def test_summary_and_info(dataset_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = open_dataset(dataset_dir).summary()
    assert summary["scenes"] == 3 and summary["frames"] == 45 + 41 + 45
    assert summary["actors"] == 6 + 4 + 6 and summary["parked"] == 3
    assert summary["actors_per_class"] == {
        "car": 5,
        "suv": 5,
        "truck": 3,
        "bus": 3,
        "pedestrian": 0,
        "cyclist": 0,
    }
    assert info_main([str(dataset_dir)]) == 0
    out = capsys.readouterr().out
    assert "frames" in out and "131" in out and "checksums" in out and "ok" in out
    assert info_main([str(dataset_dir), "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["frames"] == 131


def test_corrupted_shard_is_named(
    dataset_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = copy_dataset(dataset_dir, tmp_path / "ds")
    shard = root / "frames" / "shard-00001.parquet"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(ChecksumError, match="frames/shard-00001.parquet"):
        open_dataset(root)
    assert info_main([str(root)]) == 1
    assert "frames/shard-00001.parquet" in capsys.readouterr().err
    from scenegym.dataset import SceneDataset

    with pytest.raises(ChecksumError, match="frames/shard-00001.parquet"):
        SceneDataset(root, split="all")
    # the other shard is fine on its own
    open_dataset(root, verify=False).verify([0])


def test_missing_shard_and_maps_corruption(dataset_dir: Path, tmp_path: Path) -> None:
    root = copy_dataset(dataset_dir, tmp_path / "ds")
    maps = root / "maps" / "shard-00000.parquet"
    maps.write_bytes(maps.read_bytes()[:-10])
    with pytest.raises(ChecksumError, match="maps/shard-00000.parquet"):
        open_dataset(root)
    (root / "frames" / "shard-00001.parquet").unlink()
    with pytest.raises(DatasetError, match="frames/shard-00001.parquet"):
        open_dataset(root, verify=False).verify([1])


def test_schema_version_mismatch(
    dataset_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = copy_dataset(dataset_dir, tmp_path / "ds")
    manifest = json.loads((root / MANIFEST_NAME).read_text())
    manifest["schema_version"] = SCHEMA_VERSION + 1
    (root / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(SchemaVersionError, match="schema version"):
        open_dataset(root)
    assert info_main([str(root)]) == 2
    assert "schema version" in capsys.readouterr().err


def test_not_a_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        open_dataset(tmp_path / "nope")
    assert info_main([str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("hello")
    with pytest.raises(DatasetError, match="not a scenegym dataset"):
        open_dataset(tmp_path / "foreign")
    assert info_main([str(tmp_path / "foreign")]) == 2
    assert "not a scenegym dataset" in capsys.readouterr().err
    (tmp_path / "foreign" / MANIFEST_NAME).write_text('{"something": "else"}')
    with pytest.raises(DatasetError, match="not a scenegym manifest"):
        open_dataset(tmp_path / "foreign")


def test_bad_scene_index(dataset_dir: Path) -> None:
    ds = open_dataset(dataset_dir, verify=False)
    for bad in (-1, 3, 1.5, True):
        with pytest.raises(ValueError, match="scene index"):
            ds.scene(bad)


def test_generate_config_validation() -> None:
    with pytest.raises(ValueError, match="scenes"):
        GenerateConfig("urban", 0, 0)
    with pytest.raises(ValueError, match="preset"):
        GenerateConfig("urban", 1, 0, preset="gpu")
    with pytest.raises(ValueError, match="scenes_per_shard"):
        GenerateConfig("urban", 1, 0, scenes_per_shard=0)
    with pytest.raises(ValueError, match="duration_s"):
        GenerateConfig("urban", 1, 0, duration_s=float("nan"))
    with pytest.raises(ValueError, match="seed"):
        GenerateConfig("urban", 1, -1)


def test_generate_config_limits() -> None:
    for scenes in (10**7 + 1, 10**12, 1e12, True, "3"):
        with pytest.raises(
            ValueError, match=r"scenes \(--scenes\) must be an integer in \[1, 10000000\]"
        ):
            GenerateConfig("urban", scenes, 0)  # type: ignore[arg-type]
    for duration in (600.5, 1e9, 0.0, -1.0, float("inf"), "long", True):
        with pytest.raises(ValueError, match=r"duration_s \(--duration\).*\(0, 600\]"):
            GenerateConfig("urban", 1, 0, duration_s=duration)  # type: ignore[arg-type]
    config = GenerateConfig("urban", 3.0, 2, scenes_per_shard=2.0)  # type: ignore[arg-type]
    assert config.to_dict()["scenes"] == 3 and isinstance(config.scenes_per_shard, int)
    # Too short for a training sample: refused by generate, still readable (older datasets).
    short = GenerateConfig("urban", 1, 0, duration_s=0.5)
    assert short.n_frames == 5 and short.min_duration_s == pytest.approx(3.6)
    with pytest.raises(ValueError, match=r"at least 3\.6 s with preset 'cpu'.*36 frames.*got 0\.5"):
        short.check_generate()
    GenerateConfig("urban", 1, 0, duration_s=3.6).check_generate()
    with pytest.raises(ValueError, match=r"at least 4\.1 s with preset 'paper'"):
        GenerateConfig("urban", 1, 0, "paper", duration_s=4.0).check_generate()


def test_identity_differences_name_the_field() -> None:
    from scenegym.dataset.manifest import differences, identity, summarize_differences

    scenario = {"name": "mine", "map": {"blocks": ["straight"]}, "traffic": {"density": 1.0}}
    a = identity(GenerateConfig("mine.toml", 2, 3), scenario)
    assert differences(a, json.loads(json.dumps(a))) == []
    edited = {**scenario, "traffic": {"density": 3.0}}
    b = identity(GenerateConfig("mine.toml", 2, 3, duration_s=5.0), edited)
    assert differences(a, b) == [
        "duration_s (--duration) is 20.0 in the directory, 5.0 now",
        "the scenario's traffic.density is 1.0 in the directory, 3.0 now",
    ]
    added = {**scenario, "map": {"blocks": ["straight"], "median": 0.3}}
    assert differences(a, identity(GenerateConfig("mine.toml", 2, 3), added)) == [
        "the scenario's map.median is absent in the directory, 0.3 now"
    ]
    assert differences({**a, "scenario_config": None}, b) == [  # an older manifest: not compared
        "duration_s (--duration) is 20.0 in the directory, 5.0 now"
    ]
    assert summarize_differences(["a", "b", "c", "d", "e"]) == "a; b; c (and 2 more)"


def test_manifest_scenario_content_is_compared(dataset_dir: Path, tmp_path: Path) -> None:
    from scenegym.dataset import generate_dataset

    config = GenerateConfig.from_dict(
        json.loads((dataset_dir / MANIFEST_NAME).read_text())["config"]
    )
    root = copy_dataset(dataset_dir, tmp_path / "ds")
    before = {p: p.stat().st_mtime_ns for p in root.rglob("*")}
    assert generate_dataset(root, config, progress=False).status == "complete"
    manifest = json.loads((root / MANIFEST_NAME).read_text())
    manifest["scenario_config"]["traffic"]["density"] += 1.0
    (root / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"already holds.*the scenario's traffic\.density is"):
        generate_dataset(root, config, progress=False)
    # a manifest of an older scenegym, without the scenario's content, still reads and is complete
    del manifest["scenario_config"]
    (root / MANIFEST_NAME).write_text(json.dumps(manifest))
    assert open_dataset(root).summary()["scenes"] == 3
    assert info_main([str(root)]) == 0
    assert generate_dataset(root, config, progress=False).status == "complete"
    assert {p for p in root.rglob("*")} == set(before)


def test_huggingface_datasets_reads_frames(
    dataset_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    datasets = pytest.importorskip("datasets")
    files = sorted(str(p) for p in (dataset_dir / "frames").glob("*.parquet"))
    ds = datasets.load_dataset(
        "parquet", data_files=files, split="train", cache_dir=str(tmp_path / "hf")
    )
    assert len(ds) == 131
    row = ds[12]
    assert row["scene_id"] == 0 and row["frame"] == 12
    assert len(row["range_cm"]) == 32 * 1024 and len(row["actor_boxes"][0]) == 5
    ref = pq.read_table(files[0]).slice(12, 1).to_pylist()[0]
    assert row["range_cm"] == ref["range_cm"]
    maps = datasets.load_dataset(
        "parquet",
        data_files=sorted(str(p) for p in (dataset_dir / "maps").glob("*.parquet")),
        split="train",
        cache_dir=str(tmp_path / "hf"),
    )
    assert shapely.from_wkb(maps[0]["geometry"]).equals(shapely.box(-200, -7, 200, 7))


def targets_reference(scene: Scene, frame: int, grid, t_future: int, drivable: np.ndarray):
    """Plain per-actor loop of ``make_targets`` (no truncation: scenes here have < A_MAX)."""
    pose = scene.ego_pose(frame)
    rows = []
    for a in range(scene.n_actors):
        if a == scene.ego_index or not scene.valid[frame, a]:
            continue
        box = boxes_world_to_frame(scene.boxes[frame, a], pose)
        _, _, inside = grid.cell_index(box[0], box[1])
        if not inside:
            continue
        fut = np.zeros((t_future, 5))
        fut_valid = np.zeros(t_future, bool)
        ins = np.zeros(t_future)
        for t in range(1, t_future + 1):
            f = frame + t
            if f >= scene.n_frames or not scene.valid[f, a]:
                continue
            fut[t - 1] = boxes_world_to_frame(scene.boxes[f, a], pose)
            fut_valid[t - 1] = True
            ok = True
            for cx, cy in box_corners(fut[t - 1]):
                i, j, cin = grid.cell_index(cx, cy)
                ok &= bool(cin) and drivable[int(i), int(j)] > 0
            ins[t - 1] = float(ok)
        rows.append((a, box, fut, fut_valid, ins))
    return rows


def test_make_targets_matches_reference(scenes: list[Scene]) -> None:
    from scenegym.bev import drivable_mask

    preset = get_preset("cpu")
    for scene in scenes:
        for frame in (4, 10, scene.n_frames - 31, scene.n_frames - 1):
            drivable = drivable_mask(scene.map, scene.ego_pose(frame), preset.grid)
            got = make_targets(scene, frame, preset.grid, preset.t_future, drivable)
            ref = targets_reference(scene, frame, preset.grid, preset.t_future, drivable)
            n = len(ref)
            assert int(got.valid.sum()) == n and got.valid[:n].all()
            for slot, (a, box, fut, fut_valid, ins) in enumerate(ref):
                assert got.ids[slot] == scene.actor_ids[a]
                assert got.classes[slot] == scene.classes[a]
                assert got.parked[slot] == scene.parked[a]
                np.testing.assert_allclose(got.boxes[slot], box, atol=1e-4)
                np.testing.assert_array_equal(got.future_valid[slot], fut_valid)
                np.testing.assert_allclose(got.future[slot], fut, atol=1e-4)
                np.testing.assert_array_equal(got.inside[slot], ins)
            assert not got.future_valid[n:].any() and not got.boxes[n:].any()
    # the parked car is off-road: never inside; a moving car in its lane: inside
    drivable = drivable_mask(scenes[0].map, scenes[0].ego_pose(4), preset.grid)
    got = make_targets(scenes[0], 4, preset.grid, preset.t_future, drivable)
    slot_parked = int(np.flatnonzero(got.parked)[0])
    assert not got.inside[slot_parked].any()
    assert got.inside[0, 0] == 1.0


def test_make_targets_truncates_to_nearest(scenes: list[Scene]) -> None:
    from scenegym.bev import drivable_mask

    preset = get_preset("cpu")
    scene = scenes[0]
    drivable = drivable_mask(scene.map, scene.ego_pose(10), preset.grid)
    full = make_targets(scene, 10, preset.grid, 30, drivable)
    got = make_targets(scene, 10, preset.grid, 30, drivable, a_max=2)
    assert got.valid.tolist() == [True, True] and got.n_actors == full.n_actors
    dist = np.hypot(full.boxes[:, 0], full.boxes[:, 1])[full.valid]
    nearest = set(full.ids[full.valid][np.argsort(dist)[:2]].tolist())
    assert set(got.ids.tolist()) == nearest


def test_sample_frames() -> None:
    assert list(sample_frames(45, 5, 30)) == list(range(4, 15))
    assert list(sample_frames(45, 5, 30, stride=4)) == [4, 8, 12]
    assert list(sample_frames(30, 5, 30)) == []
    with pytest.raises(ValueError, match="stride"):
        sample_frames(45, 5, 30, stride=0)


def test_scene_dataset_samples(dataset_dir: Path) -> None:
    import torch

    from scenegym.dataset import SceneDataset

    preset = get_preset("cpu")
    train = SceneDataset(dataset_dir, split="train", val_fraction=0.34)
    val = SceneDataset(dataset_dir, split="val", val_fraction=0.34)
    assert train.scenes == [0, 1] and val.scenes == [2]
    assert len(train) == 11 + 7 and len(val) == 11
    assert not {s for s, _ in train.index} & {s for s, _ in val.index}
    sample = train[3]
    n_x, n_y = preset.grid.shape
    expected = {
        "lidar": (torch.float32, (preset.n_z * preset.t_history, n_x, n_y)),
        "drivable": (torch.float32, (n_x, n_y)),
        "gt_boxes": (torch.float32, (64, 5)),
        "gt_future": (torch.float32, (64, 30, 5)),
        "gt_future_valid": (torch.bool, (64, 30)),
        "gt_inside": (torch.float32, (64, 30)),
        "gt_valid": (torch.bool, (64,)),
        "gt_classes": (torch.int64, (64,)),
        "gt_ids": (torch.int64, (64,)),
        "gt_parked": (torch.bool, (64,)),
        "scene_index": (torch.int64, ()),
        "frame": (torch.int64, ()),
    }
    for key, (dtype, shape) in expected.items():
        assert sample[key].dtype == dtype and tuple(sample[key].shape) == shape, key
    assert sample["map"].dtype == torch.float32 and sample["map"].shape[1:] == (n_x, n_y)
    assert int(sample["scene_index"]) == 0 and int(sample["frame"]) == 7
    assert sample["lidar"].sum() > 0 and sample["drivable"].sum() > 0
    # the sweep cache shared by consecutive samples changes nothing
    from scenegym.dataset import make_sample

    for k in (4, 5, 6):
        s_idx, frame = train.index[k]
        ref = make_sample(train.store.scene(s_idx), frame, preset, s_idx)
        got = train[k]
        assert all(bool((got[key] == ref[key]).all()) for key in ref)
    strided = SceneDataset(dataset_dir, split="all", stride=5)
    assert [f for s, f in strided.index if s == 0] == [4, 9, 14]
    loader = torch.utils.data.DataLoader(val, batch_size=4, shuffle=False)
    batch = next(iter(loader))
    assert batch["lidar"].shape[0] == 4 and batch["gt_future"].shape == (4, 64, 30, 5)
    with pytest.raises(ValueError, match="split"):
        SceneDataset(dataset_dir, split="test")
    with pytest.raises(ValueError, match="val_fraction"):
        SceneDataset(dataset_dir, val_fraction=1.0)


def test_scene_dataset_matches_source_scene(dataset_dir: Path, scenes: list[Scene]) -> None:
    """A sample from storage equals the sample of the original scene (LiDAR within 1 cm)."""
    from scenegym.dataset import SceneDataset, make_sample

    ds = SceneDataset(dataset_dir, split="all")
    got = ds[ds.index.index((2, 9))]
    ref = make_sample(scenes[2], 9, "cpu", scene_index=2)
    for key in ref:
        if key == "lidar":  # 1 cm quantization may move a point across a voxel boundary
            assert (got[key] != ref[key]).float().mean() < 1e-3
        else:
            assert bool((got[key] == ref[key]).all()), key


def test_pickled_dataset_reads(dataset_dir: Path) -> None:
    import pickle

    ds = open_dataset(dataset_dir)
    ds.scene(0).range_image(3)
    clone = pickle.loads(pickle.dumps(ds))
    np.testing.assert_array_equal(clone.scene(0).range_image(3)[0], ds.scene(0).range_image(3)[0])


def test_dataclass_replace_keeps_validation(scenes: list[Scene]) -> None:
    with pytest.raises(ValueError, match="no sensor"):
        encode_shard([(0, dataclasses.replace(scenes[0], beam_angles=None))])


def test_generation_stops_numpy_hugepage_advice(monkeypatch):
    """Generation turns numpy's transparent-huge-page advice off (it stalls page faults in
    synchronous compaction on hosts whose THP defrag is ``madvise``), unless the user set
    ``NUMPY_MADVISE_HUGEPAGE``; arrays are unchanged either way."""
    from scenegym.dataset.writer import no_hugepage_advice

    mod = np._core.multiarray
    before = mod._get_madvise_hugepage()
    try:
        mod._set_madvise_hugepage(True)
        monkeypatch.setenv("NUMPY_MADVISE_HUGEPAGE", "1")
        assert no_hugepage_advice() is True  # the user's choice stands
        monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE")
        assert no_hugepage_advice() is False
        assert mod._get_madvise_hugepage() is False
    finally:
        mod._set_madvise_hugepage(before)
