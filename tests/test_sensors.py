"""Tests of the LiDAR (scenegym.sensors): caster vs brute force, occlusion, frames, materials."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, box

from scenegym.geometry import box_corners, boxes_world_to_frame, frame_to_world, world_to_frame
from scenegym.presets import PRESETS, LidarConfig
from scenegym.scenario import load_scenario
from scenegym.scene import ACTOR_CLASSES, MAP_LAYERS, MATERIALS, MapLayers, Scene, Structures
from scenegym.sensors import (
    GROUND,
    NO_HIT,
    Boxes3D,
    GroundConfig,
    GroundRaster,
    LidarSource,
    MaterialRaster,
    Sweep,
    actor_primitives,
    cast_rays,
    cast_rays_reference,
    curb_lines,
    ground_lift,
    make_lidar_source,
    raycast,
)
from scenegym.sensors.lidar import structure_primitives
from scenegym.world import build_scene_map

M = {name: i for i, name in enumerate(MATERIALS)}
PED, CYC = ACTOR_CLASSES.index("pedestrian"), ACTOR_CLASSES.index("cyclist")

# A small sensor for the brute-force comparisons; includes a horizontal beam (0 deg) and beams
# pointing up, which exercise the degenerate branches of the slab tests.
SMALL = LidarConfig(
    beam_angles_deg=(10.0, 2.0, 0.0, -1.0, -3.0, -6.0, -10.0, -15.0, -20.0, -24.8),
    n_azimuth=720,
    range_noise_std=0.0,
    dropout=0.0,
    intensity_noise_std=0.0,
)
# The cpu sensor without noise, losses or spurious returns.
QUIET = dataclasses.replace(
    PRESETS["cpu"].lidar,
    range_noise_std=0.0,
    dropout=0.0,
    intensity_noise_std=0.0,
    detection_threshold=1e-12,
    spurious_rate=0.0,
)


def cross_map(structures: Structures | None = None) -> MapLayers:
    """Two crossing 14 m roads, 3 m sidewalks, a centre line on the x road; world frame."""
    drivable = box(-150, -7, 150, 7).union(box(-7, -150, 7, 150))
    sidewalks = box(-150, -10, 150, 10).union(box(-10, -150, 10, 150)).difference(drivable)
    layers = {name: shapely.GeometryCollection() for name in MAP_LAYERS}
    layers.update(
        drivable=drivable,
        lane_surfaces=drivable,
        sidewalks=sidewalks,
        markings=LineString([(-150, 0), (-8, 0)]).union(LineString([(8, 0), (150, 0)])),
    )
    return MapLayers(layers, structures if structures is not None else Structures.empty())


def random_world(seed: int, n_actors: int = 30, n_structures: int = 25):
    """A random layout around an ego at the origin (two frames, actors move)."""
    rng = np.random.default_rng(seed)
    a = n_actors + 1
    boxes = np.zeros((2, a, 5))
    # Actors at least 12 m and structures at least 35 m from the ego (none contains the sensor).
    ang, dist = rng.uniform(-np.pi, np.pi, a), rng.uniform(12, 60, a)
    boxes[:, :, 0] = dist * np.cos(ang)
    boxes[:, :, 1] = dist * np.sin(ang)
    boxes[:, :, 2] = rng.uniform(3.5, 12.0, a)
    boxes[:, :, 3] = rng.uniform(1.6, 2.6, a)
    boxes[:, :, 4] = rng.uniform(-np.pi, np.pi, a)
    boxes[1, :, 0] += rng.uniform(-1, 1, a)
    boxes[:, 0] = [0.0, 0.0, 4.6, 1.9, rng.uniform(-np.pi, np.pi)]
    valid = np.ones((2, a), dtype=bool)
    valid[1, 1] = False
    boxes[1, 1] = np.nan
    z = np.stack([rng.uniform(0, 0.3, a), rng.uniform(1.4, 3.8, a)], axis=1)
    classes = rng.integers(0, 4, a)
    s = n_structures
    ang, dist = rng.uniform(-np.pi, np.pi, s), rng.uniform(35, 110, s)
    st_boxes = np.stack(
        [
            dist * np.cos(ang),
            dist * np.sin(ang),
            rng.uniform(0.3, 30, s),
            rng.uniform(0.3, 20, s),
            rng.uniform(-np.pi, np.pi, s),
        ],
        axis=1,
    )
    st_z = np.stack([rng.uniform(0, 3, s), rng.uniform(0.5, 25, s)], axis=1)
    # An overpass above the sensor (its footprint contains the sensor) and a box straddling
    # the azimuth seam (directly behind the ego).
    st_boxes[0] = [0.0, 0.0, 100.0, 12.0, 0.3]
    st_z[0] = [4.0, 1.5]
    st_boxes[1] = [-25.0, 0.0, 3.0, 12.0, 0.0]
    st_z[1] = [0.0, 5.0]
    materials = rng.integers(5, 8, s)  # buildings, poles (cylinders), trees (trunk + crown)
    materials[:2] = M["building"]
    structures = Structures(st_boxes, st_z, materials)
    # Pedestrians and cyclists 4-25 m away, walking and riding (their own draws: the vehicles
    # and structures above are those of the vehicle-only layout).
    vru = np.random.default_rng(seed + 1000)
    n_ped, n_cyc = 6, 4
    n_vru = n_ped + n_cyc
    ang, dist = vru.uniform(-np.pi, np.pi, n_vru), vru.uniform(4, 25, n_vru)
    heading = vru.uniform(-np.pi, np.pi, n_vru)
    v_b = np.zeros((2, n_vru, 5))
    v_b[:, :, 0] = dist * np.cos(ang)
    v_b[:, :, 1] = dist * np.sin(ang)
    v_b[:, :n_ped, 2:4] = vru.uniform(0.5, 0.9, (n_ped, 2))
    v_b[:, n_ped:, 2] = vru.uniform(1.6, 1.9, n_cyc)
    v_b[:, n_ped:, 3] = vru.uniform(0.55, 0.75, n_cyc)
    v_b[:, :, 4] = heading
    speed = np.concatenate([vru.uniform(0.8, 1.8, n_ped), vru.uniform(3, 7, n_cyc)])
    v_b[1, :, 0] += 0.1 * speed * np.cos(heading)
    v_b[1, :, 1] += 0.1 * speed * np.sin(heading)
    v_b[1, :, 4] += vru.uniform(-0.1, 0.1, n_vru)
    boxes = np.concatenate([boxes, v_b], axis=1)
    valid = np.concatenate([valid, np.ones((2, n_vru), bool)], axis=1)
    z = np.concatenate([z, np.stack([np.zeros(n_vru), vru.uniform(1.5, 1.9, n_vru)], 1)])
    classes = np.concatenate([classes, np.repeat([PED, CYC], [n_ped, n_cyc])])
    return cross_map(structures), boxes, valid, z, classes


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_caster_matches_brute_force_reference(seed):
    scene_map, boxes, valid, z, classes = random_world(seed)
    src = make_lidar_source(scene_map, boxes, valid, z, classes, 0, SMALL, seed)
    par = LidarSource(scene_map, boxes, valid, z, classes, 0, SMALL, seed, parallel=True)
    for frame in range(2):
        fast, prims = src.cast(frame, method="numba")
        ref, _ = src.cast(frame, method="reference")
        threaded, _ = par.cast(frame)
        assert raycast._cast_parallel.signatures, "the threaded kernel ran"
        np.testing.assert_array_equal(threaded.t, fast.t)
        np.testing.assert_array_equal(threaded.prim, fast.prim)
        assert fast.t.shape == (SMALL.n_beams, SMALL.n_azimuth)
        np.testing.assert_array_equal(np.isfinite(fast.t), np.isfinite(ref.t))
        both = np.isfinite(ref.t)
        assert np.abs(fast.t[both] - ref.t[both]).max() < 1e-3  # 1 mm
        # Ties (rays through an edge shared by two boxes) may pick either box.
        assert (fast.prim == ref.prim).mean() > 0.999
        same = fast.prim == ref.prim
        assert np.abs(fast.cos_incidence[same] - ref.cos_incidence[same]).max() < 1e-4
        kinds = set(np.unique(fast.prim[fast.prim >= 0]))
        assert len(kinds) > 10, "the layout should put many boxes in view"
        assert (fast.prim == GROUND).any() and (fast.prim == NO_HIT).any()
        # The overpass (structure 0) is hit from below by the upward beam.
        assert (prims.owner[fast.prim[fast.prim >= 0]] == -1).any()
        # Pedestrians and cyclists are hit, on their own materials and shapes (cylinders).
        hit = fast.prim[fast.prim >= 0]
        vru_hit = np.isin(prims.owner[hit], np.flatnonzero(classes >= PED))
        assert vru_hit.sum() > 20
        assert set(prims.material[hit[vru_hit]]) == {M["pedestrian"], M["cyclist"]}
        assert (prims.kind[hit[vru_hit]] == raycast.CYLINDER).any()


def test_caster_matches_reference_paper_preset():
    scene_map, boxes, valid, z, classes = random_world(7, n_actors=45, n_structures=40)
    lidar = dataclasses.replace(PRESETS["paper"].lidar, range_noise_std=0.0, dropout=0.0)
    src = make_lidar_source(scene_map, boxes, valid, z, classes, 0, lidar, 0)
    fast = src.sweep(0, noise=False)
    ref = src.sweep(0, method="reference", noise=False)
    assert fast.range.shape == (64, 2083) and fast.range.dtype == np.float32
    assert np.abs(fast.range.astype(np.float64) - ref.range).max() < 1e-3
    assert (fast.owner == ref.owner).mean() > 0.999


@pytest.mark.parametrize("noise", [False, True])
def test_sweep_finish_matches_reference(noise):
    scene_map, boxes, valid, z, classes = random_world(3)
    src = make_lidar_source(scene_map, boxes, valid, z, classes, 0, PRESETS["cpu"].lidar, 5)
    hits, prims = src.cast(0)
    fast = src._finish(0, hits, prims, noise=noise, fast=True)
    ref = src._finish(0, hits, prims, noise=noise, fast=False)
    np.testing.assert_array_equal(fast.range > 0, ref.range > 0)
    assert np.abs(fast.range - ref.range).max() < 1e-5
    assert np.abs(fast.intensity.astype(int) - ref.intensity).max() <= 1
    assert (fast.material == ref.material).mean() > 0.9999
    np.testing.assert_array_equal(fast.owner == Sweep.GROUND_OWNER, ref.owner == Sweep.GROUND_OWNER)


def labelled_points(scene: Scene, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """``scene.lidar(frame)`` and the owner of each point (same order: row-major hits)."""
    src = scene.lidar_source
    assert isinstance(src, LidarSource)
    sweep = src.sweep(frame)
    pts = scene.lidar(frame)
    return pts, sweep.owner[sweep.range > 0]


def lift(scene: Scene, frame: int, actor: int) -> float:
    """Height of the ground under ``actor`` above the ground under the SDV [m]: where the
    actor's points sit in the ego frame (curbs and camber), ``z`` being from its own ground."""
    src = scene.lidar_source
    assert isinstance(src, LidarSource)
    x, y = scene.boxes[frame, actor, :2]
    return float(src.ground.lookup(x, y)) - src.ground_height(frame)


def three_actor_boxes(ego_heading: float) -> np.ndarray:
    """Ego at (5, -3.5); a car 12 m ahead of it; a second car hidden behind a bus; a far car."""
    pose = np.array([5.0, -3.5, ego_heading])
    c, s = math.cos(ego_heading), math.sin(ego_heading)

    def ahead(dx, dy, theta, length, width):
        return [pose[0] + c * dx - s * dy, pose[1] + s * dx + c * dy, length, width, theta]

    frame = np.array(
        [
            [pose[0], pose[1], 4.6, 1.9, ego_heading],  # 0: SDV
            ahead(12.0, 0.0, ego_heading + 0.2, 4.5, 1.9),  # 1: visible car
            ahead(0.0, 14.0, ego_heading, 12.0, 2.6),  # 2: bus, left of the ego
            ahead(0.0, 24.0, ego_heading + 0.1, 4.4, 1.8),  # 3: car hidden behind the bus
            ahead(-30.0, 0.0, ego_heading, 4.4, 1.8),  # 4: car behind the ego
        ]
    )
    return np.stack([frame, frame])


Z = np.array([[0.0, 1.6], [0.0, 1.5], [0.0, 3.2], [0.0, 1.5], [0.0, 1.5]])
CLASSES = np.array([0, 0, 3, 1, 0])


@pytest.mark.parametrize("heading", [0.0, 2.4, -1.1])
def test_visible_actor_points_inside_its_box(heading, scene_factory):
    lidar = dataclasses.replace(QUIET, mount_x=0.8)
    scene = scene_factory(
        three_actor_boxes(heading), z=Z, classes=CLASSES, layers=cross_map(), lidar=lidar
    )
    pts, owner = labelled_points(scene, 0)
    assert pts.dtype == np.float32 and pts.shape[1] == 4
    ego_box = scene.boxes[0, 0]
    pose = np.array([ego_box[0], ego_box[1], ego_box[4]])
    for actor, at_least in ((1, 30), (4, 10)):
        mine = pts[owner == actor]
        assert len(mine) > at_least, f"actor {actor} should be seen"
        b = boxes_world_to_frame(scene.boxes[0, actor], pose)
        local = world_to_frame(mine[:, :2].astype(np.float64), np.array([b[0], b[1], b[4]]))
        assert (np.abs(local[:, 0]) <= b[2] / 2 + 1e-3).all()
        assert (np.abs(local[:, 1]) <= b[3] / 2 + 1e-3).all()
        dz = lift(scene, 0, actor)
        assert (mine[:, 2] >= Z[actor, 0] + dz - 1e-3).all()
        assert (mine[:, 2] <= Z[actor, 0] + Z[actor, 1] + dz + 1e-3).all()
    assert not (owner == 0).any(), "the SDV's own box must not be hit"


def test_noisy_points_near_their_box(scene_factory):
    scene = scene_factory(
        three_actor_boxes(0.3),
        z=Z,
        classes=CLASSES,
        layers=cross_map(),
        lidar=PRESETS["cpu"].lidar,
        seed=3,
    )
    pts, owner = labelled_points(scene, 0)
    mine = pts[owner == 1]
    b = boxes_world_to_frame(scene.boxes[0, 1], scene.ego_pose(0))
    local = world_to_frame(mine[:, :2].astype(np.float64), np.array([b[0], b[1], b[4]]))
    tol = 6 * 5 * PRESETS["cpu"].lidar.range_noise_std  # the noise grows to 5x on weak returns
    assert len(mine) > 30
    assert (np.abs(local[:, 0]) <= b[2] / 2 + tol).all()
    assert (np.abs(local[:, 1]) <= b[3] / 2 + tol).all()


def test_hidden_actor_gets_no_points(scene_factory):
    boxes = three_actor_boxes(0.7)
    scene = scene_factory(boxes, z=Z, classes=CLASSES, layers=cross_map(), lidar=QUIET)
    _, owner = labelled_points(scene, 0)
    assert (owner == 2).sum() > 50
    assert not (owner == 3).any(), "the car behind the bus must be occluded"
    # Without the bus the same car is seen: the test can fail.
    boxes_no_bus = boxes.copy()
    boxes_no_bus[:, 2] = np.nan
    scene = scene_factory(boxes_no_bus, z=Z, classes=CLASSES, layers=cross_map(), lidar=QUIET)
    _, owner = labelled_points(scene, 0)
    assert (owner == 3).sum() > 10


def test_structures_occlude_and_are_hit(scene_factory):
    boxes = three_actor_boxes(0.0)
    # A building wall between the ego and the car ahead.
    wall = Structures(
        np.array([[11.0, -3.5, 0.5, 8.0, 0.0]]), np.array([[0.0, 6.0]]), np.array([5])
    )
    scene = scene_factory(boxes, z=Z, classes=CLASSES, layers=cross_map(wall), lidar=QUIET)
    pts, owner = labelled_points(scene, 0)
    assert not (owner == 1).any()
    wall_pts = pts[owner == -1]
    assert len(wall_pts) > 50
    np.testing.assert_allclose(wall_pts[:, 0], 6.0 - 0.25, atol=1e-3)  # the wall's near face


@pytest.mark.parametrize("heading", [0.0, 1.9])
def test_ground_points_at_zero_height(heading, scene_factory):
    """Flat ground (``GroundConfig(flat=True)``): every ground point at z = 0."""
    lidar = dataclasses.replace(QUIET, mount_x=1.2, mount_height=1.9)
    scene = scene_factory(
        three_actor_boxes(heading), z=Z, classes=CLASSES, layers=cross_map(), lidar=lidar
    )
    s = scene
    flat = make_lidar_source(
        s.map, s.boxes, s.valid, s.z, s.classes, 0, lidar, 0, ground=GroundConfig(flat=True)
    )
    scene = dataclasses.replace(scene, lidar_source=flat)
    pts, owner = labelled_points(scene, 0)
    ground = pts[owner == Sweep.GROUND_OWNER]
    assert len(ground) > 0.5 * len(pts)
    assert np.abs(ground[:, 2]).max() < 1e-3
    # The nearest ground ring: lowest beam from the mount height, around the sensor.
    horiz = np.hypot(ground[:, 0] - lidar.mount_x, ground[:, 1])
    expected = lidar.mount_height / math.tan(-lidar.beam_angles().min())
    assert horiz.min() == pytest.approx(expected, rel=1e-3)


@pytest.mark.parametrize(("heading", "preset"), [(0.0, "cpu"), (1.9, "paper")])
def test_ground_relief_curbs_and_camber(heading, preset, scene_factory):
    """The default ground: ground points lie on the relief (the ego frame's z = 0 under the
    SDV), sidewalks a curb height above the gutter, the road's crown above its edges."""
    lidar = dataclasses.replace(PRESETS[preset].lidar, range_noise_std=0.0, dropout=0.0)
    boxes = three_actor_boxes(heading)
    scene = scene_factory(boxes, z=Z, classes=CLASSES, layers=cross_map(), lidar=lidar, seed=4)
    src = scene.lidar_source
    relief = src.ground
    assert 0.10 <= relief.curb <= 0.20 and 0.015 <= relief.camber <= 0.025
    pts, owner = labelled_points(scene, 0)
    ground = pts[owner == Sweep.GROUND_OWNER].astype(np.float64)
    world = frame_to_world(ground[:, :2], scene.ego_pose(0))
    expected = relief.lookup(world[:, 0], world[:, 1]) - src.ground_height(0)
    err = ground[:, 2] - expected
    layers = scene.map.layers
    edge = shapely.boundary(layers["drivable"])
    d = shapely.distance(edge, shapely.points(world))
    # On the cell tops (to a camber step), but on the curbs' faces: off the tops only there.
    assert (np.abs(err) < 0.005).mean() > 0.95
    assert np.abs(err).max() < relief.curb + 0.01
    assert np.abs(err[d > 0.25]).max() < 0.02  # away from the curbs: verge and camber stairs
    on_road = shapely.contains_xy(layers["drivable"], world[:, 0], world[:, 1])
    on_walk = shapely.contains_xy(layers["sidewalks"], world[:, 0], world[:, 1])
    top = np.abs(err) < 0.005  # hits on cell tops (not on a curb's face)
    gutter = on_road & top & (d < 0.4) & (np.abs(world).max(axis=1) > 10.0)  # by a sidewalk
    walk = on_walk & top & (d > 0.3)
    crown = on_road & top & (d > 3.6)
    curb_seen = np.median(ground[walk, 2]) - np.median(ground[gutter, 2])
    assert curb_seen == pytest.approx(relief.curb, abs=0.015)
    crown_seen = np.median(ground[crown, 2]) - np.median(ground[gutter, 2])
    assert crown_seen == pytest.approx(relief.camber * 3.5, abs=0.012)
    # Curb faces are hit: points between the gutter's and the sidewalk's heights at the curb.
    face = on_road & (d < 0.2) & (err > 0.01)
    assert face.sum() > 0


@pytest.mark.parametrize(("seed", "sloped"), [(0, True), (2, False)])
def test_ground_relief_fast_equals_reference(seed, sloped):
    """``GroundRaster.from_materials``: the lookup-table masks composed in one pass (and the
    terrain's swell added row by row) give the plain numpy heights, cell for cell, on a
    generated city map (every material present)."""
    scene_map = build_scene_map(load_scenario("city"), seed, 2.0).layers
    materials = MaterialRaster.from_map(scene_map)
    assert len(np.unique(materials.codes)) >= 4  # asphalt, paint, concrete, grass at least
    fast = GroundRaster.from_materials(materials, GroundConfig(), seed)
    ref = GroundRaster.from_materials(materials, GroundConfig(), seed, method="reference")
    assert (fast.terrain is not None) == sloped and fast.terrain == ref.terrain
    dtype = np.uint16 if sloped else np.uint8
    assert fast.heights.dtype == dtype and fast.heights.shape == materials.codes.shape
    np.testing.assert_array_equal(fast.heights, ref.heights)
    assert (fast.curb, fast.camber) == (ref.curb, ref.camber)
    assert len(np.unique(fast.heights)) > 3  # camber, verges and curbs, not a flat field
    with pytest.raises(ValueError, match="method"):
        GroundRaster.from_materials(materials, GroundConfig(), seed, method="slow")


def test_terrain_draws_and_validation():
    cfg = GroundConfig()
    drawn = [cfg.draw_terrain(seed) for seed in range(200)]
    sloped = [t for t in drawn if t is not None]
    assert 0.35 < len(sloped) / len(drawn) < 0.65  # slope_share 0.5
    grades = np.array([t.grade for t in sloped])
    assert grades.min() >= 0.01 and grades.max() <= 0.04
    # The curb and camber of a seed do not depend on the terrain's draws.
    assert GroundConfig(slope_share=0.0).draw(3) == cfg.draw(3)
    assert GroundConfig(slope_share=0.0).draw_terrain(3) is None
    assert GroundConfig(flat=True).draw_terrain(0) is None
    t = sloped[0]
    x = np.linspace(-500, 500, 20001)
    h = t.height(x * math.cos(t.direction), x * math.sin(t.direction))
    assert np.abs(np.gradient(h, x)).max() == pytest.approx(t.grade, rel=1e-3)
    for bad in ({"grade": (0.0, 0.2)}, {"slope_share": 1.5}, {"wavelength": (10.0, 20.0)}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            GroundConfig(**bad)


SLOPED = GroundConfig(slope_share=1.0, grade=(0.06, 0.06), wavelength=(120.0, 120.0))


@pytest.mark.parametrize("seed", [0, 3])
def test_sloped_ground_caster_matches_reference(seed):
    """A steep swell (6% grade, 120 m wavelength: ground above the sensor within range, so
    level and rising beams hit it too): the fast caster gives the reference's hits, ground
    returns lie on the terrain in the ego frame, actors and structures stand on it."""
    scene_map, boxes, valid, z, classes = random_world(seed)
    src = make_lidar_source(scene_map, boxes, valid, z, classes, 0, SMALL, seed, ground=SLOPED)
    ground = src.ground
    assert ground.terrain is not None and ground.heights.dtype == np.uint16
    assert ground.h_max - ground.h_min > 2.0  # a 2.3 m swell
    fast, prims = src.cast(0)
    ref, _ = src.cast(0, method="reference")
    np.testing.assert_array_equal(np.isfinite(fast.t), np.isfinite(ref.t))
    both = np.isfinite(ref.t)
    assert np.abs(fast.t[both] - ref.t[both]).max() < 1e-3
    assert (fast.prim == ref.prim).mean() > 0.999
    up = SMALL.beam_angles() >= 0
    assert (fast.prim[up] == GROUND).any(), "a level or rising beam meets the slope"
    # Every structure's bottom is at or below the ground under its corners and centre.
    st = prims.owner < 0
    corners = np.concatenate([box_corners(prims.boxes[st]), prims.boxes[st, None, :2]], 1)
    g = ground.lookup(corners[..., 0], corners[..., 1])
    flat_z = structure_primitives(scene_map).z
    np.testing.assert_allclose(prims.z[st, 0], flat_z[:, 0] + g.min(axis=1))
    # Outside the raster the ground continues at the edge cell's height (no cliff).
    x_out = ground.x0 - 50.0
    y_in = ground.y0 + 0.5 * ground.cell * ground.heights.shape[0]
    assert ground.lookup(x_out, y_in) == ground.lookup(ground.x0 + 1e-6, y_in)


def test_ground_lift_puts_actors_on_the_ground():
    """``ground_lift``: the relief under each valid actor above the relief under the SDV (a
    live scene), or the seed's terrain alone (a stored scene: no LiDAR source), within a curb
    and camber of the exact one; the SDV's own lift is 0."""
    import scenegym

    scene = scenegym.generate_scene("urban", seed=0, preset="cpu", duration_s=0.3)
    src = scene.lidar_source
    assert isinstance(src, LidarSource) and src.ground.terrain is not None
    frame = 2
    lift = ground_lift(scene, frame)
    ok = scene.valid[frame]
    x, y = scene.boxes[frame, ok, 0], scene.boxes[frame, ok, 1]
    np.testing.assert_allclose(lift[ok], src.ground.lookup(x, y) - src.ground_height(frame))
    assert (lift[~ok] == 0).all() and lift[scene.ego_index] == 0.0
    assert np.ptp(lift[ok]) > 0.2
    stored = dataclasses.replace(scene, lidar_source=None)
    approx = ground_lift(stored, frame)
    assert approx[scene.ego_index] == pytest.approx(0.0)
    relief = src.ground.curb + src.ground.camber * 3.5 + 2 * 0.002
    assert np.abs(approx[ok] - lift[ok]).max() <= relief
    level = scenegym.generate_scene("urban", seed=2, preset="cpu", duration_s=0.3)
    assert (ground_lift(dataclasses.replace(level, lidar_source=None), 1) == 0).all()


def test_scene_lidar_matches_independent_projection(scene_factory):
    """``Scene.lidar`` (ego frame) equals world hit points from the reference, transformed."""
    lidar = dataclasses.replace(QUIET, mount_x=0.5)
    scene = scene_factory(
        three_actor_boxes(2.0), z=Z, classes=CLASSES, layers=cross_map(), lidar=lidar
    )
    src = scene.lidar_source
    ref, _ = src.cast(1, method="reference")
    origin, heading = src.sensor_pose(1)
    ok = np.isfinite(ref.t) & (ref.t >= lidar.min_range)
    b, a = np.nonzero(ok)
    el, phi = lidar.beam_angles()[b], lidar.azimuths()[a] + heading
    world = origin + ref.t[b, a, None] * np.stack(
        [np.cos(el) * np.cos(phi), np.cos(el) * np.sin(phi), np.sin(el)], axis=1
    )
    ego = world_to_frame(world[:, :2], scene.ego_pose(1))
    pts = scene.lidar(1)
    assert pts.shape == (len(b), 4)
    np.testing.assert_allclose(pts[:, :2], ego, atol=1e-3)
    np.testing.assert_allclose(pts[:, 2], world[:, 2] - src.ground_height(1), atol=1e-3)
    assert (pts[:, 3] >= 0).all() and (pts[:, 3] <= 1).all()


def test_ground_materials_follow_the_map(scene_factory):
    scene = scene_factory(
        three_actor_boxes(0.0), z=Z, classes=CLASSES, layers=cross_map(), lidar=QUIET
    )
    src = scene.lidar_source
    sweep = src.sweep(0)
    ground = sweep.owner == Sweep.GROUND_OWNER
    origin, heading = src.sensor_pose(0)
    b, a = np.nonzero(ground)
    el, phi = src.beam_angles[b], src.azimuths[a] + heading
    horiz = sweep.true_range[b, a] * np.cos(el)
    x, y = origin[0] + horiz * np.cos(phi), origin[1] + horiz * np.sin(phi)
    layers = scene.map.layers
    expected = np.full(len(x), M["grass"])
    expected[shapely.contains_xy(layers["drivable"], x, y)] = M["asphalt"]
    expected[shapely.contains_xy(layers["sidewalks"], x, y)] = M["concrete"]
    paint = shapely.buffer(layers["markings"], 0.075)
    expected[shapely.contains_xy(paint, x, y)] = M["lane_paint"]
    got = sweep.material[b, a]
    # The raster is exact to about one 0.1 m cell at edges.
    edge = shapely.dwithin(
        shapely.union_all(
            [shapely.boundary(g) for g in (layers["drivable"], layers["sidewalks"], paint)]
        ),
        shapely.points(x, y),
        0.2,
    )
    assert (got[~edge] == expected[~edge]).all()
    for name in ("asphalt", "concrete", "grass", "lane_paint"):
        assert (got == M[name]).sum() > 0, name
    inten = sweep.intensity[b, a].astype(float)
    assert inten[got == M["lane_paint"]].mean() > 2 * inten[got == M["asphalt"]].mean()
    assert inten[got == M["concrete"]].mean() > inten[got == M["asphalt"]].mean()


def test_material_raster_lookup():
    raster = MaterialRaster.from_map(cross_map())
    x = np.array([20.0, 20.0, 20.0, 50.0, 1e6])
    y = np.array([3.0, 8.5, 0.0, 50.0, 0.0])
    np.testing.assert_array_equal(
        raster.lookup(x, y),
        [M["asphalt"], M["concrete"], M["lane_paint"], M["grass"], M["grass"]],
    )
    assert raster.codes.dtype == np.uint8
    assert Point(20.0, 8.5).within(cross_map().layers["sidewalks"])


def test_deterministic_and_seeded_per_frame():
    scene_map, boxes, valid, z, classes = random_world(4)
    lidar = PRESETS["cpu"].lidar
    src = make_lidar_source(scene_map, boxes, valid, z, classes, 0, lidar, 11)
    again = make_lidar_source(scene_map, boxes, valid, z, classes, 0, lidar, 11)
    other = make_lidar_source(scene_map, boxes, valid, z, classes, 0, lidar, 12)
    r0, i0 = src(0)
    assert r0.dtype == np.float32 and i0.dtype == np.uint8
    assert r0.shape == i0.shape == (lidar.n_beams, lidar.n_azimuth)
    np.testing.assert_array_equal(r0, again(0)[0])
    np.testing.assert_array_equal(i0, again(0)[1])
    assert not np.array_equal(r0, other(0)[0])
    # Evaluation order does not matter, the cache changes nothing, and a pickled source gives
    # the same sweeps.
    r1 = src(1)[0]
    assert src(0)[0] is r0 and not r0.flags.writeable
    uncached = LidarSource(scene_map, boxes, valid, z, classes, 0, lidar, 11, cache_frames=0)
    np.testing.assert_array_equal(uncached(1)[0], r1)
    np.testing.assert_array_equal(uncached(0)[0], r0)
    assert uncached(0)[0] is not uncached(0)[0]
    blob = pickle.dumps(src)
    assert len(blob) < src.materials.codes.nbytes / 10, "the raster is rebuilt, not pickled"
    clone = pickle.loads(blob)
    np.testing.assert_array_equal(clone(1)[0], r1)
    # Noise and losses are there: the noise at least the configured size on strong returns and
    # at most 5x it; losses at least the uniform dropout.
    quiet = src.sweep(0, noise=False)
    both = (r0 > 0) & (quiet.range > 0) & (src.sweep(0).owner != Sweep.SPURIOUS_OWNER)
    err = r0[both] - quiet.range[both]
    assert lidar.range_noise_std <= np.std(err) <= 5 * lidar.range_noise_std
    assert np.abs(err).max() <= 5 * 4.5 * lidar.range_noise_std
    dropped = (quiet.range > 0) & (r0 == 0)
    assert dropped.sum() / (quiet.range > 0).sum() >= 0.7 * lidar.dropout
    assert (i0[r0 == 0] == 0).all()
    assert (r0[r0 > 0] <= lidar.max_range).all() and (r0[r0 > 0] >= lidar.min_range - 0.2).all()


def test_recycled_buffers_and_shared_map_rasters():
    """Sweeps come from recycled buffers: a live sweep is never overwritten by a later one, a
    freed buffer is reused; the sources of one map share its rasters."""
    from scenegym.sensors import buffers

    big = (64, 4096)
    a = buffers.empty(big, np.float32)
    a[:] = 1.0
    b = buffers.empty(big, np.float32)
    assert a.base is not b.base and not np.shares_memory(a, b)
    view = a[3:5]
    pooled = a.base is not None
    del a
    c = buffers.empty(big, np.float32)
    assert not np.shares_memory(c, view), "a buffer with a live view is not reused"
    np.testing.assert_array_equal(view, 1.0)
    held = len(buffers._buffers)
    del view, c
    d = buffers.empty(big, np.int32)
    if pooled:
        assert len(buffers._buffers) == held and any(d.base is x for x in buffers._buffers)
    del b, d
    scene_map, boxes, valid, z, classes = random_world(5)
    lidar = PRESETS["cpu"].lidar
    src = LidarSource(scene_map, boxes, valid, z, classes, 0, lidar, 3, cache_frames=0)
    same = LidarSource(scene_map, boxes, valid, z, classes, 0, lidar, 3, cache_frames=0)
    assert same.materials is src.materials and same.ground is src.ground
    first = src.sweep(0)
    kept = [first.range.copy(), first.intensity.copy(), first.owner.copy(), first.true_range.copy()]
    for frame in (1, 0, 1):
        src.sweep(frame)
    for arr, copy in zip((first.range, first.intensity, first.owner, first.true_range), kept):
        np.testing.assert_array_equal(arr, copy)
    again = src.sweep(0)
    np.testing.assert_array_equal(again.range, first.range)
    np.testing.assert_array_equal(again.owner, first.owner)


def test_max_range_limits_returns(scene_factory):
    lidar = dataclasses.replace(QUIET, max_range=20.0, min_range=0.5)
    scene = scene_factory(
        three_actor_boxes(0.0), z=Z, classes=CLASSES, layers=cross_map(), lidar=lidar
    )
    rng, _ = scene.range_image(0)
    assert rng.max() <= 20.0 and (rng > 0).any()
    assert not (labelled_points(scene, 0)[1] == 4).any(), "the car 30 m behind is out of range"


@pytest.mark.parametrize("size", [(4.5, 1.9), (0.73, 0.67), (1.75, 0.65)])
def test_actor_parts_stay_inside_the_box(size):
    n = len(ACTOR_CLASSES)
    boxes = np.array([[3.0, -2.0, *size, 0.7]] * n)
    z = np.array([[0.2, 1.5]] * n)
    parts = actor_primitives(boxes, z, np.arange(n), np.arange(n), None, np.full(n, 0.2))
    # Two parts per car, SUV and truck, one for the bus, four for a pedestrian, six for a cyclist.
    np.testing.assert_array_equal(parts.owner, [0, 0, 1, 1, 2, 2, 3] + [4] * 4 + [5] * 6)
    for p in range(len(parts)):
        local = world_to_frame(parts.boxes[p, None, :2], np.array([3.0, -2.0, 0.7]))[0]
        assert abs(local[0]) + parts.boxes[p, 2] / 2 <= size[0] / 2 + 1e-9
        assert abs(local[1]) + parts.boxes[p, 3] / 2 <= size[1] / 2 + 1e-9
        assert parts.z[p, 0] >= 0.2 - 1e-9 and parts.z[p].sum() <= 1.7 + 1e-9
    vehicle = parts.owner < PED
    assert (parts.material[vehicle] == M["vehicle_body"]).all()
    assert (parts.material[parts.owner == PED] == M["pedestrian"]).all()
    assert (parts.material[parts.owner == CYC] == M["cyclist"]).all()
    # The bicycle keeps its material's reflectivity, paint and clothing are the actor's.
    np.testing.assert_array_equal(parts.reflectivity[parts.owner == CYC] < 0, [1, 1, 1, 0, 0, 0])
    assert (parts.reflectivity[parts.owner < CYC] == np.float32(0.2)).all()
    # The legs are side by side, across the heading.
    legs = world_to_frame(parts.boxes[parts.owner == PED][:2, :2], np.array([3.0, -2.0, 0.7]))
    np.testing.assert_allclose(legs[:, 0], 0.0, atol=1e-12)
    assert legs[0, 1] == pytest.approx(0.2 * size[1]) and legs[1, 1] == pytest.approx(
        -0.2 * size[1]
    )


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_pedestrians_and_cyclists_return_points(preset, scene_factory):
    """Walkers and riders 5-20 m away (noise and losses on): returns within 15 m on each, on
    their shapes (inside the box, the legs apart), of their own materials."""
    ranges = np.array([5.0, 10.0, 15.0, 20.0])
    n = len(ranges)
    ego = [0.0, 0.0, 4.6, 1.9, 0.0]
    # Pedestrians walking away ahead and to the left, cyclists crossing to the right and behind.
    ang = np.linspace(0.2, 1.6, n)
    peds = [[r * np.cos(a), r * np.sin(a), 0.6, 0.65, a] for r, a in zip(ranges, ang)]
    cycs = [
        [r * np.cos(-a - 1.6), r * np.sin(-a - 1.6), 1.75, 0.65, -a] for r, a in zip(ranges, ang)
    ]
    frame = np.array([ego] + peds + cycs)
    classes = np.array([0] + [PED] * n + [CYC] * n)
    z = np.array([[0.0, 1.6]] + [[0.0, 1.75]] * (2 * n))
    lidar = PRESETS[preset].lidar
    scene = scene_factory(
        np.stack([frame, frame]), z=z, classes=classes, layers=cross_map(), lidar=lidar, seed=2
    )
    src = scene.lidar_source
    sweep = src.sweep(0)
    pts = scene.lidar(0)
    owner = sweep.owner[sweep.range > 0]
    counts = np.array([(owner == a).sum() for a in range(1, 2 * n + 1)])
    ped, cyc = counts[:n], counts[n:]
    assert (ped[ranges <= 15] >= (12 if preset == "cpu" else 40)).all(), ped
    assert (cyc[ranges <= 15] >= (12 if preset == "cpu" else 40)).all(), cyc
    assert ped[0] > ped[-1] and cyc[0] > cyc[-1], "fewer returns farther away"
    mats = sweep.material[sweep.range > 0]
    assert (mats[(owner >= 1) & (owner <= n)] == M["pedestrian"]).all()
    assert (mats[owner > n] == M["cyclist"]).all()
    tol = 5 * 4.5 * lidar.range_noise_std
    for a in range(1, 2 * n + 1):
        mine = pts[owner == a].astype(np.float64)
        b = scene.boxes[0, a]
        local = world_to_frame(mine[:, :2], np.array([b[0], b[1], b[4]]))
        assert (np.abs(local[:, 0]) <= b[2] / 2 + tol).all()
        assert (np.abs(local[:, 1]) <= b[3] / 2 + tol).all()
        assert (mine[:, 2] <= z[a].sum() + lift(scene, 0, a) + tol).all()
    # The nearest walker, seen from behind: below the hips its legs are two clusters side by
    # side, with the gap between them.
    mine = pts[owner == 1].astype(np.float64)
    b = scene.boxes[0, 1]
    local = world_to_frame(mine[:, :2], np.array([b[0], b[1], b[4]]))
    low = mine[:, 2] < 0.4 * z[1, 1] + lift(scene, 0, 1)
    assert (local[low, 1] > 0.05).sum() > 2 and (local[low, 1] < -0.05).sum() > 2
    assert not (np.abs(local[low, 1]) < 0.02).any()  # the gap is 5 cm wide


def test_caster_handles_empty_and_far_geometry():
    empty = Boxes3D(
        np.zeros((0, 5)), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    )
    args = (np.array([0.0, 0.0, 1.8]), 0.3, SMALL.beam_angles(), SMALL.azimuths(), 120.0)
    fast, ref = cast_rays(empty, *args), cast_rays_reference(empty, *args)
    np.testing.assert_array_equal(fast.prim, ref.prim)
    up = SMALL.beam_angles() >= 0
    assert (fast.prim[up] == NO_HIT).all() and (fast.prim[~up] == GROUND).all()
    far = Boxes3D(
        np.array([[500.0, 0.0, 10.0, 10.0, 0.0]]),
        np.array([[0.0, 50.0]]),
        np.array([5]),
        np.array([-1]),
    )
    assert (cast_rays(far, *args).prim >= 0).sum() == 0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"beam_angles_deg": ()}, "beam_angles_deg"),
        ({"beam_angles_deg": (-5.0, 1.0)}, "beam_angles_deg"),
        ({"beam_angles_deg": (2.0, 2.0)}, "beam_angles_deg"),
        ({"beam_angles_deg": (95.0, 0.0)}, "beam_angles_deg"),
        ({"max_range": -1.0}, "max_range"),
        ({"max_range": 0.0}, "max_range"),
        ({"min_range": -0.5}, "min_range"),
        ({"n_azimuth": 0}, "n_azimuth"),
        ({"mount_height": -1.0}, "mount_height"),
        ({"range_noise_std": -0.1}, "range_noise_std"),
        ({"dropout": 1.5}, "dropout"),
        ({"reflectivity": (0.5, 0.5)}, "reflectivity"),
        ({"reflectivity": (2.0,) * 8}, "reflectivity"),
        ({"intensity_noise_std": -1.0}, "intensity_noise_std"),
    ],
)
def test_bad_sensor_configuration_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        LidarConfig(**kwargs)


def test_bad_source_arguments_name_the_argument():
    scene_map, boxes, valid, z, classes = random_world(0, n_actors=3, n_structures=2)
    good = dict(
        scene_map=scene_map,
        boxes=boxes,
        valid=valid,
        z=z,
        classes=classes,
        ego_index=0,
        lidar=SMALL,
        seed=0,
    )
    make_lidar_source(**good)
    bad_valid = valid.copy()
    bad_valid[0, 0] = False
    cases = [
        ({"boxes": boxes[..., :4]}, "boxes"),
        ({"valid": valid.astype(int)}, "valid"),
        ({"z": z[:, :1]}, "z"),
        ({"classes": classes + 10}, "classes"),
        ({"ego_index": 99}, "ego_index"),
        ({"seed": -1}, "seed"),
        ({"lidar": PRESETS["cpu"]}, "lidar"),
        ({"scene_map": {}}, "scene_map"),
        ({"valid": bad_valid}, "ego_index"),
    ]
    for change, name in cases:
        with pytest.raises(ValueError, match=name):
            make_lidar_source(**{**good, **change})
    src = make_lidar_source(**good)
    with pytest.raises(ValueError, match="frame"):
        src(2)
    with pytest.raises(ValueError, match="method"):
        src.cast(0, method="embree")


@pytest.fixture(scope="module")
def urban_scene() -> Scene:
    import scenegym

    return scenegym.generate_scene("urban", seed=0, preset="cpu", duration_s=0.5)


def test_generated_scene_has_the_lidar(urban_scene):
    scene = urban_scene
    lidar = PRESETS["cpu"].lidar
    assert isinstance(scene.lidar_source, LidarSource)
    np.testing.assert_allclose(scene.beam_angles, lidar.beam_angles())
    np.testing.assert_allclose(scene.azimuths, lidar.azimuths())
    np.testing.assert_allclose(scene.sensor_offset, [lidar.mount_x, 0.0, lidar.mount_height])
    rng, inten = scene.range_image(0)
    assert rng.shape == inten.shape == (lidar.n_beams, lidar.n_azimuth)
    assert rng.dtype == np.float32 and inten.dtype == np.uint8
    assert (rng > 0).mean() > 0.5


def test_generated_scene_caster_matches_reference(urban_scene):
    s = urban_scene
    src = make_lidar_source(s.map, s.boxes, s.valid, s.z, s.classes, s.ego_index, QUIET, 0)
    for frame in (0, s.n_frames - 1):
        fast, prims = src.cast(frame)
        ref, _ = src.cast(frame, method="reference")
        np.testing.assert_array_equal(np.isfinite(fast.t), np.isfinite(ref.t))
        both = np.isfinite(ref.t)
        assert np.abs(fast.t[both] - ref.t[both]).max() < 1e-3
        assert (fast.prim == ref.prim).mean() > 0.999
        owners = prims.owner[fast.prim[fast.prim >= 0]]
        assert (owners >= 0).sum() > 100 and (owners < 0).sum() > 100, "actors and structures"


def test_generated_scene_points(urban_scene):
    s = urban_scene
    # All columns at the frame time: every actor point lies in its box at that time.
    lidar = dataclasses.replace(QUIET, rolling_shutter=False)
    src = make_lidar_source(s.map, s.boxes, s.valid, s.z, s.classes, s.ego_index, lidar, 0)
    scene = dataclasses.replace(s, lidar_source=src)
    frame = 2
    pts, owner = labelled_points(scene, frame)
    pose = scene.ego_pose(frame)
    ground = pts[owner == Sweep.GROUND_OWNER].astype(np.float64)
    assert len(ground) > 1000
    # On the map's relief, the ego frame's z = 0 on the ground under the SDV.
    world = frame_to_world(ground[:, :2], pose)
    err = ground[:, 2] - (src.ground.lookup(*world.T) - src.ground_height(frame))
    assert (np.abs(err) < 0.005).mean() > 0.95 and np.abs(err).max() < src.ground.curb + 0.01
    assert np.ptp(ground[:, 2]) > 0.1, "curbs and camber"
    seen = np.unique(owner[owner >= 0]).tolist()
    assert len(seen) >= 5
    for actor in seen:
        mine = pts[owner == actor]
        b = boxes_world_to_frame(scene.boxes[frame, actor], pose)
        local = world_to_frame(mine[:, :2].astype(np.float64), np.array([b[0], b[1], b[4]]))
        assert (np.abs(local[:, 0]) <= b[2] / 2 + 1e-3).all()
        assert (np.abs(local[:, 1]) <= b[3] / 2 + 1e-3).all()
        assert (mine[:, 2] <= scene.z[actor].sum() + lift(scene, frame, actor) + 1e-3).all()
    # Ground returns on the drivable region are road materials; the map has sidewalks too.
    sweep = src.sweep(frame)
    g = sweep.owner == Sweep.GROUND_OWNER
    origin, heading = src.sensor_pose(frame)
    b_i, a_i = np.nonzero(g)
    horiz = sweep.true_range[b_i, a_i] * np.cos(src.beam_angles[b_i])
    phi = src.azimuths[a_i] + heading
    x, y = origin[0] + horiz * np.cos(phi), origin[1] + horiz * np.sin(phi)
    on_road = shapely.contains_xy(scene.drivable, x, y)
    mat = sweep.material[b_i, a_i]
    road = np.isin(mat, [M["asphalt"], M["lane_paint"]])
    assert road[on_road].mean() > 0.97
    assert (mat == M["lane_paint"]).any() and (mat[~on_road] != M["asphalt"]).mean() > 0.5


def test_counter_based_noise_words_match_and_look_random():
    from scenegym.sensors.lidar import _ray_noise, _ray_word, _ray_words

    key = np.uint64(0x1234_5678_9ABC_DEF0)
    words = _ray_words(key, 200_000)
    assert all(_ray_word(key, i) == words[i] for i in (0, 1, 77, 199_999))
    z_r, z_i, u = _ray_noise(words)
    assert abs(z_r.mean()) < 0.01 and abs(z_r.std() - 1) < 0.01
    assert (
        abs(np.corrcoef(z_r, z_i)[0, 1]) < 0.01 and abs(np.corrcoef(z_r[1:], z_r[:-1])[0, 1]) < 0.01
    )
    assert abs(u.mean() - 0.5) < 0.005 and u.min() >= 0 and u.max() < 1


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-40, 40),
    y=st.floats(-40, 40),
    length=st.floats(0.2, 30),
    width=st.floats(0.2, 30),
    theta=st.floats(-math.pi, math.pi),
    z0=st.floats(0, 6),
    h=st.floats(0.1, 10),
    heading=st.floats(-math.pi, math.pi),
)
def test_single_box_matches_reference(x, y, length, width, theta, z0, h, heading):
    """Any box, near or far, above or below the sensor, around the azimuth seam, over it."""
    prims = Boxes3D(
        np.array([[x, y, length, width, theta]]),
        np.array([[z0, h]]),
        np.array([M["building"]]),
        np.array([-1]),
    )
    args = (np.array([0.5, -0.2, 1.8]), heading, SMALL.beam_angles(), SMALL.azimuths(), 120.0)
    fast, ref = cast_rays(prims, *args), cast_rays_reference(prims, *args)
    np.testing.assert_array_equal(np.isfinite(fast.t), np.isfinite(ref.t))
    both = np.isfinite(ref.t)
    assert np.abs(fast.t[both] - ref.t[both]).max() < 1e-3
    assert (fast.prim == ref.prim).mean() > 0.998


def test_curbs_are_lines_and_a_map_raster_channel():
    """The curbs (sidewalk edges along the road) as lines and as the BEV's ``curbs`` channel."""
    from scenegym.bev import BEV_MAP_LAYERS, map_raster

    m = cross_map()
    lines = curb_lines(m)
    # Both sides of the four arms, from the junction's corners (|x| or |y| = 7) to the map's end.
    assert lines.length == pytest.approx(8 * (150 - 7), rel=1e-3)
    assert shapely.distance(lines, shapely.boundary(m.layers["drivable"])) < 1e-9
    no_walks = MapLayers({**m.layers, "sidewalks": shapely.Polygon()}, m.structures)
    assert curb_lines(no_walks).is_empty
    grid = PRESETS["cpu"].grid
    assert "curbs" in BEV_MAP_LAYERS
    channel = map_raster(m, np.array([20.0, 0.0, 0.0]), grid, layers=("curbs",))[0]
    xs, ys = grid.cell_centers()
    i, j = np.nonzero(channel)
    assert len(i) > 2 * grid.shape[0] - 10
    # Along the x road (y = +-7) and the crossing road (world x = +-7: ego-frame x + 20).
    near_x_road = np.abs(np.abs(ys[j]) - 7.0) <= grid.cell
    near_y_road = (np.abs(np.abs(xs[i] + 20.0) - 7.0) <= grid.cell) & (np.abs(ys[j]) >= 7.0)
    assert (near_x_road | near_y_road).all() and near_y_road.any()
