"""Traffic: box overlap tests, the pruned highway-env neighbour search, sizes, determinism."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle

from scenegym.geometry import box_corners
from scenegym.maps import build_map
from scenegym.scenario import load_scenario
from scenegym.scene import ACTOR_CLASSES
from scenegym.traffic import (
    ACTOR_SPECS,
    TrafficSimulation,
    boxes_overlap,
    boxes_overlap_reference,
    overlapping_pairs,
    sample_size,
)
from scenegym.traffic.conflicts import (
    boxes_overlap_numpy,
    corners_overlap,
    corners_overlap_numpy,
)
from scenegym.traffic.lane_table import LaneTable
from scenegym.traffic.pullouts import PullOutPlan
from scenegym.traffic.simulation import placement_margins
from scenegym.traffic.vehicles import PullOutVehicle, SceneVehicle, lane_hits
from scenegym.world import build_scene_map


def _random_boxes(rng, n):
    return np.column_stack(
        [
            rng.uniform(-4, 4, (n, 2)),
            rng.uniform(1, 6, n),
            rng.uniform(0.5, 3, n),
            rng.uniform(-math.pi, math.pi, n),
        ]
    )


def test_boxes_overlap_matches_shapely():
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 400), _random_boxes(rng, 400)
    fast = boxes_overlap(a, b)
    ref = boxes_overlap_reference(a, b)
    np.testing.assert_array_equal(fast, ref)
    assert 0.1 < fast.mean() < 0.9
    # Touching boxes do not overlap; a hair of overlap does.
    box = np.array([[0.0, 0.0, 4.0, 2.0, 0.0]])
    assert not boxes_overlap(box, box + [4.0, 0, 0, 0, 0])[0]
    assert boxes_overlap(box, box + [3.99, 0, 0, 0, 0])[0]


def test_corners_overlap_matches_boxes_overlap():
    rng = np.random.default_rng(1)
    a, b = _random_boxes(rng, 300), _random_boxes(rng, 300)
    got = corners_overlap(box_corners(a), box_corners(b), a[:, 4], b[:, 4])
    np.testing.assert_array_equal(got, boxes_overlap(a, b))


def test_overlap_kernels_equal_the_numpy_versions():
    """The numba separating-axis tests give the numpy versions' results bit for bit: random
    pairs, boxes a hair apart or touching (the tolerance's edge), NaN boxes and broadcasting."""
    rng = np.random.default_rng(3)
    a, b = _random_boxes(rng, 500), _random_boxes(rng, 500)
    near = a.copy()
    near[:250, 0] += near[:250, 2] * np.cos(near[:250, 4]) + rng.choice([-1e-9, 0.0, 1e-9], 250)
    near[:250, 1] += near[:250, 2] * np.sin(near[:250, 4])
    b = np.concatenate([b, near])
    a = np.concatenate([a, a])
    a[7] = np.nan
    b[11, 2] = np.nan
    np.testing.assert_array_equal(boxes_overlap(a, b), boxes_overlap_numpy(a, b))
    assert 0.1 < boxes_overlap(a, b).mean() < 0.9
    # Broadcast: [K, 1] against [1, M].
    grid_a, grid_b = a[:40, None], b[None, :30]
    np.testing.assert_array_equal(
        boxes_overlap(grid_a, grid_b), boxes_overlap_numpy(grid_a, grid_b)
    )
    ca, cb = box_corners(a[:60]), box_corners(b[:60])
    args = (ca[:, None], cb[None, :], a[:60, None, 4], b[None, :60, 4])
    got = corners_overlap(*args)
    assert got.shape == (60, 60)
    np.testing.assert_array_equal(got, corners_overlap_numpy(*args))
    assert corners_overlap(ca[:0], cb[:0], a[:0, 4], b[:0, 4]).shape == (0,)


def test_overlapping_pairs_matches_all_pairs():
    rng = np.random.default_rng(2)
    boxes = _random_boxes(rng, 30) * [3, 3, 1, 1, 1]
    valid = rng.random(30) < 0.8
    boxes[~valid] = np.nan
    got = {tuple(p) for p in overlapping_pairs(boxes, valid).tolist()}
    want = {
        (i, j)
        for i in range(30)
        for j in range(i + 1, 30)
        if valid[i] and valid[j] and boxes_overlap_reference(boxes[i : i + 1], boxes[j : j + 1])[0]
    }
    assert got == want


@pytest.mark.parametrize("name", ACTOR_CLASSES)
def test_actor_sizes_are_realistic(name):
    rng = np.random.default_rng(3)
    spec = ACTOR_SPECS[name]
    for _ in range(50):
        length, width, height = sample_size(name, rng)
        assert spec.length[0] <= length <= spec.length[1]
        assert spec.width[0] <= width <= spec.width[1]
        assert spec.height[0] <= height <= spec.height[1]
        if name != "pedestrian":  # a pedestrian's box is about as long as it is wide
            assert length > width


@pytest.fixture(scope="module")
def urban_sim():
    sc = load_scenario("urban")
    m = build_scene_map(sc, 1, 4.0)
    sim = TrafficSimulation(m, sc.traffic, seed=1, n_frames=40)
    sim.populate()
    sim.frame = 0
    sim._log()
    for _ in range(25):
        sim.tick()
    return sim


def test_pruned_neighbour_search_matches_highway_env(urban_sim):
    road = urban_sim.road
    road.refresh()
    assert road.neighbour_vehicles_connected_lanes and road.continuous_lanes
    checked = 0
    try:
        road.continuous_lanes = False  # highway-env's lane search
        road._offsets.clear()
        for v in road.vehicles:
            for idx in [v.lane_index, *road.network.side_lanes(v.lane_index)]:
                assert road.neighbour_vehicles(v, idx) == Road.neighbour_vehicles(road, v, idx)
                checked += 1
    finally:
        road.continuous_lanes = True
        road._offsets.clear()
        road.refresh()
    assert checked > 20
    # The continuous search: every searched lane starts at the end of the lane (or ends at its
    # start); no phantom leaders from the connectors of the other approach lanes.
    for v in road.vehicles:
        lane, searched = road._lanes_offsets(v.lane_index)
        for ln, off in searched[1:]:
            a = ln.position(0.0, 0.0) if off > 0 else ln.position(ln.length, 0.0)
            b = lane.position(lane.length, 0.0) if off > 0 else lane.position(0.0, 0.0)
            assert np.linalg.norm(a - b) < road.CONTINUITY_TOL


def test_lane_hits_match_on_lane(urban_sim):
    road = urban_sim.road
    pos = np.array([v.position for v in road.vehicles])
    for info in list(urban_sim.map.lanes.values())[::3]:
        lane = info.lane
        idx, lon = lane_hits(lane, pos)
        ref = [i for i, p in enumerate(pos) if lane.on_lane(p, margin=1)]
        assert idx.tolist() == ref
        for i, s in zip(idx, lon):
            assert s == pytest.approx(lane.local_coordinates(pos[i])[0], abs=1e-9)


def test_lane_table_matches_lane_hits():
    """Every lane of a city map (straight, sine, circular) against points on and around lanes,
    at once, as lane_hits finds them one lane at a time."""
    road_map = build_map(load_scenario("city").map, 0)
    lanes = [ln for d in road_map.network.graph.values() for ls in d.values() for ln in ls]
    rng = np.random.default_rng(0)
    picks = rng.integers(len(lanes), size=300)
    pos = np.array(
        [
            lanes[k].position(float(rng.uniform(-6, lanes[k].length + 6)), float(rng.normal(0, 3)))
            for k in picks
        ]
    )
    table = LaneTable(road_map.network)
    assert len(table) == len(lanes)
    with pytest.raises(RuntimeError, match="before update"):
        table.hits(lanes[0])
    table.update(pos)
    found = 0
    for lane in lanes:
        hit = table.hits(lane)
        assert hit is not None
        idx, lon = lane_hits(lane, pos)
        assert hit[0].tolist() == idx.tolist()
        np.testing.assert_allclose(hit[1], lon, atol=1e-9)
        found += len(idx)
    assert found > 300  # most points lie on a lane (some on several)
    assert table.hits(object()) is None  # type: ignore[arg-type]


def test_local_lane_tracking_agrees_with_global_search(urban_sim):
    """Off junctions, the candidate-lane lookup finds highway-env's globally closest lane."""
    net = urban_sim.map.network
    n = 0
    for v in urban_sim.road.vehicles:
        if isinstance(v, PullOutVehicle) or urban_sim.map.lanes[v.lane_index].junction:
            continue
        glob = net.get_closest_lane_index(v.position, v.heading)
        if urban_sim.map.lanes[glob].junction:
            continue
        assert v.lane_index == glob or net.get_lane(v.lane_index).distance_with_heading(
            v.position, v.heading
        ) == pytest.approx(net.get_lane(glob).distance_with_heading(v.position, v.heading))
        n += 1
    assert n > 10


def test_vehicles_are_highway_env_idm_with_consistent_sizes(urban_sim):
    vs = [v for v in urban_sim.road.vehicles if not isinstance(v, PullOutVehicle)]
    assert vs and all(isinstance(v, (SceneVehicle, IDMVehicle)) for v in vs)
    for v in vs:
        actor = urban_sim.actors[v.actor_id]
        assert v.LENGTH == actor.length and v.WIDTH == actor.width
        assert v.diagonal == pytest.approx(math.hypot(v.LENGTH, v.WIDTH))
    assert len({v.LENGTH for v in vs}) == len(vs)  # per instance, not per class
    ego = [v for v in vs if v.is_ego]
    assert len(ego) == 1 and ego[0].actor_id == 0


def test_simulation_is_deterministic():
    sc = load_scenario("intersection")
    m = build_scene_map(sc, 2, 3.0)
    # repair: a collision (which the world redraws) is repaired the same way every time too
    runs = [TrafficSimulation(m, sc.traffic, seed=7, n_frames=30, repair=True) for _ in range(2)]
    logs = [sim.run() for sim in runs]
    np.testing.assert_array_equal(logs[0].boxes, logs[1].boxes)
    np.testing.assert_array_equal(logs[0].actor_ids, logs[1].actor_ids)
    assert runs[0].repairs == runs[1].repairs
    other = TrafficSimulation(m, sc.traffic, seed=8, n_frames=30, repair=True).run()
    assert other.boxes.shape != logs[0].boxes.shape or not np.array_equal(
        np.nan_to_num(other.boxes), np.nan_to_num(logs[0].boxes)
    )


def test_spawn_and_exit():
    """Vehicles enter at map entries and leave at exits; ids are never reused."""
    sc = load_scenario("roundabout")
    m = build_scene_map(sc, 0, 12.0)
    sim = TrafficSimulation(m, sc.traffic, seed=0, n_frames=100)
    log = sim.run()
    first = np.argmax(log.valid, axis=0)
    last = log.valid.shape[0] - 1 - np.argmax(log.valid[::-1], axis=0)
    spawned = (first > 0) & ~log.parked
    left = (last < log.valid.shape[0] - 1) & log.valid.any(0)
    assert spawned.any() and left.any()
    # A track is contiguous: an actor never comes back.
    for a in range(log.valid.shape[1]):
        idx = np.flatnonzero(log.valid[:, a])
        assert len(idx) == 0 or (np.diff(idx) == 1).all()
    assert len(set(log.actor_ids.tolist())) == len(log.actor_ids)


def test_ramp_vehicles_merge_into_the_main_road():
    sc = load_scenario("highway")
    m = build_scene_map(sc, 0, 20.0)
    acc = {i for i, info in m.lanes.items() if info.ending and info.priority == 0}
    assert acc, "the highway has an acceleration lane"
    # Traffic seed 2: a ramp vehicle merges after about 9 s (with seed 0 the one ramp vehicle
    # comes at 15 s and rightly waits on the acceleration lane for a gap in the through traffic).
    sim = TrafficSimulation(m, sc.traffic, seed=2, n_frames=120)
    sim.populate()
    sim.frame = 0
    sim._log()
    on_acc: set[int] = set()
    merged: set[int] = set()
    for _ in range(119):
        sim.tick()
        for aid, v in sim.vehicles.items():
            if v.lane_index in acc:
                on_acc.add(aid)
            elif aid in on_acc and not m.lanes[v.lane_index].ending:
                merged.add(aid)
    assert merged, "vehicles from the on-ramp change into the through lanes"


def test_pullout_plan_validates_its_fields():
    ok = {
        "actor": 3,
        "lane": ("a", "b", 0),
        "p0": np.zeros(2),
        "h0": 0.0,
        "p3": np.ones(2),
        "h3": 0.5,
        "t_start": 1.0,
    }
    PullOutPlan(**ok).validate()
    bad = [
        ("actor", -1),
        ("lane", ("a", "b")),
        ("p0", np.zeros(3)),
        ("p3", np.array([0.0, np.nan])),
        ("h3", math.nan),
        ("t_start", -1.0),
    ]
    for field, value in bad:
        with pytest.raises(ValueError, match=f"PullOutPlan.{field}"):
            PullOutPlan(**{**ok, field: value})


def test_traffic_modules_import_no_circle():
    """vehicles and routing never import the simulation; no module imports one importing it."""
    root = Path(__file__).resolve().parents[1] / "scenegym" / "traffic"
    deps = {}
    for path in root.glob("*.py"):
        if path.stem == "__init__":
            continue
        mods = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                "scenegym.traffic."
            ):
                mods.add(node.module.rsplit(".", 1)[1])
        deps[path.stem] = mods
    assert "simulation" not in deps["vehicles"] | deps["routing"]

    def reach(mod, seen):
        for d in deps.get(mod, ()):
            if d not in seen:
                seen.add(d)
                reach(d, seen)
        return seen

    for mod in deps:
        assert mod not in reach(mod, set()), mod


def test_warmup_settles_the_traffic_before_the_first_frame():
    """``traffic.warmup_s`` seconds run before frame 0: the log has ``n_frames`` frames, no
    actor that left during the warm-up, the ego at its start (column 0, valid from frame 0)
    with nothing in its placement margins; ``warmup_s = 0`` logs from the placement on."""
    import dataclasses

    sc = load_scenario("intersection")
    m = build_scene_map(sc, 1, 4.0)
    cold_cfg = dataclasses.replace(sc.traffic, warmup_s=0.0)
    cold_sim = TrafficSimulation(m, cold_cfg, seed=3, n_frames=20, repair=True)
    cold = cold_sim.run()
    warm_sim = TrafficSimulation(m, sc.traffic, seed=3, n_frames=20, repair=True)
    warm = warm_sim.run()
    assert sc.traffic.warmup_s > 0
    for log in (cold, warm):
        assert log.boxes.shape[0] == 20 and log.valid[:, 0].all() and log.actor_ids[0] == 0
        assert log.valid.any(0).all()  # every column has a logged frame
    # The ego starts where it would without a warm-up; the others have moved on.
    np.testing.assert_allclose(warm.boxes[0, 0, :2], cold.boxes[0, 0, :2], atol=0.6)
    from scenegym.scene import VEHICLE_CLASSES

    def vehicles(log):
        v = np.isin(log.classes, [ACTOR_CLASSES.index(c) for c in VEHICLE_CLASSES])
        # Not the parked ones, nor those standing in a slot or lot bay before leaving it.
        out = v & ~log.parked & log.valid[0] & ~log.maneuver[0]
        out[0] = False
        return out

    moving, cold_moving = vehicles(warm), vehicles(cold)
    assert moving.any() and cold_moving.any()
    # At placement every vehicle starts at 0.5-0.8 of the limit; after the warm-up the
    # queues at the junction have formed (some vehicles stand).
    assert (warm.speeds[0, moving] < 0.5).any()
    assert not (cold.speeds[0, cold_moving] < 0.5).any()
    long, lat = placement_margins(float(warm.speeds[0, 0]))
    ego = warm.boxes[0, 0].copy()
    ego[2] += 2 * long
    ego[3] += 2 * lat
    others = warm.boxes[0, 1:][warm.valid[0, 1:]]
    assert not boxes_overlap(np.repeat(ego[None], len(others), 0), others).any()
    # Actors that left in the warm-up are not columns; ids stay unique and sorted.
    assert (np.diff(warm.actor_ids) > 0).all()
    assert set(warm.actor_ids.tolist()) < set(warm_sim.actors)


def test_warmup_is_validated():
    import dataclasses

    sc = load_scenario("urban")
    for bad in (-1.0, 31.0, "3"):
        with pytest.raises(ValueError, match="traffic.warmup_s"):
            dataclasses.replace(sc.traffic, warmup_s=bad)


def test_warmup_overlaps_are_repaired_silently():
    """An overlap in the warm-up (frame < 0, never logged) removes a vehicle without a
    redraw or a counted repair; the same overlap in a logged frame is a ``CollisionError``."""
    from scenegym.traffic.simulation import CollisionError

    sc = load_scenario("urban")
    m = build_scene_map(sc, 0, 4.0)
    for frame in (-5, 0):
        sim = TrafficSimulation(m, sc.traffic, seed=1, n_frames=10)
        sim.populate()
        a, b = [v for v in sim.road.vehicles if not v.is_ego][:2]
        b.position = a.position.copy()
        b.heading = a.heading
        sim.frame = frame
        sim._log()
        if frame < 0:
            n = len(sim.road.vehicles)
            sim._check()
            assert len(sim.road.vehicles) == n - 1 and sim.repairs == 0
        else:
            with pytest.raises(CollisionError, match="overlap at frame 0"):
                sim._check()


def test_park_in_brakes_smoothly_to_its_slot():
    """A vehicle entering its park-in path faster than the braking profile stops at the slot's
    centre at a steady deceleration (the constant one that stops it there), not by a stop from
    speed within one step at the end of the path."""
    from scenegym.traffic.vehicles import ParkInVehicle

    sc = load_scenario("urban")
    m = build_scene_map(sc, 0, 4.0)
    lane = next(iter(m.lanes))
    sim = TrafficSimulation(m, sc.traffic, seed=0, n_frames=10)
    p0 = np.array(m.network.get_lane(lane).position(5.0, 0.0))
    h0 = float(m.network.get_lane(lane).heading_at(5.0))
    p3 = (
        p0
        + 7.0 * np.array([math.cos(h0), math.sin(h0)])
        + 2.5 * np.array([-math.sin(h0), math.cos(h0)])
    )
    v = ParkInVehicle(sim.road, p0.copy(), h0, 5.0, target_lane_index=lane)
    v.setup_path(p0, h0, p3, h0, 5.0)
    speeds = [v.speed]
    for _ in range(100):
        v.act()
        v.step(0.1)
        speeds.append(v.speed)
        if v.done:
            break
    assert v.done and v.path_len - v.path_pos < 0.3
    dec = -np.diff(speeds) / 0.1
    # 5 m/s over a ~7.5 m path needs about 5^2 / (2 * 7.5) = 1.7 m/s^2; allow the profile's lag
    assert dec.max() < 3.0, dec.max()


def test_driveway_spots_join_their_curb_lane_and_only_nose_out_cars_pull_out():
    """Driveways carry the curb lane of their side of the road (park-ins leave it, pull-outs
    join it); a car in a driveway pulls out forwards only when it stands nose to the road."""
    from scenegym.traffic.actors import Actor
    from scenegym.traffic.pullouts import can_pull_out

    m = build_scene_map(load_scenario("urban"), 0, 4.0)
    driveways = [sp for sp in m.parking_spots if sp.kind == "driveway"]
    assert driveways and all(sp.lane is not None for sp in driveways)
    for sp in driveways:
        lane = m.network.get_lane(sp.lane)
        s, lat = lane.local_coordinates(np.array([sp.x, sp.y]))
        assert s == pytest.approx(sp.s)
        # Behind the curb, heading away from the lane.
        assert abs(lat) > lane.width / 2 + 2.0
        away = np.array([sp.x, sp.y]) - np.array(lane.position(s, 0.0))
        assert away @ np.array([math.cos(sp.heading), math.sin(sp.heading)]) > 0.99 * abs(lat)
    sp = driveways[0]
    actor = Actor(1, "car", 4.5, 1.9, 1.5, True, "parked")
    actor.spot = sp
    actor.parked_box = np.array([sp.x, sp.y, 4.5, 1.9, sp.heading])
    assert not can_pull_out(actor)  # nose in: it would have to back out
    actor.parked_box = np.array([sp.x, sp.y, 4.5, 1.9, sp.heading + math.pi])
    assert can_pull_out(actor)


def test_manoeuvres_stop_for_pedestrians_on_their_path():
    """A pull-out whose path (across the sidewalk) has a pedestrian on it is told to stop short
    of them; with the pedestrian off the path it is not held."""
    from scenegym.traffic.pedestrians import Pedestrian

    sc = load_scenario("urban")
    m = build_scene_map(sc, 0, 4.0)
    sim = TrafficSimulation(m, sc.traffic, seed=0, n_frames=10)
    crowd = sim.users.crowd
    assert crowd is not None
    lane = next(idx for idx, info in m.lanes.items() if not info.junction and info.length > 40)
    ln = m.network.get_lane(lane)
    h0 = float(ln.heading_at(20.0))
    p3 = np.array(ln.position(20.0, 0.0))
    p0 = p3 - 12.0 * np.array([math.cos(h0), math.sin(h0)])
    v = PullOutVehicle(sim.road, p0.copy(), h0, 3.0, target_lane_index=lane)
    v.setup_path(p0, h0, p3, h0, 4.0)
    rng = np.random.default_rng(0)

    def held(ped_at: np.ndarray) -> float | None:
        crowd.peds = {900: Pedestrian(900, 0.5, 0.6, 1.3, rng, ped_at, 0.0, mode="stand")}
        v.yield_acc = None
        sim.users.after_resolve([v])
        return v.yield_acc

    on_path, _ = v.pose_at(np.array([6.0]))
    acc = held(on_path[0])
    assert acc is not None and acc < -0.5
    # Stopping at that deceleration ends short of the pedestrian (about 6 m ahead, less the
    # half length and the margins).
    assert 3.0**2 / (2 * -acc) < 6.0 - v.LENGTH / 2
    side = np.array([-math.sin(h0), math.cos(h0)])
    assert held(on_path[0] + 6.0 * side) is None


def test_conflict_prediction_follows_the_planned_movement():
    """The lane after next is the one the router will take: the planned movement's at a
    junction (not the first successor), the straight one without a plan, the far exit's for
    the ego."""
    from types import SimpleNamespace

    from scenegym.traffic.conflicts import ConflictResolver

    road_map = build_map(load_scenario("intersection").map, 0)
    resolver = ConflictResolver(road_map, 0.1)
    lanes = road_map.lanes
    # A road lane whose successor is an approach lane with several movements after it.
    cases = [
        (idx, info.successors[0])
        for idx, info in lanes.items()
        if not info.junction
        and len(info.successors) == 1
        and len({lanes[k].movement for k in lanes[info.successors[0]].successors}) >= 2
    ]
    assert cases
    checked = 0
    for idx, nxt in cases:
        succ = lanes[nxt].successors
        moves = [lanes[k].movement for k in succ]
        for movement in set(moves):
            v = SimpleNamespace(target_lane_index=idx, next_lane=nxt, movement=movement)
            v.is_ego = False
            chain = resolver._lanes_ahead(v)  # type: ignore[arg-type]
            assert chain[:2] == [idx, nxt]
            assert lanes[chain[2]].movement == movement
            checked += movement != moves[0]  # where the first successor would be wrong
        v = SimpleNamespace(target_lane_index=idx, next_lane=nxt, movement=None, is_ego=False)
        if "straight" in moves:
            assert lanes[resolver._lanes_ahead(v)[2]].movement == "straight"  # type: ignore[arg-type]
        v.is_ego = True
        ahead = [k for k in succ if lanes[k].movement != "uturn"]  # the SDV never turns back
        best = max(ahead, key=lambda k: road_map.exit_distance[k])
        ego_next = resolver._lanes_ahead(v)[2]  # type: ignore[arg-type]
        assert road_map.exit_distance[ego_next] == road_map.exit_distance[best]
        assert lanes[ego_next].movement != "uturn"
    assert checked > 0
    # No next lane: the target lane alone.
    v = SimpleNamespace(target_lane_index=cases[0][0], next_lane=None, movement=None, is_ego=False)
    assert resolver._lanes_ahead(v) == [cases[0][0]]  # type: ignore[arg-type]


def _predict_lanes_reference(resolver, v, d):
    """``ConflictResolver._predict_lanes`` with ``sample_lane`` and ``lane_headings`` on every
    lane (the plain version of its inlined straight and circular formulas)."""
    from scenegym.maps.lanes import lane_headings, sample_lane

    net = resolver.map.network
    lane = net.get_lane(v.target_lane_index)
    s0, lat0 = lane.local_coordinates(v.position)
    planned = v.predicted_lateral(d)
    lat = np.full(len(d), float(lat0)) if planned is None else planned
    s_rel = max(float(s0), 0.0) + d
    pos, hdg = np.empty((len(d), 2)), np.empty(len(d))
    chain = resolver._lanes_ahead(v)
    start = 0
    for k, li in enumerate(chain):
        ln = net.get_lane(li)
        end = len(d) if k == len(chain) - 1 else int(np.searchsorted(s_rel, ln.length, "right"))
        if end > start:
            pos[start:end] = sample_lane(ln, s_rel[start:end], lat[start:end])
            hdg[start:end] = lane_headings(ln, s_rel[start:end])
        start = end
        if start >= len(d):
            break
        s_rel = s_rel - ln.length
    pos[0], hdg[0] = v.position, v.heading
    return pos, hdg


@pytest.mark.parametrize("name", ["roundabout", "city"])
def test_conflict_path_prediction_matches_the_plain_lane_sampling(name):
    """The resolver's predicted paths (straight and circular lanes inlined) are the plain
    sampling's bit for bit, for every vehicle of a simulated scene (lane changes, ring lanes,
    junction arcs)."""
    from scenegym.traffic.conflicts import HORIZON

    sc = load_scenario(name)
    sim = TrafficSimulation(build_scene_map(sc, 1, 6.0), sc.traffic, seed=1, dt=0.1, n_frames=60)
    sim.populate()
    checked = curved = 0
    for _ in range(40):
        sim.tick()
        for v in sim.road.vehicles:
            if isinstance(v, PullOutVehicle):
                continue
            d = max(v.speed, 3.0) * HORIZON
            pos, hdg = sim.conflicts._predict_lanes(v, d)
            ref_pos, ref_hdg = _predict_lanes_reference(sim.conflicts, v, d)
            np.testing.assert_array_equal(pos, ref_pos)
            np.testing.assert_array_equal(hdg, ref_hdg)
            checked += 1
            curved += any(
                type(sim.road.network.get_lane(li)).__name__ == "CircularLane"
                for li in sim.conflicts._lanes_ahead(v)
            )
    assert checked > 200 and curved > 50
