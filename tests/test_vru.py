"""Pedestrians, cyclists, crosswalks and traffic lights (issue 14, item 1; issue 12, item 4).

One short simulation on a small signalised junction map (module fixture) serves the behaviour
tests; the density acceptance uses the populated first frame of full scenario maps.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from scenegym.bev import BEV_MAP_LAYERS, map_raster
from scenegym.dataset.schema import SCHEMA_VERSION, _maps_table, decode_map
from scenegym.geometry import Grid, box_corners
from scenegym.scenario import load_scenario, scenario_from_dict
from scenegym.scene import ACTOR_CLASSES, MAP_LAYERS, Scene
from scenegym.traffic.conflicts import overlapping_pairs
from scenegym.traffic.cyclists import CYCLIST_SPEED
from scenegym.traffic.pedestrians import WALK_SPEED
from scenegym.traffic.signals import ALL_RED_TIME, GREEN, RED, YELLOW, YELLOW_TIME, SignalPlan
from scenegym.traffic.simulation import TrafficSimulation, offroad_frames
from scenegym.traffic.stops import COMFORT_STOP
from scenegym.world import build_scene_map

PED = ACTOR_CLASSES.index("pedestrian")
CYC = ACTOR_CLASSES.index("cyclist")
N_FRAMES = 120

SMALL = {
    "name": "vru_small",
    "map": {
        "blocks": ["straight", "intersection", "straight"],
        "lanes_per_direction": [1, 1],
        "straight_length": [45.0, 50.0],
        "parking_prob": 0.0,
        "structure_density": 0.3,
    },
    "traffic": {
        "density": 0.8,
        "spawn_rate": 4.0,
        "pullouts": 0,
        "parkins": 0,
        "pedestrians": 8.0,
        "pedestrian_standing": 0.1,
        "midblock_crossing": 0.3,
        "cyclists": 1.5,
        "cyclist_spawn_rate": 6.0,
        "signals": 1.0,
        "signal_cycle": [20.0, 22.0],
    },
}


def _run(seed: int, n_frames: int):
    sc = scenario_from_dict(SMALL)
    road_map = build_scene_map(sc, seed, duration_s=n_frames / 10)
    sim = TrafficSimulation(road_map, sc.traffic, seed=seed, n_frames=n_frames)
    sim.populate()
    sim.frame = 0
    sim._log()
    sim._check()
    starts = []  # (pedestrian, crossing key, walk signal left [s]) when a crossing starts
    was = {}
    for _ in range(n_frames - 1):
        sim.tick()
        for aid, p in sim.users.crowd.peds.items():
            if p.mode == "cross" and was.get(aid) != "cross":
                c = p.crossing
                left = sim.users.signals.walk_time(c.junction, c.arm) if c.junction >= 0 else None
                starts.append((aid, c.key, left))
            was[aid] = p.mode
    sim.users.finish()
    return sim, sim.to_log(), starts


@pytest.fixture(scope="module")
def small():
    return _run(3, N_FRAMES)


def test_crosswalks_are_a_map_layer_on_the_road_between_the_sidewalks(small):
    sim, _, _ = small
    m = sim.map
    assert "crosswalks" in MAP_LAYERS and "crosswalks" in BEV_MAP_LAYERS
    paint = m.layers.layers["crosswalks"]
    assert m.crosswalks and paint.area > 10.0 and paint.is_valid
    assert paint.difference(m.layers.drivable.buffer(1e-6)).area < 1e-6
    for cw in m.crosswalks:
        d = shapely.distance(m.layers.layers["sidewalks"], shapely.points(cw.ends))
        assert (d < 0.5).all()
        box = shapely.Polygon(box_corners(cw.box))
        for spot in m.parking_spots:
            slot = shapely.Polygon(
                box_corners(np.array([spot.x, spot.y, spot.length, spot.width, spot.heading]))
            )
            assert not slot.intersects(box)
    # The BEV channel shows them.
    cw = m.crosswalks[0]
    ras = map_raster(m.layers, np.array([cw.box[0], cw.box[1], 0.0]), Grid(-20, 20, -20, 20, 0.5))
    assert ras[BEV_MAP_LAYERS.index("crosswalks")].sum() > 20


def test_crosswalks_round_trip_through_the_maps_table(small):
    sim, log, _ = small
    f, a = log.boxes.shape[:2]
    z = np.zeros((a, 2))
    scene = Scene(
        "vru",
        3,
        "cpu",
        sim.map.layers,
        log.boxes,
        log.valid,
        log.parked,
        z,
        log.classes,
        log.actor_ids,
        log.speeds,
        0,
    )
    maps = _maps_table(scene, 0)
    back = decode_map(maps)
    assert SCHEMA_VERSION >= 3  # crosswalks are stored since version 3
    assert back.layers["crosswalks"].equals(sim.map.layers.layers["crosswalks"])


def test_signal_plan_phases_and_walk():
    plan = SignalPlan(0, np.array([0, 1, 0, 1]), (20.0, 15.0), 0.0)
    assert plan.cycle == pytest.approx(35.0 + 2 * (YELLOW_TIME + ALL_RED_TIME))
    t = np.arange(0.0, plan.cycle, 0.1)
    st = np.stack([plan.states(x) for x in t])
    assert set(np.unique(st)) == {GREEN, YELLOW, RED}
    assert not ((st[:, 0] != RED) & (st[:, 1] != RED)).any()  # never both groups moving
    assert (st[:, 0] == GREEN).mean() == pytest.approx(20.0 / plan.cycle, abs=0.01)
    for x, s in zip(t, st):  # pedestrians crossing arm 0 walk with group 1's green
        assert (plan.walk_time(x, 0) > 0) == (s[1] == GREEN)
        assert plan.walk_time(x, 1) == 0 or s[0] == GREEN


def test_pedestrians_walk_on_sidewalks_at_their_own_speed(small):
    sim, log, _ = small
    ped = np.flatnonzero(log.classes == PED)
    assert len(ped) >= 5
    dr = sim.map.layers.drivable
    b = log.boxes[:, ped]
    v = log.valid[:, ped]
    on = shapely.intersects_xy(dr, b[..., 0][v], b[..., 1][v])
    assert on.mean() < 0.3
    # On the sidewalks (crossing driveways) or crossing the road.
    walk = shapely.union(sim.map.layers.layers["sidewalks"], sim.map.layers.layers["parking"])
    off_walk = ~shapely.intersects_xy(walk.buffer(0.5), b[..., 0][v], b[..., 1][v])
    assert (off_walk <= on).all(), "pedestrians are on the sidewalks or crossing the road"
    sp = log.speeds[:, ped][v]
    moving = sp > 0.05
    assert sp.max() <= WALK_SPEED[1] + 1e-6 and np.median(sp[moving]) >= WALK_SPEED[0] - 0.1
    assert not offroad_frames(log, dr).any()


def test_pedestrians_cross_on_green_and_vehicles_yield(small):
    sim, log, starts = small
    assert starts, "someone crosses in 12 s"
    signalised = [s for s in starts if s[2] is not None]
    for _, _, left in signalised:
        assert left > 0, "pedestrians start crossing only while they have the walk signal"
    # No two actors overlap in any frame (vehicles, cyclists, pedestrians, parked cars).
    for f in range(log.boxes.shape[0]):
        assert len(overlapping_pairs(log.boxes[f], log.valid[f])) == 0
    assert log.repairs == 0


def test_vehicles_stop_before_an_occupied_crosswalk_and_at_red():
    sim, _, _ = _run(3, 2)
    users = sim.users
    m = sim.map
    cw = m.crosswalks[0]
    site = m.junctions[cw.junction]
    lanes = site.approach[cw.arm]
    entries = users.zones.entries(cw.box)
    idx = next(i for i in lanes if i in entries)
    crowd = users.crowd
    ped = next(iter(crowd.peds.values()))
    ped.crossing = crowd.net.crosswalk(cw.index, 0) if cw.index in crowd.net.crosswalks else None
    assert ped.crossing is not None
    ped.mode = "cross"
    lane = m.lanes[idx].lane
    v = next(iter(sim.vehicles.values()))
    for speed, gap in ((10.0, 40.0), (4.0, 8.0)):
        s = entries[idx] - gap - v.LENGTH / 2
        v.position = lane.position(s, 0.0)
        v.heading = lane.heading_at(s)
        v.speed = speed
        v.target_lane_index = v.lane_index = idx
        v.next_lane = m.lanes[idx].successors[0]
        v.yield_acc = None
        users.after_resolve([v])
        assert v.yield_acc is not None and -COMFORT_STOP - 0.5 <= v.yield_acc < 0
    # A red light stops a vehicle that can stop comfortably, not one that cannot.
    ped.mode = "walk"
    ped.crossing = None
    j, k = cw.junction, cw.arm
    plan = users.signals.plans[j]
    t_red = next(t for t in np.arange(0, plan.cycle, 0.5) if plan.states(t)[k] == RED)
    users.before_resolve(float(t_red))
    for speed, gap, stops in ((10.0, 45.0, True), (13.0, 6.0, False)):
        s = users.stop_lines[(j, k)][idx] - gap - v.LENGTH / 2
        v.position = lane.position(s, 0.0)
        v.speed = speed
        v.yield_acc = None
        v.actor_id += 1000  # a fresh decision
        users.after_resolve([v])
        assert (v.yield_acc is not None) == stops


def test_cyclists_ride_at_the_right_edge_at_cycling_speeds(small):
    sim, log, _ = small
    cyc = np.flatnonzero(log.classes == CYC)
    assert len(cyc) >= 2
    sp = log.speeds[:, cyc][log.valid[:, cyc]]
    assert sp.max() <= CYCLIST_SPEED[1] + 0.3
    lats = []
    for v in sim.road.vehicles:
        if v.actor_class != "cyclist":
            continue
        assert CYCLIST_SPEED[0] <= v.target_speed <= CYCLIST_SPEED[1]
        info = sim.map.lanes[v.lane_index]
        if not info.junction:
            lats.append(info.lane.local_coordinates(v.position)[1])
    assert lats and np.median(lats) < -0.4, "cyclists keep to the right of the lane"
    assert max(lats) < 0.3


@pytest.mark.parametrize("name", ["urban", "city"])
def test_density_acceptance_urban_scenes(name):
    sc = load_scenario(name)
    counts = []
    for seed in range(2 if name == "urban" else 1):
        road_map = build_scene_map(sc, seed)
        sim = TrafficSimulation(road_map, sc.traffic, seed=seed * 1000, n_frames=200)
        sim.populate()
        cls = [a.cls for a in sim.actors.values()]
        counts.append((cls.count("pedestrian"), cls.count("cyclist")))
    peds, cycs = np.mean(counts, axis=0)
    assert peds >= 5 and cycs >= 2, counts


def test_highway_has_no_vulnerable_road_users():
    sc = load_scenario("highway")
    assert sc.traffic.pedestrians == 0 and sc.traffic.cyclists == 0
    sim = TrafficSimulation(build_scene_map(sc, 0), sc.traffic, seed=0, n_frames=200)
    sim.populate()
    assert {a.cls for a in sim.actors.values()} <= {"car", "suv", "truck", "bus"}


def test_scenario_validates_the_new_traffic_fields():
    for field, value in (
        ("pedestrians", -1.0),
        ("cyclists", 9.0),
        ("signals", 1.5),
        ("midblock_crossing", "often"),
        ("signal_cycle", [90.0, 30.0]),
    ):
        with pytest.raises(ValueError, match=f"traffic.{field}"):
            scenario_from_dict({"name": "x", "traffic": {field: value}})
    with pytest.raises(ValueError, match="allowed keys"):
        scenario_from_dict({"name": "x", "traffic": {"class_mix": {"pedestrian": 1.0}}})


def test_deterministic(small):
    _, a, _ = _run(3, 25)
    b = small[1]
    ped = a.classes == PED
    assert ped.any() and np.array_equal(a.classes, b.classes[: len(a.classes)])
    # The same seed gives the same pedestrians and lights (the vehicles' schedule depends on
    # the scene length, so compare the pedestrians of the first frames).
    assert np.array_equal(a.boxes[:, ped], b.boxes[:25, : len(a.classes)][:, ped], equal_nan=True)
    assert np.array_equal(a.lights, b.lights[:25]) and a.lights.shape == (25, 4)


def test_lights_rank_junction_lanes_through_the_resolver_hook(small):
    from scenegym.traffic.signals import PRIORITY_BOOST

    sim, _, _ = small
    sig = sim.users.signals
    assert sim.conflicts.priority == sig.priority and sig.plans

    def map_untouched() -> None:
        for site in sim.map.junctions:
            for idx, prio in site.base_priority.items():
                assert sim.map.lanes[idx].priority == prio

    map_untouched()  # after a whole run, the shared map keeps its ranks
    for t in (0.0, 11.0):
        sig.update(t)
        map_untouched()
        for j, plan in sig.plans.items():
            site = sim.map.junctions[j]
            states = plan.states(t)
            for k, lanes in enumerate(site.connectors):
                boost = PRIORITY_BOOST if states[k] != RED else -PRIORITY_BOOST
                for idx in lanes:
                    base = site.base_priority[idx]
                    assert sig.priority(idx, base) == base + boost
    assert sig.priority(("nowhere", "x", 0), 2) == 2
