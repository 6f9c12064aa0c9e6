"""The BEV ``traffic_lights`` channel (issue 12, item 4): painted per frame from the scene's light
states, on at red and yellow approaches, off at green, the same on a stored scene."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import shapely

from scenegym.bev import (
    BEV_MAP_LAYERS,
    DYNAMIC_LAYERS,
    featurize,
    map_raster,
    traffic_light_arrays,
    traffic_light_geometry,
)
from scenegym.dataset import open_dataset
from scenegym.geometry import box_corners
from scenegym.presets import PRESETS
from scenegym.raster import polygonal, rasterize_reference
from scenegym.scene import Scene
from scenegym.traffic.signals import GREEN, RED, YELLOW
from scenegym.world import generate_scene

CPU = PRESETS["cpu"]
LIGHTS = BEV_MAP_LAYERS.index("traffic_lights")


@pytest.fixture(scope="module")
def lit_scene() -> Scene:
    # intersection seed 0: four signalised junctions, both red and green arms at frame 0.
    return generate_scene("intersection", seed=0, preset="cpu", duration_s=1.0)


def _no_lidar(scene: Scene) -> dict[int, np.ndarray]:
    return {f: np.zeros((0, 4), np.float32) for f in range(scene.n_frames)}


def _ego_at(scene: Scene, box: np.ndarray) -> Scene:
    """The scene with the SDV's box moved onto ``box``'s centre and heading in every frame."""
    boxes = scene.boxes.copy()
    boxes[:, scene.ego_index, 0] = box[0]
    boxes[:, scene.ego_index, 1] = box[1]
    boxes[:, scene.ego_index, 4] = box[4]
    return dataclasses.replace(scene, boxes=boxes)


def test_channel_is_last_and_the_other_channels_keep_their_order():
    assert BEV_MAP_LAYERS[-1] == "traffic_lights" and DYNAMIC_LAYERS == ("traffic_lights",)
    assert BEV_MAP_LAYERS[:9] == (
        "lane_surfaces",
        "lane_boundaries",
        "centerlines",
        "junctions",
        "parking",
        "markings",
        "sidewalks",
        "crosswalks",
        "curbs",
    )


def test_generated_scene_stores_the_stop_lines(lit_scene: Scene):
    meta = lit_scene.metadata
    lights, boxes, arms = traffic_light_arrays(lit_scene)
    assert lights.dtype == np.int8 and lights.shape == (lit_scene.n_frames, len(meta["light_arms"]))
    assert boxes.shape[0] == arms.shape[0] > 0 and set(arms.tolist()) == set(range(lights.shape[1]))
    # Each strip lies on the drivable surface, just before its junction.
    corners = box_corners(boxes).reshape(-1, 2)
    inside = shapely.contains_xy(lit_scene.drivable.buffer(0.05), corners[:, 0], corners[:, 1])
    assert inside.mean() > 0.95


def test_channel_on_at_red_and_yellow_off_at_green(lit_scene: Scene):
    lights, boxes, arms = traffic_light_arrays(lit_scene)
    seen = set()
    for frame in (0, lit_scene.n_frames - 1):
        states = lights[frame, arms]
        for state in (GREEN, YELLOW, RED):
            for i in np.flatnonzero(states == state)[:2]:
                scene = _ego_at(lit_scene, boxes[i])
                s = featurize(scene, frame, CPU, sweeps=_no_lidar(scene))
                n = CPU.grid.n_x // 2
                centre = s.map[LIGHTS, n - 1 : n + 1, n - 1 : n + 1]
                assert (centre == (0 if state == GREEN else 1)).all(), (frame, i, state)
                seen.add(state)
                # The channel is exactly the stopping strips' geometry, rasterized.
                ref = rasterize_reference(
                    polygonal(traffic_light_geometry(scene, frame), 0.5 * CPU.grid.cell),
                    scene.ego_pose(frame),
                    CPU.grid,
                )
                assert (s.map[LIGHTS] == ref).all()
                # The static channels do not depend on the lights; without a frame's state
                # the lights channel is empty.
                static = map_raster(scene.map, scene.ego_pose(frame), CPU.grid)
                assert (static[:LIGHTS] == s.map[:LIGHTS]).all() and static[LIGHTS].sum() == 0
    assert {GREEN, RED} <= seen


def test_stored_scene_gives_the_same_channel(lit_scene: Scene, write_hand_dataset, tmp_path: Path):
    root = write_hand_dataset(tmp_path / "ds", [lit_scene], 1)
    stored = open_dataset(root).scene(0)
    for key in ("lights", "light_boxes", "light_box_arms"):
        got, want = stored.metadata[key], lit_scene.metadata[key]
        assert got.dtype == want.dtype and np.array_equal(got, want), key
    assert stored.metadata["light_arms"] == lit_scene.metadata["light_arms"]
    _, boxes, arms = traffic_light_arrays(lit_scene)
    red = int(np.flatnonzero(lit_scene.metadata["lights"][0, arms] == RED)[0])
    for frame in (0, lit_scene.n_frames - 1):
        a = _ego_at(lit_scene, boxes[red])
        b = _ego_at(stored, boxes[red])
        sa = featurize(a, frame, CPU, sweeps=_no_lidar(a))
        sb = featurize(b, frame, CPU, sweeps=_no_lidar(b))
        assert sa.map[LIGHTS].sum() > 0
        assert np.array_equal(sa.map, sb.map) and np.array_equal(sa.drivable, sb.drivable)


def test_bad_light_metadata_is_refused_naming_the_field(lit_scene: Scene):
    meta = dict(lit_scene.metadata)
    del meta["light_boxes"]
    scene = dataclasses.replace(lit_scene, metadata=meta)
    with pytest.raises(ValueError, match="light_boxes"):
        featurize(scene, 0, CPU, sweeps=_no_lidar(scene))
    meta = dict(lit_scene.metadata, lights=np.full_like(lit_scene.metadata["lights"], 5))
    with pytest.raises(ValueError, match=r"metadata\['lights'\].*0 \(green\), 1 \(yellow\)"):
        traffic_light_geometry(dataclasses.replace(lit_scene, metadata=meta), 0)
    arms = lit_scene.metadata["light_box_arms"] + 100
    meta = dict(lit_scene.metadata, light_box_arms=arms)
    with pytest.raises(ValueError, match="light_box_arms"):
        traffic_light_geometry(dataclasses.replace(lit_scene, metadata=meta), 0)
    with pytest.raises(ValueError, match="dynamic keys"):
        map_raster(lit_scene.map, lit_scene.ego_pose(0), CPU.grid, dynamic={"lights": None})
