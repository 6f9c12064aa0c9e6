"""Rerun replays: files verify, and read back with the expected entities, timelines and rows."""

from __future__ import annotations

import collections
import dataclasses
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import gymnasium
import numpy as np
import pytest
import rerun as rr
import shapely
from gymnasium import spaces
from rerun.chunk import RrdReader

import scenegym
from scenegym.bev import BEV_MAP_LAYERS
from scenegym.cli import main as scenegym_main
from scenegym.dataset import GenerateConfig, generate_dataset, open_dataset
from scenegym.geometry import frame_to_world
from scenegym.presets import get_preset
from scenegym.records import Detections
from scenegym.scene import ACTOR_CLASSES, CLASS_GROUPS, MAP_LAYERS, Scene, Structures
from scenegym.sensors import ground_lift
from scenegym.sweeps import points_from_range_image_reference
from scenegym.viz import (
    RerunRecorder,
    ScalarLogger,
    lidar_to_world,
    log_bev,
    log_predictions,
    log_scene,
    new_recording,
    replay_scene_to_rrd,
    voxel_downsample,
    voxel_downsample_reference,
)
from scenegym.viz.bev import log_bev_predictions, map_composite, map_composite_reference
from scenegym.viz.cli import replay_main
from scenegym.viz.palette import CLASS_COLORS, colormap
from scenegym.viz.recording import blueprint_views, empty_views
from scenegym.viz.shapes import GROUP_ACTOR_CLASS, future_strips, future_strips_reference
from scenegym.world import generate_scene

RERUN = Path(sys.executable).with_name("rerun")


@pytest.fixture(autouse=True)
def _strict() -> None:
    # Rerun logs bad archetype data as a warning by default; make it raise in tests.
    rr.set_strict_mode(True)


def _lidar_source(n_beams: int, n_az: int, mount: float):
    beams = np.deg2rad(np.linspace(2.0, -24.0, n_beams))
    az = np.arange(n_az) * (2 * np.pi / n_az) - np.pi

    def source(frame: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng(1000 + frame)
        r = np.where(beams[:, None] < -0.02, mount / np.sin(-np.minimum(beams, -1e-3))[:, None], 0)
        r = np.broadcast_to(r, (n_beams, n_az)).copy()
        r[r > 60] = 0
        r[r > 0] += rng.normal(0, 0.02, int((r > 0).sum()))
        inten = np.clip(255 - 3 * r, 0, 255).astype(np.uint8)
        return r.astype(np.float32), inten

    return source, beams, az


@pytest.fixture(scope="session")
def make_scene(scene_factory: Callable[..., Scene]) -> Callable[..., Scene]:
    """``make_scene(n_frames=12, n_beams=8, n_az=64)``: a cross junction, five actors, flat-ground LiDAR."""

    def make(n_frames: int = 12, n_beams: int = 8, n_az: int = 64) -> Scene:
        road_x = shapely.box(-100, -4, 100, 4)
        road_y = shapely.box(-4, -100, 4, 100)
        drivable = shapely.union(road_x, road_y)
        junction = shapely.box(-4, -4, 4, 4)
        layers = {
            "drivable": drivable,
            "lane_surfaces": drivable,
            "lane_boundaries": drivable.boundary,
            "markings": shapely.MultiLineString([[(-100, 0), (-4, 0)], [(4, 0), (100, 0)]]),
            "centerlines": shapely.MultiLineString(
                [[(-100, -2), (100, -2)], [(2, -100), (2, 100)]]
            ),
            "junctions": junction,
            "parking": shapely.box(10, 4, 30, 7),
            "sidewalks": shapely.difference(drivable.buffer(2.0), drivable),
        }
        structures = Structures(
            np.array([[20.0, 15.0, 10.0, 8.0, 0.0], [-15.0, -12.0, 0.3, 0.3, 0.0]]),
            np.array([[0.0, 9.0], [0.0, 5.0]]),
            np.array([5, 6], dtype=np.int64),
        )
        a = 5
        boxes = np.full((n_frames, a, 5), np.nan)
        valid = np.zeros((n_frames, a), bool)
        t = np.arange(n_frames) * 0.1
        for i, (x0, y0, vx, vy) in enumerate(
            [(-30, -2, 10, 0), (-10, -2, 8, 0), (20, 2, -9, 0), (2, -40, 0, 7), (15, 5.5, 0, 0)]
        ):
            boxes[:, i, 0] = x0 + vx * t
            boxes[:, i, 1] = y0 + vy * t
            boxes[:, i, 2:4] = (4.5, 1.9)
            boxes[:, i, 4] = math.atan2(vy, vx) if (vx or vy) else 0.0
            valid[:, i] = True
        # Actor 2 enters at frame 3 and leaves after frame 8.
        valid[:3, 2] = False
        valid[9:, 2] = False
        boxes[~valid] = np.nan
        speeds = np.where(valid, 8.0, np.nan)
        source, beams, az = _lidar_source(n_beams, n_az, 1.8)
        return scene_factory(
            boxes,
            valid=valid,
            layers=layers,
            structures=structures,
            lidar=source,
            beam_angles=beams,
            azimuths=az,
            sensor_offset=np.array([0.0, 0.0, 1.8]),
            parked=np.array([False, False, False, False, True]),
            classes=np.array([0, 1, 2, 3, 0], dtype=np.int64),
            actor_ids=np.arange(100, 100 + a, dtype=np.int64),
            speeds=speeds,
            scenario="handmade",
            seed=7,
        )

    return make


def verify(path: Path) -> None:
    out = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def read_rows(path: Path) -> dict[str, dict[str, object]]:
    """Per entity: total rows, static flag and the union of timelines, from RrdReader."""
    rows: dict[str, dict[str, object]] = collections.defaultdict(
        lambda: {"rows": 0, "static_rows": 0, "timelines": set(), "columns": set()}
    )
    for chunk in RrdReader(path).stream():
        e = rows[chunk.entity_path]
        if chunk.is_static:
            e["static_rows"] += chunk.num_rows  # type: ignore[operator]
        else:
            e["rows"] += chunk.num_rows  # type: ignore[operator]
        e["timelines"] |= set(chunk.timeline_names)  # type: ignore[operator]
        e["columns"] |= set(chunk.to_record_batch().schema.names)  # type: ignore[operator]
    return dict(rows)


def assert_every_view_has_data(path: Path) -> None:
    assert empty_views(path) == [], blueprint_views(path)


def test_scene_replay_entities_timelines_rows(
    make_scene: Callable[..., Scene], tmp_path: Path
) -> None:
    scene = make_scene()
    out = replay_scene_to_rrd(scene, tmp_path / "scene.rrd", with_bev=True)
    assert out == tmp_path / "scene.rrd" and out.exists()
    assert not list(tmp_path.glob(".*.tmp")), "temporary file left behind"
    verify(out)
    rows = read_rows(out)
    f = scene.n_frames
    for layer in MAP_LAYERS:
        assert rows[f"/world/map/{layer}"]["static_rows"] == 1
    for layer in ("drivable", "parking", "sidewalks"):
        assert rows[f"/world/map/{layer}/mesh"]["static_rows"] == 1
    assert rows["/world/map/structures"]["static_rows"] >= 1
    assert rows["/world/ego/box"]["static_rows"] == 1
    for entity in ("/world/ego", "/world/lidar", "/world/actors/gt", "/world/actors/gt_future"):
        assert rows[entity]["rows"] == f, entity
        assert rows[entity]["timelines"] == {"frame", "time"}, entity
    assert rows["/metrics/scene/actors"]["rows"] == f
    recs = RrdReader(out).recordings()
    assert len(recs) == 1 and recs[0].application_id == "scenegym-replay"
    for chunk in RrdReader(out).stream():
        if chunk.entity_path == "/world/actors/gt":
            schema = chunk.to_record_batch().schema
            assert str(schema.field("frame").type) == "int64"
            assert str(schema.field("time").type).startswith("duration")
    views = blueprint_views(out)
    assert {name: v["origin"] for name, v in views.items()} == {
        "3D": "world",
        "BEV": "bev",
        "Ego speed [m/s]": "metrics",
        "Actors [count]": "metrics",
        "LiDAR returns [count]": "metrics",
    }
    assert_every_view_has_data(out)
    # The 3D eye follows the SDV from about 60 m, starting at its first pose.
    eye = views["3D"]["eye"]
    assert eye["EyeControls3D:tracking_entity"] == ["world/ego"]
    target = np.array(eye["EyeControls3D:look_target"][0])
    position = np.array(eye["EyeControls3D:position"][0])
    assert 40 < np.linalg.norm(position - target) < 80
    assert np.linalg.norm(target[:2] - scene.ego_pose(0)[:2]) < 15


def _column(path: Path, entity: str, component: str) -> list:
    values = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            names = [n for n in batch.schema.names if n.endswith(component)]
            assert names, (entity, component, batch.schema.names)
            frame = batch.column(batch.schema.names.index("frame")).to_pylist()
            col = batch.column(batch.schema.names.index(names[0])).to_pylist()
            values += list(zip(frame, col))
    return [v for _, v in sorted(values, key=lambda fv: fv[0])]


def test_gt_boxes_batched_with_labels_and_world_lidar(
    make_scene: Callable[..., Scene], tmp_path: Path
) -> None:
    scene = make_scene()
    out = replay_scene_to_rrd(scene, tmp_path / "s.rrd", lidar_voxel=None)
    labels = _column(out, "/world/actors/gt", "Boxes3D:labels")
    # The SDV is not among them; actor 2 is valid in frames 3..8 only.
    assert [len(x) for x in labels] == [3, 3, 3, 4, 4, 4, 4, 4, 4, 3, 3, 3]
    assert labels[0] == ["suv #101", "bus #103", "car #104 (parked)"]
    assert "truck #102" in labels[5]
    centers = _column(out, "/world/actors/gt", "Boxes3D:centers")
    np.testing.assert_allclose(np.array(centers[4][0])[:2], scene.boxes[4, 1, :2], atol=1e-4)
    # LiDAR: the logged points are scene.lidar(frame) moved into the world.
    pts = _column(out, "/world/lidar", "Points3D:positions")
    want = lidar_to_world(scene.lidar(6), scene.ego_pose(6))
    np.testing.assert_allclose(np.array(pts[6]), want, atol=1e-4)
    assert np.ptp(np.array(pts[6])[:, 0]) > 10  # a real sweep, not a point
    # Futures: one strip per non-SDV actor, as long as its valid future (T_f = 30 > frames left).
    strips = _column(out, "/world/actors/gt_future", "LineStrips3D:strips")
    assert len(strips[0]) == 3 and len(strips[0][0]) == scene.n_frames
    assert len(strips[4][1]) == 5  # actor 2: frames 4..8


def test_lidar_to_world_matches_geometry() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 4)).astype(np.float32)
    pose = np.array([3.0, -2.0, 2.5])
    got = lidar_to_world(pts, pose)
    np.testing.assert_allclose(got[:, :2], frame_to_world(pts[:, :2], pose), atol=1e-4)
    np.testing.assert_array_equal(got[:, 2], pts[:, 2])


@pytest.mark.parametrize("voxel", [0.05, 0.2, 1.0])
def test_voxel_downsample_matches_reference(voxel: float) -> None:
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.normal(0, 3, (800, 3)), rng.normal(0, 0.1, (200, 3))])
    fast = voxel_downsample(pts, voxel)
    ref = voxel_downsample_reference(pts, voxel)
    np.testing.assert_array_equal(fast, ref)
    assert 0 < len(fast) <= len(pts)
    with pytest.raises(ValueError, match="voxel"):
        voxel_downsample(pts, 0.0)


def test_frames_subset_and_intensity(make_scene: Callable[..., Scene], tmp_path: Path) -> None:
    scene = make_scene()
    with new_recording("t", tmp_path / "sub.rrd") as rec:
        n = log_scene(rec, scene, frames=[2, 5, 7], color_by="intensity")
    assert n == 3
    verify(tmp_path / "sub.rrd")
    rows = read_rows(tmp_path / "sub.rrd")
    assert rows["/world/lidar"]["rows"] == 3
    with pytest.raises(ValueError, match="frames"):
        log_scene(new_recording("t", tmp_path / "bad.rrd"), scene, frames=[99])
    with pytest.raises(ValueError, match="color_by"):
        log_scene(new_recording("t", tmp_path / "bad2.rrd"), scene, color_by="rainbow")


def test_no_lidar_scene(make_scene: Callable[..., Scene], tmp_path: Path) -> None:
    scene = dataclasses.replace(make_scene(), lidar_source=None)
    out = replay_scene_to_rrd(scene, tmp_path / "nolidar.rrd", with_lidar=False)
    rows = read_rows(out)
    assert "/world/lidar" not in rows and rows["/world/actors/gt"]["rows"] == scene.n_frames
    # Without BEV and LiDAR their view and plot are left out: no empty panel.
    views = blueprint_views(out)
    assert "BEV" not in views and "LiDAR returns [count]" not in views
    assert_every_view_has_data(out)


def test_predictions_and_orfp(tmp_path: Path) -> None:
    k, t_f = 3, 4
    boxes = np.array([[5.0, 0, 4.5, 1.9, 0], [10, 2, 4.5, 1.9, 0.3], [20, -3, 4.5, 1.9, 0]])
    traj = boxes[:, None, :] + np.arange(1, t_f + 1)[None, :, None] * np.array([1.0, 0, 0, 0, 0])
    flags = np.zeros((k, t_f), bool)
    flags[1, 2:] = True
    path = tmp_path / "pred.rrd"
    with new_recording("agents-evaluate", path) as rec:
        for frame in range(3):
            res = log_predictions(
                rec,
                frame,
                np.array([100.0, 50.0, np.pi / 2]),
                Detections(np.array([0.9, 0.8, 0.3]), boxes, traj),
                gt_boxes=np.concatenate([boxes[:2], np.full((1, 5), np.nan)]),
                gt_future=traj[:2],
                orfp_flags=flags,
                score_threshold=0.5,
            )
    assert res == {"detections": 2.0, "orfp_rate": 0.25}
    verify(path)
    rows = read_rows(path)
    for e in ("boxes", "trajectories", "orfp"):
        assert rows[f"/world/predictions/model/{e}"]["rows"] == 3
    assert rows["/world/predictions/gt/boxes"]["rows"] == 3
    orfp = _column(path, "/world/predictions/model/orfp", "Boxes3D:centers")
    # Two flagged waypoints of detection 1 (x = 10 + 3, 10 + 4 ahead, rotated by 90 deg).
    np.testing.assert_allclose(np.array(orfp[0])[:, :2], [[98.0, 63.0], [98.0, 64.0]], atol=1e-4)
    colors = _column(path, "/world/predictions/model/orfp", "Boxes3D:colors")
    assert colors[0] == [0xFF1E1EFF]  # red, splatted over the batch
    labels = _column(path, "/world/predictions/model/boxes", "Boxes3D:labels")
    assert labels[0] == ["0.90", "0.80"]
    # With classes: each box in its class's colour, labelled with its class and score; the
    # ground truth with its classes' names and ids.
    path = tmp_path / "classes.rrd"
    with new_recording("agents-evaluate", path) as rec:
        legend = rr.AnnotationContext(
            [(i, name, CLASS_COLORS[i]) for i, name in enumerate(ACTOR_CLASSES)]
        )
        rec.log("world/predictions", legend, static=True)
        groups = np.array([1, 2, 0])  # pedestrian, cyclist, vehicle
        log_predictions(
            rec, 0, np.zeros(3), Detections(np.array([0.9, 0.8, 0.3]), boxes, traj, groups),
            gt_boxes=boxes, gt_classes=[0, 4, 5], name="vru", score_threshold=0.5,
        )  # fmt: skip
        log_bev_predictions(
            rec, Detections(np.array([0.9, 0.8, 0.3]), boxes, traj, np.array([1, -1, 0])),
            name="vru",
        )  # fmt: skip
    verify(path)
    base = "/world/predictions/vru/boxes"
    assert _column(path, base, "Boxes3D:labels")[0] == ["pedestrian 0.90", "cyclist 0.80"]
    assert _column(path, base, "Boxes3D:class_ids")[0] == [4, 5]  # the legend's entries
    packed = [(r << 24) | (g << 16) | (b << 8) | 255 for r, g, b in CLASS_COLORS]
    assert _column(path, base, "Boxes3D:colors")[0] == [packed[4], packed[5]]
    gt = "/world/predictions/gt/boxes"
    assert _column(path, gt, "Boxes3D:labels")[0] == ["car", "pedestrian", "cyclist"]
    assert _column(path, gt, "Boxes3D:class_ids")[0] == [0, 4, 5]
    bev = _column(path, "/bev/predictions/vru/boxes", "LineStrips2D:labels")[0]
    assert bev == ["pedestrian 0.90", "0.80", "vehicle 0.30"]
    bev_colors = _column(path, "/bev/predictions/vru/boxes", "LineStrips2D:colors")[0]
    assert bev_colors[0] == packed[4] and bev_colors[2] == packed[0]
    bad = Detections(np.ones(k), boxes, traj, np.array([7, 0, 0]))
    with pytest.raises(ValueError, match="classes"):
        log_predictions(rec, 0, np.zeros(3), bad)
    with pytest.raises(ValueError, match="trajectories"):
        log_predictions(rec, 0, np.zeros(3), Detections(np.ones(k), boxes, traj[:2]))
    with pytest.raises(ValueError, match="orfp_flags"):
        log_predictions(
            rec, 0, np.zeros(3), Detections(np.ones(k), boxes, traj), orfp_flags=flags[:, :2]
        )
    with pytest.raises(ValueError, match="detections"):
        log_predictions(rec, 0, np.zeros(3), {"boxes": boxes})  # type: ignore[arg-type]


def test_bev_images(tmp_path: Path) -> None:
    pre = get_preset("cpu")
    n_x, n_y = pre.grid.shape
    lidar = np.zeros((pre.n_z * pre.t_history, n_x, n_y), np.uint8)
    lidar[0, 150, 20] = 1  # current sweep, x = 20.2 m, y = -31.8 m
    lidar[pre.n_z * 2 + 1, 10, 10] = 1  # two sweeps ago
    bev_map = np.zeros((len(BEV_MAP_LAYERS), n_x, n_y), np.uint8)
    bev_map[2, :, 100] = 1
    drivable = np.zeros((n_x, n_y), np.uint8)
    drivable[:, 90:110] = 1
    sample = type("S", (), {"lidar": lidar, "map": bev_map, "drivable": drivable})
    path = tmp_path / "bev.rrd"
    with new_recording("t", path) as rec:
        log_bev(rec, sample, preset=pre, frame=0, gt_boxes=np.array([[0, 0, 4.5, 1.9, 0]]))
    verify(path)
    rows = read_rows(path)
    for e in ("/bev/map", "/bev/drivable", "/bev/lidar", "/bev/gt"):
        assert rows[e]["rows"] == 1, e
    img = _png(_column(path, "/bev/lidar", "EncodedImage:blob")[0])
    assert img.shape == (n_x, n_y)
    # x forward is up, y left is left: cell [i, j] -> pixel [n_x-1-i, n_y-1-j].
    assert img[n_x - 1 - 150, n_y - 1 - 20] == 255
    assert 0 < img[n_x - 1 - 10, n_y - 1 - 10] < 255
    assert (img > 0).sum() == 2
    with pytest.raises(ValueError, match="lidar"):
        log_bev(rec, type("S", (), {"lidar": lidar[:3], "map": bev_map, "drivable": drivable}))


def _png(blob: object) -> np.ndarray:
    """A PNG blob read back from an ``EncodedImage`` column, decoded (grey or BGR)."""
    data = np.asarray(blob[0] if isinstance(blob, list) and isinstance(blob[0], list) else blob)
    img = cv2.imdecode(data.astype(np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None
    return img


def test_scalar_logger(tmp_path: Path) -> None:
    path = tmp_path / "train.rrd"
    with ScalarLogger(path) as log:
        for step in range(5):
            log.log(step, {"loss/total": 1.0 / (step + 1), "lr": 1e-3, "bad": float("inf")})
        with pytest.raises(ValueError, match="step"):
            log.log(-1, {"x": 1.0})
        with pytest.raises(ValueError, match="values"):
            log.log(0, {"x": "high"})  # type: ignore[dict-item]
    verify(path)
    rows = read_rows(path)
    assert rows["/metrics/loss/total"]["rows"] == 5
    assert rows["/metrics/lr"]["timelines"] == {"step"}
    totals = _column_step(path, "/metrics/loss/total")
    np.testing.assert_allclose(totals, [1.0 / (s + 1) for s in range(5)])


def _column_step(path: Path, entity: str) -> list[float]:
    values = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            names = batch.schema.names
            steps = batch.column(names.index("step")).to_pylist()
            col = batch.column([n for n in names if n.endswith("Scalars:scalars")][0]).to_pylist()
            values += list(zip(steps, [c[0] for c in col]))
    return [v for _, v in sorted(values)]


def test_atomic_write_keeps_old_file_on_error(
    make_scene: Callable[..., Scene], tmp_path: Path
) -> None:
    path = tmp_path / "keep.rrd"
    path.write_bytes(b"old")
    scene = make_scene()

    class Boom(RuntimeError):
        pass

    def broken(frame: int):
        raise Boom

    bad = dataclasses.replace(scene, lidar_source=broken)
    with pytest.raises(Boom):
        replay_scene_to_rrd(bad, path)
    assert path.read_bytes() == b"old"
    assert not list(tmp_path.glob(".*.tmp"))
    with pytest.raises(ValueError, match="rrd"):
        new_recording("t", tmp_path / "x.txt")
    with pytest.raises(ValueError, match="application_id"):
        new_recording(" ", tmp_path / "x.rrd")
    rec = new_recording("agents.evaluate", tmp_path / "dots.rrd")
    rec.close()
    assert RrdReader(tmp_path / "dots.rrd").recordings()[0].application_id == "agents-evaluate"


def test_replay_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope"
    rc = replay_main([str(missing), "--scene", "0", "--out", str(tmp_path / "o.rrd")])
    err = capsys.readouterr().err
    assert rc != 0 and "does not exist" in err and str(missing) in err
    empty = tmp_path / "empty"
    empty.mkdir()
    rc = replay_main([str(empty), "--scene", "0", "--out", str(tmp_path / "o.rrd")])
    assert rc != 0 and str(empty) in capsys.readouterr().err
    assert not (tmp_path / "o.rrd").exists()


def test_scene_lidar_matches_reference_projection(make_scene: Callable[..., Scene]) -> None:
    scene = make_scene(n_beams=16, n_az=128)
    proj = scene.projector
    assert scene.projector is proj  # built once per scene
    for frame in (0, 5):
        got = scene.lidar(frame)
        want = points_from_range_image_reference(
            *scene.range_image(frame), scene.beam_angles, scene.azimuths, scene.sensor_offset
        )
        assert got.shape == want.shape and got.dtype == np.float32
        np.testing.assert_allclose(got, want, atol=1e-4)
    with pytest.raises(ValueError, match="range"):
        proj(np.zeros((2, 2), np.float32), np.zeros((2, 2), np.uint8))


def test_colormap_packed_matches_rgb() -> None:
    v = np.linspace(-1, 5, 40)
    rgb = colormap(v, -0.3, 4.0).astype(np.uint32)
    packed = colormap(v, -0.3, 4.0, packed=True)
    np.testing.assert_array_equal(
        packed, (rgb[:, 0] << 24) | (rgb[:, 1] << 16) | (rgb[:, 2] << 8) | 255
    )
    assert tuple(colormap(np.array([-9.0]), 0, 1)[0]) != tuple(colormap(np.array([9.0]), 0, 1)[0])


@pytest.fixture(scope="module")
def stored_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A two-scene dataset written by ``scenegym.dataset`` from real generated scenes (4 s each)."""
    root = tmp_path_factory.mktemp("viz") / "ds"
    # 4 s = 40 frames: enough for one env episode (T_h + T_f + 1 = 36 at the cpu preset).
    config = GenerateConfig("roundabout", scenes=2, seed=3, duration_s=4.0)
    generate_dataset(root, config, progress=False)
    return root


def test_replay_cli_from_dataset(stored_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "replay" / "scene1.rrd"
    rc = replay_main([str(stored_dataset), "--scene", "1", "--out", str(out), "--quiet"])
    assert rc == 0 and out.exists()
    verify(out)
    scene = open_dataset(stored_dataset).scene(1)
    rows = read_rows(out)
    for entity in ("/world/ego", "/world/lidar", "/world/actors/gt", "/world/actors/gt_future"):
        assert rows[entity]["rows"] == scene.n_frames, entity
    recs = RrdReader(out).recordings()
    assert recs[0].recording_id == f"roundabout-{scene.seed}-scene1"
    # Through the top-level dispatcher too.
    assert scenegym_main(["replay", str(stored_dataset), "--scene", "0", "--out", str(out)]) == 0


def test_replay_cli_missing_scene(
    stored_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "x.rrd"
    rc = replay_main([str(stored_dataset), "--scene", "5", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "scene 5" in err and "2 scenes" in err
    assert not out.exists()


class _FakePredictionEnv(gymnasium.Env):
    """The parts of ScenePredictionEnv that RerunRecorder uses: K, preset, scene, frame, BEV obs,
    actions of K detections, ``info["metrics"]`` with ``orfp_flags``."""

    metadata: dict = {"render_modes": []}
    preset = get_preset("cpu")
    max_detections = 2

    def __init__(self, make_scene: Callable[..., Scene], n_frames: int = 8) -> None:
        self._make_scene = make_scene
        pre, k = self.preset, self.max_detections
        n_x, n_y = pre.grid.shape
        self.n_frames = n_frames
        self.observation_space = spaces.Dict(
            {
                "lidar": spaces.Box(0, 1, (pre.n_z * pre.t_history, n_x, n_y), np.uint8),
                "map": spaces.Box(0, 1, (len(BEV_MAP_LAYERS), n_x, n_y), np.uint8),
                "drivable": spaces.Box(0, 1, (n_x, n_y), np.uint8),
            }
        )
        self.action_space = spaces.Dict(
            {
                "scores": spaces.Box(0, 1, (k,), np.float32),
                "boxes": spaces.Box(-100, 100, (k, 5), np.float32),
                "trajectories": spaces.Box(-100, 100, (k, pre.t_future, 5), np.float32),
            }
        )

    def _obs(self) -> dict[str, np.ndarray]:
        obs = {k: np.zeros(s.shape, np.uint8) for k, s in self.observation_space.items()}
        obs["lidar"][0, 100 + self.frame, 100] = 1
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.scene = self._make_scene(n_frames=self.n_frames)
        self.frame = 0
        return self._obs(), {"frame": 0}

    def step(self, action):
        flags = np.zeros((self.max_detections, self.preset.t_future), bool)
        flags[0, 1] = True
        self.frame += 1
        done = self.frame >= self.scene.n_frames - 1
        info = {"frame": self.frame, "name": "x", "metrics": {"l2": 0.5, "orfp_flags": flags}}
        return self._obs(), -1.0, done, False, info


def test_rerun_recorder_records_episodes(make_scene: Callable[..., Scene], tmp_path: Path) -> None:
    env = RerunRecorder(_FakePredictionEnv(make_scene, n_frames=8), tmp_path / "ep{episode}.rrd")
    t_f = _FakePredictionEnv.preset.t_future
    boxes = np.array([[5.0, 0, 4.5, 1.9, 0], [9, 9, 4.5, 1.9, 0]], np.float32)
    action = {
        "scores": np.array([0.9, 0.2], np.float32),
        "boxes": boxes,
        "trajectories": np.repeat(boxes[:, None] + np.float32([1, 0, 0, 0, 0]), t_f, axis=1),
    }
    for seed in (0, 1):
        env.reset(seed=seed)
        done = False
        steps = 0
        while not done:
            _, _, term, trunc, _ = env.step(action)
            done = term or trunc
            steps += 1
    env.close()
    assert [p.name for p in env.written] == ["ep0.rrd", "ep1.rrd"]
    assert steps == 7
    for path in env.written:
        verify(path)
        rows = read_rows(path)
        assert rows["/world/ego"]["rows"] == 7  # frames 0..6; the last step ends the episode
        assert rows["/bev/lidar"]["rows"] == 7
        assert rows["/world/predictions/agent/boxes"]["rows"] == 7
        assert rows["/world/predictions/agent/orfp"]["rows"] == 7
        assert rows["/metrics/env/reward"]["rows"] == 7
        assert rows["/metrics/env/l2"]["rows"] == 7
        assert "/metrics/env/name" not in rows
        # The one flagged waypoint (detection 0, t = 2) is drawn at every step.
        orfp = _column(path, "/world/predictions/agent/orfp", "Boxes3D:centers")
        assert [len(c) for c in orfp] == [1] * 7
    with pytest.raises(ValueError, match="rrd"):
        RerunRecorder(_FakePredictionEnv(make_scene), tmp_path / "x.txt")


def test_rerun_recorder_reads_actions_as_the_env_does(
    make_scene: Callable[..., Scene], tmp_path: Path
) -> None:
    env = RerunRecorder(_FakePredictionEnv(make_scene), tmp_path / "a.rrd")
    env.reset(seed=0)
    action = env.action_space.sample()
    aliased = {
        "pred_boxes": action["boxes"],
        "scores": action["scores"],
        "pred_traj": action["trajectories"],
    }
    with pytest.raises(ValueError, match="keys"):
        env.step(aliased)
    nan = action["trajectories"].astype(np.float64)
    nan[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"trajectories.*finite"):
        env.step({**action, "trajectories": nan})
    # what the env accepts, the recorder accepts: float64 arrays and lists are cast to float32
    env.step({**action, "trajectories": action["trajectories"].astype(np.float64)})
    env.step({k: v.tolist() for k, v in action.items()})
    env.close()
    with pytest.raises(ValueError, match="max_detections"):
        RerunRecorder(gymnasium.make("CartPole-v1"), tmp_path / "b.rrd")


def test_log_scene_with_bev_featurizer(make_scene: Callable[..., Scene], tmp_path: Path) -> None:
    scene = make_scene(n_frames=3)
    path = tmp_path / "bev_scene.rrd"
    with new_recording("t", path) as rec:
        log_scene(rec, scene, with_bev=True)
    verify(path)
    rows = read_rows(path)
    for e in ("/bev/map", "/bev/drivable", "/bev/lidar", "/bev/gt"):
        assert rows[e]["rows"] == 3 and rows[e]["timelines"] == {"frame", "time"}, e
    # The drivable mask of frame 0 holds the cross junction: some but not all cells drivable.
    buf = _png(_column(path, "/bev/drivable", "EncodedImage:blob")[0])
    assert 0 < (buf == 255).mean() < 1
    assert rows["/bev/gt_future"]["rows"] == 3


def test_rerun_recorder_on_scene_prediction_env(stored_dataset: Path, tmp_path: Path) -> None:
    env = RerunRecorder(
        gymnasium.make(scenegym.ENV_ID, dataset=str(stored_dataset), max_detections=4),
        tmp_path / "env.rrd",
    )
    obs, info = env.reset(seed=0)
    env.action_space.seed(0)
    steps = 0
    done = False
    while not done:
        action = env.action_space.sample()
        action["scores"][:] = np.array([0.9, 0.8, 0.1, 0.1], np.float32)
        _, _, term, trunc, info = env.step(action)
        done = term or trunc
        steps += 1
    env.close()
    assert env.written == [tmp_path / "env.rrd"]
    verify(tmp_path / "env.rrd")
    rows = read_rows(tmp_path / "env.rrd")
    assert rows["/world/ego"]["rows"] == steps  # the first frame and every non-final step
    assert rows["/world/predictions/agent/boxes"]["rows"] == steps
    assert rows["/metrics/env/reward"]["rows"] == steps
    assert rows["/metrics/env/recall"]["rows"] == steps
    assert rows["/bev/map"]["rows"] == steps
    labels = _column(tmp_path / "env.rrd", "/world/predictions/agent/boxes", "Boxes3D:labels")
    # The last action's classes name its boxes; those below the env's score threshold are not
    # drawn.
    names = [CLASS_GROUPS[c] for c in action["classes"][:2]]
    assert labels[-1] == [f"{names[0]} 0.90", f"{names[1]} 0.80"]
    ids = _column(tmp_path / "env.rrd", "/world/predictions/agent/boxes", "Boxes3D:class_ids")
    assert ids[-1] == [GROUP_ACTOR_CLASS[c] for c in action["classes"][:2]]


def test_future_strips_match_reference() -> None:
    rng = np.random.default_rng(5)
    centres = rng.normal(size=(31, 40, 2))
    valid = rng.random((31, 40)) > 0.03
    valid[:, :3] = True
    valid[1, 3] = False  # a one-point strip is dropped
    valid[0, 4] = False  # invalid now: no strip
    got = future_strips(centres, valid, 0.1).to_pylist()
    want = future_strips_reference(centres, valid, 0.1)
    assert len(got) == len(want) < 40
    for g, w in zip(got, want):
        np.testing.assert_allclose(np.array(g), w, atol=1e-6)
    assert future_strips(centres, np.zeros_like(valid), 0.1).to_pylist() == []


def test_replay_of_generated_scene(tmp_path: Path) -> None:
    scene = generate_scene("urban", seed=0, preset="cpu", duration_s=0.5)
    out = replay_scene_to_rrd(scene, tmp_path / "urban.rrd")
    verify(out)
    rows = read_rows(out)
    for entity in ("/world/ego", "/world/lidar", "/world/actors/gt", "/world/actors/gt_future"):
        assert rows[entity]["rows"] == scene.n_frames, entity
    verts = _static(out, "/world/map/drivable/mesh", "Mesh3D:vertex_positions")
    assert len(verts) >= 3 * 10
    # The triangulation covers the drivable region: same area.
    tri = np.array(verts)[:, :2].reshape(-1, 3, 2)
    area = 0.5 * np.abs(
        (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
        - (tri[:, 2, 0] - tri[:, 0, 0]) * (tri[:, 1, 1] - tri[:, 0, 1])
    )
    assert area.sum() == pytest.approx(scene.drivable.area, rel=1e-3)
    # LiDAR returns sit around the SDV, in the world frame.
    pts = np.array(_column(out, "/world/lidar", "Points3D:positions")[2])
    ego = scene.ego_pose(2)
    dist = np.hypot(pts[:, 0] - ego[0], pts[:, 1] - ego[1])
    assert len(pts) > 1000 and np.median(dist) < 40 and dist.max() <= 121
    # Boxes stand on the ground under them in the ego frame's heights, as the points do (urban
    # seed 0 lies on a sloped terrain: the lifts differ by decimetres across the scene).
    centers = np.array(_column(out, "/world/actors/gt", "Boxes3D:centers")[2])
    idx = [a for a in np.flatnonzero(scene.valid[2]) if a != scene.ego_index]
    lift = ground_lift(scene, 2)[idx]
    assert np.ptp(lift) > 0.2
    want = scene.z[idx, 0] + 0.5 * scene.z[idx, 1] + lift
    np.testing.assert_allclose(centers[:, 2], want, atol=1e-4)


def test_replay_shows_the_traffic_lights(tmp_path: Path) -> None:
    from scenegym.bev import traffic_light_arrays
    from scenegym.viz.palette import LIGHT_COLORS
    from scenegym.viz.scene import stop_line_strips

    scene = generate_scene("intersection", seed=0, preset="cpu", duration_s=0.5)
    lights, boxes, arms = traffic_light_arrays(scene)
    out = replay_scene_to_rrd(scene, tmp_path / "lights.rrd")
    verify(out)
    rows = read_rows(out)
    assert rows["/world/lights"]["rows"] == scene.n_frames
    assert rows["/world/lights"]["timelines"] == {"frame", "time"}
    # One stop line per strip, coloured by its arm's light of that frame.
    strips = _column(out, "/world/lights", "LineStrips3D:strips")
    colors = _column(out, "/world/lights", "LineStrips3D:colors")
    assert len(strips) == len(colors) == scene.n_frames
    want = np.asarray(LIGHT_COLORS, np.uint32)[lights[:, arms]]
    packed = (want[..., 0] << 24) | (want[..., 1] << 16) | (want[..., 2] << 8) | 0xFF
    for f in range(scene.n_frames):
        assert len(strips[f]) == boxes.shape[0]
        assert [int(c) for c in colors[f]] == packed[f].tolist()
    np.testing.assert_allclose(
        np.array(strips[0], dtype=np.float64), stop_line_strips(boxes), atol=1e-4
    )
    # The stop line is the strip's front edge, across the lane.
    edge = stop_line_strips(boxes)
    width = np.linalg.norm(edge[:, 1, :2] - edge[:, 0, :2], axis=-1)
    np.testing.assert_allclose(width, boxes[:, 3], rtol=1e-5)


def _static(path: Path, entity: str, component: str) -> list:
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            names = [n for n in batch.schema.names if n.endswith(component)]
            if names:
                return batch.column(batch.schema.names.index(names[0])).to_pylist()[-1]
    raise AssertionError(f"{entity} {component} not found")


def test_map_composite_matches_reference() -> None:
    rng = np.random.default_rng(0)
    names = list(BEV_MAP_LAYERS)
    drivable = (rng.random((60, 50)) < 0.5).astype(np.float32)
    bev_map = (rng.random((len(names), 60, 50)) < 0.3).astype(np.uint8)
    got = map_composite(drivable, bev_map, names)
    assert got.dtype == np.uint8 and got.shape == (60, 50, 3)
    np.testing.assert_array_equal(got, map_composite_reference(drivable, bev_map, names))
    assert len(np.unique(got.reshape(-1, 3), axis=0)) > 20  # many blends exercised
