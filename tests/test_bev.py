"""BEV: occupancy voxels, sweep history, map rasters and featurize (rasterization itself is in
tests/test_raster.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, MultiLineString, Polygon

from scenegym.bev import (
    BEV_MAP_LAYERS,
    DYNAMIC_LAYERS,
    BevSample,
    GroundWave,
    default_half_width,
    drivable_mask,
    featurize,
    layer_geometry,
    map_raster,
    relative_pose,
    traffic_light_geometry,
    voxelize,
    voxelize_history,
    voxelize_history_indices,
    voxelize_reference,
)
from scenegym.geometry import Grid, box_corners, frame_to_world, world_to_frame
from scenegym.presets import PRESETS
from scenegym.raster import cell_centres_world, polygonal, rasterize, rasterize_reference
from scenegym.scene import MAP_LAYERS, MapLayers, Scene, Structures
from scenegym.sensors import Terrain, scene_terrain, terrain_record

CPU = PRESETS["cpu"]
PAPER = PRESETS["paper"]


def make_map(drivable: shapely.Geometry) -> MapLayers:
    """A map of every layer around a given drivable region."""
    xs = np.linspace(-80, 80, 9)
    boundaries = MultiLineString(
        [[(x, -80), (x + 3, 0), (x, 80)] for x in xs] + [[(-80, y), (80, y)] for y in xs[::2]]
    )
    centre = MultiLineString([[(x + 1.7, -80), (x + 4.7, 0), (x + 1.7, 80)] for x in xs])
    layers = {
        "drivable": drivable,
        "lane_surfaces": drivable.buffer(-0.3),
        "lane_boundaries": boundaries,
        "markings": shapely.GeometryCollection(
            [LineString([(0, 0), (5, 5)]), shapely.box(10, 10, 12, 11)]
        ),
        "centerlines": centre,
        "junctions": shapely.MultiPolygon([shapely.box(-5, -5, 5, 5), shapely.box(20, 20, 30, 32)]),
        "parking": shapely.box(-30, 12, -18, 20),
        "sidewalks": shapely.box(-60, -60, 60, 60).difference(shapely.box(-55, -55, 55, 55)),
        "crosswalks": shapely.box(-12, -3, -9, 9),
    }
    assert set(layers) == set(MAP_LAYERS)
    return MapLayers(layers=layers, structures=Structures.empty())


def random_points(rng: np.random.Generator, n: int, dtype=np.float32) -> np.ndarray:
    pts = np.empty((n, 4), dtype=dtype)
    pts[:, 0] = rng.uniform(-50, 50, n)
    pts[:, 1] = rng.uniform(-50, 50, n)
    pts[:, 2] = rng.uniform(-0.6, 3.5, n)
    pts[:, 3] = rng.uniform(0, 1, n)
    pts[:7] = np.nan
    return pts


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_voxelize_equals_plain_loop(dtype):
    rng = np.random.default_rng(5)
    pts = random_points(rng, 3000, dtype)
    for transform in (None, np.array([3.2, -1.7, 0.61])):
        fast = voxelize(pts, CPU, transform=transform)
        ref = voxelize_reference(pts, CPU, transform=transform)
        assert fast.shape == (CPU.n_z, *CPU.grid.shape) and fast.dtype == np.uint8
        assert (fast == ref).all() and fast.sum() > 1000


SWELL = Terrain(amplitude=2.5, wavenumber=2 * math.pi / 150.0, direction=0.7, phase=1.1)


def test_ground_wave_is_the_terrain_under_the_points():
    """A sweep's ground wave in the current frame is the terrain at each point's world position
    less the terrain under the SDV when the sweep was taken (its z = 0)."""
    rng = np.random.default_rng(8)
    pose, sweep_pose = np.array([120.0, -40.0, 0.4]), np.array([114.0, -43.0, 0.35])
    wave = GroundWave.from_terrain(SWELL, pose, sweep_pose)
    xy = rng.uniform(-40, 40, (200, 2))
    world = frame_to_world(xy, pose)
    expect = SWELL.height(world[:, 0], world[:, 1]) - SWELL.height(*sweep_pose[:2])
    np.testing.assert_allclose(wave.height(xy[:, 0], xy[:, 1]), expect, atol=1e-9)
    assert np.ptp(expect) > 1.0  # a real swell across the grid
    assert GroundWave.from_terrain(None, pose, sweep_pose) == GroundWave()
    with pytest.raises(ValueError, match="ground"):
        voxelize(np.zeros((5, 3), np.float32), CPU, ground=(1.0, 0.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_voxelize_with_ground_equals_plain_loop(dtype):
    rng = np.random.default_rng(9)
    pts = random_points(rng, 3000, dtype)
    transform = np.array([3.2, -1.7, 0.61])
    wave = GroundWave.from_terrain(SWELL, (80.0, 10.0, -0.3), (77.0, 11.0, -0.3))
    fast = voxelize(pts, CPU, transform=transform, ground=wave)
    ref = voxelize_reference(pts, CPU, transform=transform, ground=wave)
    assert (fast == ref).all() and fast.sum() > 1000
    assert (fast != voxelize(pts, CPU, transform=transform)).sum() > 500


def test_history_heights_from_the_terrain(random_pose):
    """Ground points on a swell land in the ground bin of every sweep once heights are taken
    from the terrain (dense and sparse alike); measured from the ego frame they climb the bins."""
    rng = np.random.default_rng(10)
    th = CPU.t_history
    poses = np.array([[200.0 - 1.5 * t, 30.0 - 0.4 * t, 0.25] for t in range(th)])
    sweeps = []
    for t in range(th):
        xy = rng.uniform(-40, 40, (4000, 2))
        world = frame_to_world(xy, poses[t])
        z = SWELL.height(world[:, 0], world[:, 1]) - SWELL.height(*poses[t, :2])
        z += rng.uniform(-0.1, 0.1, z.shape)  # the returns' noise, inside the ground bin
        sweeps.append(np.c_[xy, z, np.ones(len(z))].astype(np.float32))
    dense = voxelize_history(sweeps, poses, CPU, terrain=SWELL)
    v = CPU.n_z
    bins = dense.reshape(th, v, *CPU.grid.shape).sum(axis=(2, 3))
    assert (bins[:, 1:] == 0).all() and (bins[:, 0] > 1000).all()
    level = voxelize_history(sweeps, poses, CPU).reshape(th, v, -1).sum(axis=2)
    assert level[:, 1:].sum() > 500 and level[:, 0].sum() < 0.8 * bins[:, 0].sum()
    idx = voxelize_history_indices(sweeps, poses, CPU, terrain=SWELL)
    sparse = np.zeros(dense.size, np.uint8)
    sparse[idx] = 1
    assert (sparse.reshape(dense.shape) == dense).all()


def test_featurize_measures_heights_from_the_map_terrain():
    """A generated scene on a sloped map: the terrain is recorded in its metadata, and the BEV's
    ground returns stay in the ground bin (``Preset.heights == "ground"``); with heights from
    the ego frame a large share of them leave it."""
    from scenegym.world import generate_scene

    scene = generate_scene("urban", 0, duration_s=0.6)
    terrain = scene_terrain(scene)
    assert terrain is not None and terrain.grade > 0.01
    assert scene.metadata["terrain"] == terrain_record(terrain)
    frame = 5
    pts = scene.lidar(frame)
    pose = scene.ego_pose(frame)
    ground = GroundWave.from_terrain(terrain, pose, pose)
    r = np.hypot(pts[:, 0], pts[:, 1])
    on_ground = np.abs(pts[:, 2] - ground.height(pts[:, 0], pts[:, 1])) < 0.1
    far = on_ground & (r > 25) & (np.abs(pts[:, 0]) < 40) & (np.abs(pts[:, 1]) < 40)
    assert far.sum() > 200
    g = CPU.grid
    i = np.floor((pts[far, 0] - g.x_min) / g.cell).astype(int)
    j = np.floor((pts[far, 1] - g.y_min) / g.cell).astype(int)
    sample = featurize(scene, frame, CPU)
    ego = featurize(scene, frame, dataclasses.replace(CPU, heights="ego"))
    assert sample.lidar[0, i, j].mean() > 0.99
    assert ego.lidar[0, i, j].mean() < 0.9  # 0.77: a quarter of them lie above 0.2 m
    with pytest.raises(ValueError, match="heights"):
        dataclasses.replace(CPU, heights="sea level")


def test_voxel_occupancy_consistent_with_points():
    rng = np.random.default_rng(6)
    pts = random_points(rng, 2000, np.float64)
    vox = voxelize(pts, CPU)
    g = CPU.grid
    # Every occupied voxel holds at least one point, and every in-range point's voxel is set.
    k, i, j = np.nonzero(vox)
    lo_x, lo_y = g.x_min + i * g.cell, g.y_min + j * g.cell
    lo_z = CPU.z_min + k * CPU.z_cell
    p = pts[~np.isnan(pts[:, 0])]
    inside = (
        (p[None, :, 0] >= lo_x[:, None] - 1e-9)
        & (p[None, :, 0] < lo_x[:, None] + g.cell + 1e-9)
        & (p[None, :, 1] >= lo_y[:, None] - 1e-9)
        & (p[None, :, 1] < lo_y[:, None] + g.cell + 1e-9)
        & (p[None, :, 2] >= lo_z[:, None] - 1e-9)
        & (p[None, :, 2] < lo_z[:, None] + CPU.z_cell + 1e-9)
    )
    assert inside.any(axis=1).all()
    in_range = (
        (np.abs(p[:, 0]) < 39.99) & (np.abs(p[:, 1]) < 39.99) & (p[:, 2] > -0.19) & (p[:, 2] < 2.99)
    )
    ii = np.floor((p[in_range, 0] - g.x_min) / g.cell).astype(int)
    jj = np.floor((p[in_range, 1] - g.y_min) / g.cell).astype(int)
    kk = np.floor((p[in_range, 2] - CPU.z_min) / CPU.z_cell).astype(int)
    assert (vox[kk, ii, jj] == 1).all()
    assert vox.sum() <= in_range.sum() + 50


def test_voxelize_bad_input():
    with pytest.raises(ValueError, match="points"):
        voxelize(np.zeros((5, 2), np.float32), CPU)
    with pytest.raises(ValueError, match="points"):
        voxelize(np.zeros((5, 3), np.int64), CPU)
    with pytest.raises(ValueError, match="preset"):
        voxelize(np.zeros((5, 3), np.float32), "gpu")
    with pytest.raises(ValueError, match="transform"):
        voxelize(np.zeros((5, 3), np.float32), CPU, transform=(1.0, 2.0))
    with pytest.raises(ValueError, match="out"):
        voxelize(np.zeros((5, 3), np.float32), CPU, out=np.zeros((2, 2, 2), np.uint8))
    with pytest.raises(ValueError, match="sweeps"):
        voxelize_history([None] * 3, np.zeros((3, 3)), CPU)


def test_relative_pose_composes_frames(random_pose):
    rng = np.random.default_rng(7)
    a, b = random_pose(rng), random_pose(rng)
    rel = relative_pose(a, b)
    p = rng.uniform(-10, 10, (20, 2))
    via_world = world_to_frame(frame_to_world(p, a), b)
    c, s = math.cos(rel[2]), math.sin(rel[2])
    direct = np.stack([c * p[:, 0] - s * p[:, 1] + rel[0], s * p[:, 0] + c * p[:, 1] + rel[1]], -1)
    np.testing.assert_allclose(direct, via_world, atol=1e-9)


def test_history_places_past_static_points_at_their_current_position():
    # World points on cell centres of the current frame (z mid-bin): moved into each past ego
    # frame and back by voxelize_history, they must occupy exactly the same voxels in every t.
    rng = np.random.default_rng(9)
    g = CPU.grid
    xs, ys = g.cell_centers()
    i = rng.integers(5, g.n_x - 5, 400)
    j = rng.integers(5, g.n_y - 5, 400)
    k = rng.integers(0, CPU.n_z, 400)
    ego_now = np.array([12.0, -4.0, 0.7])
    p_now = np.stack([xs[i], ys[j]], -1)
    world = frame_to_world(p_now, ego_now)
    z = CPU.z_min + (k + 0.5) * CPU.z_cell
    th = CPU.t_history
    poses = np.array([ego_now - t * np.array([1.5, 0.4, 0.05]) for t in range(th)])
    sweeps = []
    for t in range(th):
        local = world_to_frame(world, poses[t])
        sweeps.append(np.column_stack([local, z, np.ones_like(z)]).astype(np.float64))
    sweeps[3] = None  # a missing sweep stays empty
    hist = voxelize_history(sweeps, poses, CPU)
    v = CPU.n_z
    assert hist.shape == (v * th, *g.shape)
    expected = np.zeros((v, *g.shape), np.uint8)
    expected[k, i, j] = 1
    for t in range(th):
        block = hist[t * v : (t + 1) * v]
        if t == 3:
            assert block.sum() == 0
        else:
            assert (block == expected).all(), t
    # Without the ego-motion transform the past sweep lands elsewhere.
    assert (voxelize(sweeps[2], CPU) != expected).sum() > 100
    # The sparse form scatters to the same occupancy.
    idx = voxelize_history_indices(sweeps, poses, CPU)
    dense = np.zeros(hist.size, np.uint8)
    dense[idx] = 1
    assert idx.dtype == np.int64 and (dense.reshape(hist.shape) == hist).all()
    noisy = [random_points(rng, 500) for _ in range(th)]
    dense = np.zeros(hist.size, np.uint8)
    dense[voxelize_history_indices(noisy, poses, CPU)] = 1
    assert (dense.reshape(hist.shape) == voxelize_history(noisy, poses, CPU)).all()


WALL_X = 18.0  # world x of a static wall [m]
WALL_Y = (-25.0, 25.0)
WALL_H = 3.0


@pytest.fixture
def synthetic_scene(scene_factory):
    """``synthetic_scene(n_frames=7, beams=24, n_az=540)``: a flat ground, one static wall and an
    SDV driving and turning; an analytic LiDAR."""

    def make(n_frames: int = 7, beams: int = 24, n_az: int = 540) -> Scene:
        rng = np.random.default_rng(1)
        f, a = n_frames, 2
        boxes = np.full((f, a, 5), np.nan)
        t = np.arange(f)
        boxes[:, 0] = np.stack(
            [-6.0 + 1.4 * t, 2.0 + 0.3 * t, np.full(f, 4.6), np.full(f, 1.9), 0.1 + 0.06 * t], -1
        )
        boxes[:, 1] = [30.0, 10.0, 4.5, 1.8, 0.0]
        beam_angles = np.deg2rad(np.linspace(2.0, -24.8, beams))
        azimuths = np.arange(n_az) * (2 * np.pi / n_az) - np.pi
        offset = np.array([0.0, 0.0, 1.8])

        def source(frame: int) -> tuple[np.ndarray, np.ndarray]:
            x0, y0, th = boxes[frame, 0, 0], boxes[frame, 0, 1], boxes[frame, 0, 4]
            el = beam_angles[:, None]
            az = azimuths[None, :] + th  # world azimuth
            dx, dy, dz = np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) + 0 * az
            with np.errstate(divide="ignore", invalid="ignore"):
                r_ground = np.where(dz < 0, -offset[2] / dz, np.inf)
                r_wall = np.where(dx > 1e-9, (WALL_X - x0) / dx, np.inf)
            hy = y0 + r_wall * dy
            hz = offset[2] + r_wall * dz
            r_wall = np.where(
                (hy > WALL_Y[0]) & (hy < WALL_Y[1]) & (hz > 0) & (hz < WALL_H), r_wall, np.inf
            )
            r = np.minimum(r_ground, r_wall)
            r = np.where(r < 80.0, r, 0.0).astype(np.float32)
            inten = rng.integers(0, 255, r.shape).astype(np.uint8)
            return r, inten

        layers = {
            "drivable": shapely.box(-70, -8, 70, 8)
            .union(shapely.box(-6, -70, 6, 70))
            .difference(shapely.box(-2, -2, 2, 2)),
            "lane_surfaces": shapely.box(-70, -7.5, 70, 7.5),
            "lane_boundaries": MultiLineString([[(-70, y), (70, y)] for y in (-8.0, 0.0, 8.0)]),
            "markings": LineString([(-5, -7), (-5, 7)]),
            "centerlines": MultiLineString([[(-70, -4.0), (70, -4.0)], [(-70, 4.0), (70, 4.0)]]),
            "junctions": shapely.box(-8, -8, 8, 8),
            "parking": shapely.box(10, 9, 22, 14),
            "sidewalks": shapely.box(-70, 8, 70, 10.5).union(shapely.box(-70, -10.5, 70, -8)),
            "crosswalks": shapely.box(9, -8, 12, 8),
        }
        return scene_factory(
            boxes,
            layers=layers,
            lidar=source,
            beam_angles=beam_angles,
            azimuths=azimuths,
            sensor_offset=offset,
            speeds=1.0,
            scenario="synthetic",
        )

    return make


def wall_distance(block: np.ndarray, pose: np.ndarray, grid: Grid) -> np.ndarray:
    """World distance of the wall line to the centres of occupied above-ground cells."""
    occ = block[1:].any(axis=0)  # bins above the ground bin
    i, j = np.nonzero(occ)
    xw, _ = cell_centres_world(grid, pose, i, j)
    return np.abs(xw - WALL_X)


def test_featurize_past_sweeps_land_where_ego_motion_says(synthetic_scene):
    scene = synthetic_scene()
    frame = 5
    s = featurize(scene, frame, CPU)
    v, th, g = CPU.n_z, CPU.t_history, CPU.grid
    assert s.lidar.shape == (v * th, *g.shape) and s.lidar.dtype == np.uint8
    pose = scene.ego_pose(frame)
    tol = g.cell * math.sqrt(2) / 2 + 0.05
    for t in range(th):
        block = s.lidar[t * v : (t + 1) * v]
        d = wall_distance(block, pose, g)
        assert d.size > 30 and d.max() <= tol, (t, d.max())
        # Ground points of every sweep sit in the ground bin (z about 0 in the current frame).
        assert block[0].sum() > 500
    # Uncompensated, the previous sweep's wall is off by the ego motion (1.4 m / frame).
    raw = voxelize(scene.lidar(frame - 2), CPU)
    assert wall_distance(raw, pose, g).max() > 2.0


def test_featurize_frames_before_zero_are_empty_and_maps_are_exact(synthetic_scene):
    scene = synthetic_scene()
    s = featurize(scene, 1, CPU)
    v = CPU.n_z
    assert s.lidar[: 2 * v].any(axis=(1, 2)).sum() >= 2
    assert s.lidar[2 * v :].sum() == 0
    pose = scene.ego_pose(1)
    g = CPU.grid
    assert (s.drivable == rasterize_reference(scene.drivable, pose, g)).all()
    assert s.map.shape == (len(BEV_MAP_LAYERS), *g.shape)
    hw = default_half_width(g)
    for m, name in enumerate(BEV_MAP_LAYERS):
        ref = rasterize_reference(polygonal(layer_geometry(scene.map, name), hw), pose, g)
        assert (s.map[m] == ref).all(), name
        # The dynamic layers (traffic lights) are empty on a scene without them.
        assert (s.map[m].sum() > 0) == (name not in DYNAMIC_LAYERS), name
    # Sweeps passed in are used instead of scene.lidar.
    empty = {f: np.zeros((0, 4), np.float32) for f in range(scene.n_frames)}
    assert featurize(scene, 1, CPU, sweeps=empty).lidar.sum() == 0


def test_featurize_paper_preset_shapes_and_drivable(synthetic_scene):
    scene = synthetic_scene(n_frames=3, beams=8, n_az=180)
    s = featurize(scene, 2, "paper")
    assert PAPER.grid.shape == (938, 625)
    assert s.lidar.shape == (16 * 10, 938, 625)
    assert s.map.shape == (len(BEV_MAP_LAYERS), 938, 625) and s.drivable.shape == (938, 625)
    assert s.lidar[3 * 16 :].sum() == 0 and s.lidar[:16].sum() > 0
    ref = rasterize_reference(scene.drivable, scene.ego_pose(2), PAPER.grid)
    assert int((s.drivable != ref).sum()) == 0


def test_drivable_mask_and_map_raster_on_random_map_rotated(random_map_polygon, random_pose):
    rng = np.random.default_rng(12)
    m = make_map(random_map_polygon(rng))
    hw = default_half_width(CPU.grid)
    for _ in range(3):
        pose = random_pose(rng)
        d = drivable_mask(m, pose, CPU.grid)
        assert (d == rasterize_reference(m.drivable, pose, CPU.grid)).all()
        r = map_raster(m, pose, CPU.grid, layers=("lane_boundaries", "markings", "parking"))
        assert r.shape == (3, *CPU.grid.shape)
        for c, name in enumerate(("lane_boundaries", "markings", "parking")):
            ref = rasterize_reference(polygonal(m.layers[name], hw), pose, CPU.grid)
            assert (r[c] == ref).all(), name


def test_featurize_bad_input(synthetic_scene):
    scene = synthetic_scene(n_frames=3)
    for bad in (-1, 3, 1.5, True):
        with pytest.raises(ValueError, match="frame"):
            featurize(scene, bad, CPU)
    with pytest.raises(ValueError, match="preset"):
        featurize(scene, 0, "nope")
    with pytest.raises(ValueError, match="scene"):
        featurize(object(), 0, CPU)
    with pytest.raises(ValueError, match="half_width"):
        map_raster(scene.map, scene.ego_pose(0), CPU.grid, half_width=-1.0)
    with pytest.raises(ValueError, match="layer"):
        map_raster(scene.map, scene.ego_pose(0), CPU.grid, layers=("roads",))
    good = featurize(scene, 0, CPU)
    with pytest.raises(ValueError, match="BevSample.map"):
        BevSample(good.lidar, good.map.astype(np.float32), good.drivable, 0, good.pose)


def test_featurize_into_reused_and_float32_buffers(synthetic_scene):
    scene = synthetic_scene(n_frames=4)
    ref = featurize(scene, 3, CPU)
    shape = ref.lidar.shape
    reuse = np.ones(shape, np.uint8)  # stale contents must be cleared
    s = featurize(scene, 3, CPU, lidar_out=reuse)
    assert s.lidar is reuse and (s.lidar == ref.lidar).all()
    as_float = np.full(shape, 7.0, np.float32)
    s = featurize(scene, 3, CPU, lidar_out=as_float)
    assert s.lidar.dtype == np.float32 and (s.lidar == ref.lidar.astype(np.float32)).all()
    with pytest.raises(ValueError, match="out"):
        featurize(scene, 3, CPU, lidar_out=np.zeros(shape, np.float64))
    with pytest.raises(ValueError, match="out"):
        featurize(scene, 3, CPU, lidar_out=np.zeros(shape[::-1], np.uint8).T)


@pytest.fixture
def sensor_scene(scene_factory) -> Scene:
    """A street lined with buildings, parked and moving cars, the SDV at 10 m/s turning
    slightly; LiDAR from the real sensor (``scenegym.sensors.make_lidar_source``)."""
    f = 6
    t = np.arange(f) * 0.1
    a = 4
    boxes = np.full((f, a, 5), np.nan)
    boxes[:, 0] = np.column_stack(
        [-5.0 + 10.0 * t, -1.75 + 0.5 * t, np.full(f, 4.6), np.full(f, 1.9), 0.05 + 0.3 * t]
    )
    boxes[:, 1] = np.column_stack(
        [12.0 + 8.0 * t, np.full(f, 1.75), *np.tile([4.5, 1.9, 0.0], (f, 1)).T]
    )
    boxes[:, 2] = [20.0, -7.5, 4.4, 1.8, 0.0]  # parked
    boxes[:, 3] = [-20.0, 1.75, 4.4, 1.8, math.pi]
    xs = np.arange(-40.0, 45.0, 14.0)
    sb = np.array([[x, side * 16.0, 10.0, 6.0, 0.0] for x in xs for side in (-1, 1)])
    sz = np.tile([0.0, 8.0], (len(sb), 1))
    layers = {
        "drivable": shapely.box(-60, -9, 60, 9),
        "lane_surfaces": shapely.box(-60, -7, 60, 7),
        "lane_boundaries": MultiLineString([[(-60, y), (60, y)] for y in (-7.0, 0.0, 7.0)]),
        "markings": LineString([(10, -7), (10, 7)]),
        "centerlines": MultiLineString([[(-60, -3.5), (60, -3.5)], [(-60, 3.5), (60, 3.5)]]),
        "junctions": shapely.box(-5, -9, 5, 9),
        "parking": shapely.box(15, -9, 30, -6),
        "sidewalks": shapely.box(-60, 9, 60, 12).union(shapely.box(-60, -12, 60, -9)),
    }
    return scene_factory(
        boxes,
        layers=layers,
        structures=Structures(sb, sz, np.full(len(sb), 5, dtype=np.int64)),
        lidar=CPU.lidar,
        parked=[False, False, True, False],
        speeds=5.0,
        scenario="street",
    )


def check_scene_bev(scene: Scene, frame: int) -> None:
    """The acceptance checks of the BEV on one frame of a scene with a LiDAR (cpu preset)."""
    pr, g = CPU, CPU.grid
    v, th = pr.n_z, pr.t_history
    sweeps = {f: scene.lidar(f) for f in range(max(frame - th + 1, 0), frame + 1)}
    s = featurize(scene, frame, pr, sweeps=sweeps)
    assert s.lidar.shape == (8 * 5, 200, 200) and s.map.shape == (len(BEV_MAP_LAYERS), 200, 200)
    pose = scene.ego_pose(frame)
    # D and the map layers equal contains_xy at the cell centres.
    assert int((s.drivable != rasterize_reference(scene.drivable, pose, g)).sum()) == 0
    assert 0 < s.drivable.sum() < s.drivable.size
    hw = default_half_width(g)
    for m, name in enumerate(BEV_MAP_LAYERS):
        geom = (
            traffic_light_geometry(scene, frame)
            if name == "traffic_lights"
            else layer_geometry(scene.map, name)
        )
        ref = rasterize_reference(polygonal(geom, hw), pose, g)
        assert int((s.map[m] != ref).sum()) == 0, name
    # Occupancy of the current sweep: the plain loop over its points, heights above the map's
    # terrain (none on a level map).
    terrain = scene_terrain(scene)
    ground = None if terrain is None else GroundWave.from_terrain(terrain, pose, pose)
    assert (s.lidar[:v] == voxelize_reference(sweeps[frame], pr, ground=ground)).all()
    assert s.lidar[:v].sum() > 1000
    # Past sweeps: the independent route ego(f) -> world -> ego(now) gives the same voxels
    # (up to points within float rounding of a cell edge), each point's height taken above the
    # terrain at its world position (the sweep's z = 0 is the terrain under the SDV back then).
    for t in range(1, th):
        if frame - t < 0:
            assert s.lidar[t * v : (t + 1) * v].sum() == 0
            continue
        pts = sweeps[frame - t].astype(np.float64)
        then = scene.ego_pose(frame - t)
        world = frame_to_world(pts[:, :2], then)
        cur = world_to_frame(world, pose)
        z = pts[:, 2]
        if terrain is not None:
            z = z - (terrain.height(world[:, 0], world[:, 1]) - terrain.height(*then[:2]))
        expected = voxelize(np.column_stack([cur, z]), pr)
        block = s.lidar[t * v : (t + 1) * v]
        bad = np.argwhere(block != expected)
        if terrain is None:
            assert len(bad) <= 1e-3 * expected.sum() + 2
        else:
            # On a slope the BEV takes the ground at the cell's centre (GroundWave), not at
            # the point: a point within a few centimetres of a height bin's edge may move to
            # the neighbouring bin of its cell (or out of the lowest or highest), nowhere else.
            assert len(bad) <= 3e-3 * expected.sum() + 2
            for k, i, j in bad:
                lo, hi = max(k - 1, 0), min(k + 2, v)
                other = expected if block[k, i, j] else block
                assert k in (0, v - 1) or other[lo:hi, i, j].any(), (t, k, i, j)
    # Static structures: above-ground cells on building footprints seen in the oldest sweep
    # coincide (within one cell) with those of the current sweep.
    st = scene.map.structures
    if len(st) == 0:
        return
    foot = shapely.union_all([Polygon(c) for c in box_corners(st.boxes)]).buffer(g.cell)
    on_struct = rasterize(foot, pose, g).astype(bool)
    high = int(math.ceil((0.6 - pr.z_min) / pr.z_cell))
    now = s.lidar[high:v].any(axis=0) & on_struct
    near_now = np.zeros_like(now)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            near_now |= np.roll(np.roll(now, di, 0), dj, 1)
    t = min(th - 1, frame)
    past = s.lidar[t * v + high : (t + 1) * v].any(axis=0) & on_struct
    assert now.sum() > 20 and past.sum() > 20
    assert (past & near_now).sum() >= 0.8 * past.sum()
    moved = np.hypot(*(scene.ego_pose(frame)[:2] - scene.ego_pose(frame - t)[:2]))
    if moved > 1.5:
        raw = voxelize(sweeps[frame - t], pr)[high:].any(axis=0) & on_struct
        assert (raw & near_now).sum() < 0.8 * max(raw.sum(), 1)


def test_acceptance_on_real_sensor_street_scene(sensor_scene):
    check_scene_bev(sensor_scene, 5)


def test_acceptance_on_generated_urban_scene():
    import scenegym

    scene = scenegym.generate_scene("urban", seed=0, preset="cpu", duration_s=1.0)
    assert scene.lidar_source is not None and len(scene.map.structures) > 0
    check_scene_bev(scene, min(scene.n_frames - 1, CPU.t_history + 2))
    paper = featurize(scene, 0, "paper")
    assert paper.lidar.shape == (16 * 10, 938, 625) and paper.drivable.shape == (938, 625)
    assert paper.map.shape == (len(BEV_MAP_LAYERS), 938, 625)
    ref = rasterize_reference(scene.drivable, scene.ego_pose(0), PAPER.grid)
    assert int((paper.drivable != ref).sum()) == 0
