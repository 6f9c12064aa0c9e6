"""Giving way without hard brakes: roundabout exits planned at the entry, turn speeds braked
for from the lane before the approach, followers on one curved lane."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
import shapely

from scenegym.maps import build_map
from scenegym.scenario import load_scenario
from scenegym.traffic import TrafficSimulation
from scenegym.traffic.conflicts import ConflictResolver
from scenegym.traffic.routing import Router, ring_next
from scenegym.traffic.vehicles import SceneVehicle
from scenegym.world import build_scene_map


def _router(name: str, seed: int = 0, **turns: float) -> tuple[Router, object]:
    sc = load_scenario(name)
    traffic = sc.traffic
    if turns:
        traffic = dataclasses.replace(traffic, turns=turns)
    road_map = build_map(sc.map, seed)
    return Router(road_map, traffic, np.random.default_rng(0), 0.1), road_map


def _entries(road_map) -> list:
    """The entry lanes that lead onto a ring (a two-lane roundabout's inner entry is a straight
    across the outer lane, then the arc onto the inner ring)."""
    lanes = road_map.lanes
    return [
        k
        for k, info in lanes.items()
        if info.movement == "entry" and lanes[info.successors[0]].movement == "ring"
    ]


def _own_exit(road_map, entry) -> object:
    """The exit arc that leaves by the entry's own arm: the one ending nearest the entry's
    start (the arm's other carriageway)."""
    start = road_map.lanes[entry].lane.position(0.0, 0.0)
    exits = [k for k, info in road_map.lanes.items() if info.movement == "exit"]
    return min(
        exits,
        key=lambda k: np.hypot(
            *(road_map.lanes[k].lane.position(road_map.lanes[k].lane.length, 0.0) - start)
        ),
    )


@pytest.mark.parametrize("seed", [0, 1])
def test_roundabout_exits_are_planned_at_the_entry_and_never_turn_back(seed: int) -> None:
    router, road_map = _router("roundabout", seed)
    entries = _entries(road_map)
    assert entries
    for entry in entries:
        own = _own_exit(road_map, entry)
        drawn = set()
        for _ in range(60):
            v = SimpleNamespace(is_ego=False, movement=None, ring_exit=None, LENGTH=4.5)
            router.choose_next(v, entry)  # type: ignore[arg-type]
            assert v.ring_exit is not None and road_map.lanes[v.ring_exit].movement == "exit"
            drawn.add(v.ring_exit)
        assert own not in drawn
        assert len(drawn) >= 2  # every roundabout has three or four arms
    # With U-turns in the scenario's turns, the own arm's exit is drawn too.
    router, road_map = _router("roundabout", seed, straight=1.0, right=1.0, left=1.0, uturn=1.0)
    entry = _entries(road_map)[0]
    drawn = set()
    for _ in range(80):
        v = SimpleNamespace(is_ego=False, movement=None, ring_exit=None, LENGTH=4.5)
        router.choose_next(v, entry)  # type: ignore[arg-type]
        drawn.add(v.ring_exit)
    assert _own_exit(road_map, entry) in drawn


def test_ring_choice_follows_the_plan() -> None:
    router, road_map = _router("roundabout")
    lanes = road_map.lanes
    points = [
        k
        for k, info in lanes.items()
        if {lanes[s].movement for s in info.successors} == {"ring", "exit"}
    ]
    assert points
    for idx in points:
        succ = lanes[idx].successors
        exit_ = next(s for s in succ if lanes[s].movement == "exit")
        ring = next(s for s in succ if lanes[s].movement == "ring")
        v = SimpleNamespace(is_ego=False, movement=None, ring_exit=exit_, LENGTH=4.5)
        assert ring_next(road_map, v, succ) == exit_  # type: ignore[arg-type]
        assert router.choose_next(v, idx) == exit_  # type: ignore[arg-type]
        assert v.ring_exit is None  # taken
        other = next(k for k in lanes if lanes[k].movement == "exit" and k != exit_)
        v = SimpleNamespace(is_ego=False, movement=None, ring_exit=other, LENGTH=4.5)
        assert router.choose_next(v, idx) == ring  # type: ignore[arg-type]
        assert v.ring_exit == other
        # Without a plan there is none to follow.
        assert ring_next(road_map, SimpleNamespace(ring_exit=None), succ) is None  # type: ignore[arg-type]


def test_a_turn_is_braked_for_from_the_lane_before_the_approach() -> None:
    """A vehicle one lane before a junction's approach slows for the turn it will take there
    (its movement drawn then), not only once it is on the approach lane."""
    router, road_map = _router("intersection", right=1.0)
    lanes, net = road_map.lanes, road_map.network
    cases = []
    for idx, info in lanes.items():
        if info.junction or len(info.successors) != 1:
            continue
        approach = info.successors[0]
        a_info = lanes[approach]
        if a_info.junction or len(a_info.successors) < 2:
            continue
        right = [k for k in a_info.successors if lanes[k].movement == "right"]
        if right and info.length + a_info.length < 70:
            cases.append((idx, approach, right[0]))
    assert cases
    for idx, approach, right in cases:
        lane = net.get_lane(idx)
        limit = net.get_lane(right).speed_limit
        v = SimpleNamespace(
            is_ego=False, movement=None, ring_exit=None, LENGTH=4.5, WIDTH=1.8,
            target_lane_index=idx, next_lane=approach,
            position=np.asarray(lane.position(max(lane.length - 10.0, 0.0), 0.0)),
            speed=limit + 6.0,
        )  # fmt: skip
        acc = router.lane_end_acceleration(v)  # type: ignore[arg-type]
        assert v.movement == "right"
        assert math.isfinite(acc) and acc < 0
        # The deceleration that reaches the turn's speed at the turn (within the approach).
        ahead = lane.length - lane.local_coordinates(v.position)[0] - v.LENGTH / 2
        ahead += lanes[approach].length
        assert acc <= (limit**2 - v.speed**2) / (2 * ahead) + 1e-9


def test_followers_on_a_tight_turn_keep_their_gap_gently() -> None:
    """Two vehicles on one tight junction turn, the rear one closing slowly on the stopped
    front one: the rear brakes gently to hold its gap (the follower rule, the gap along the
    lane), not with an emergency stop."""
    sc = load_scenario("intersection")
    m = build_scene_map(sc, 0, 4.0)
    sim = TrafficSimulation(m, sc.traffic, seed=0, n_frames=10)
    turns = [
        k
        for k, info in m.lanes.items()
        if info.junction and info.movement == "right" and 9.0 < info.length < 14.0
    ]
    assert turns
    checked = 0
    for idx in turns:
        lane = m.network.get_lane(idx)
        s_front = lane.length - 0.5
        s_rear = s_front - 4.5 - 0.6  # 0.6 m between the boxes
        if s_rear < 0:
            continue
        front = SceneVehicle(
            sim.road, np.asarray(lane.position(s_front, 0.0)), float(lane.heading_at(s_front)),
            0.0, target_lane_index=idx,
        )  # fmt: skip
        rear = SceneVehicle(
            sim.road, np.asarray(lane.position(s_rear, 0.0)), float(lane.heading_at(s_rear)),
            0.8, target_lane_index=idx,
        )  # fmt: skip
        for k, v in enumerate((front, rear)):
            v.actor_id = 1000 + k
            v.set_size(4.5, 1.8)
            v.next_lane = None
        ConflictResolver(m, 0.1).resolve([front, rear])
        assert rear.yield_acc is not None and -3.0 <= rear.yield_acc < 0
        assert front.yield_acc is None
        checked += 1
    assert checked


def _two_lane_roundabout():
    """A map with one two-lane roundabout: its ring lanes by radius and its entry splits."""
    sc = load_scenario("roundabout")
    config = dataclasses.replace(sc.map, blocks=("roundabout2",), block_count=(0, 0))
    road_map = build_map(config, 0)
    lanes = road_map.lanes
    radii = sorted({round(i.lane.radius, 6) for i in lanes.values() if i.movement == "ring"})
    splits = [
        k
        for k, info in lanes.items()
        if len(info.successors) == 2 and all(lanes[s].movement == "entry" for s in info.successors)
    ]
    return sc, road_map, radii, splits


def test_two_lane_roundabout_has_an_inner_ring_reached_across_the_outer_lane() -> None:
    sc, road_map, radii, splits = _two_lane_roundabout()
    lanes = road_map.lanes
    assert len(radii) == 2, "an outer and an inner ring"
    inner_r, outer_r = radii
    assert 4.0 < outer_r - inner_r < 5.0  # a ring lane width apart
    assert len(splits) >= 3, "every arm's approach parts into the two entries"
    for k in splits:
        outer, inner = lanes[k].successors
        assert lanes[lanes[outer].successors[0]].lane.radius == pytest.approx(outer_r)
        arc = lanes[inner].successors[0]
        assert lanes[arc].movement == "entry"
        assert lanes[lanes[arc].successors[0]].lane.radius == pytest.approx(inner_r)
        assert outer in road_map.main_lanes or inner not in road_map.main_lanes
    # Inner exits give way to the outer ring (priority 2 < 3) and join the arms' ways out.
    inner_exits = [
        s
        for k, i in lanes.items()
        if i.movement == "ring" and i.lane.radius == pytest.approx(inner_r)
        for s in i.successors
        if lanes[s].movement == "exit"
    ]
    assert len(inner_exits) == len(splits)
    for x in inner_exits:
        assert lanes[x].priority == 2 < 3
        (straight,) = lanes[x].successors
        (way_out,) = lanes[straight].successors
        assert lanes[way_out].movement == "road"
    # Every ring lane lies on the drivable surface, with room for a car's width.
    drivable = road_map.layers.drivable
    for info in lanes.values():
        if info.movement == "ring":
            ln = info.lane
            for s_ in np.linspace(0.0, ln.length, 7):
                for lat in (-1.0, 1.0):
                    x, y = ln.position(float(s_), lat)
                    assert shapely.contains_xy(drivable, x, y)


def test_two_lane_roundabout_takes_later_exits_from_the_inner_lane() -> None:
    sc, road_map, radii, splits = _two_lane_roundabout()
    lanes = road_map.lanes
    router = Router(road_map, sc.traffic, np.random.default_rng(0), 0.1)
    for k in splits:
        outer, inner = lanes[k].successors
        ring_o = lanes[outer].successors[0]
        ring_i = lanes[lanes[inner].successors[0]].successors[0]
        exits_o, exits_i = router._ring_exits(ring_o), router._ring_exits(ring_i)
        assert len(exits_o) == len(exits_i) >= 3
        taken = set()
        for _ in range(60):
            v = SimpleNamespace(is_ego=False, movement=None, ring_exit=None, LENGTH=4.5)
            assert router._pick(v, k, [outer, inner], commit=False) is None  # not drawn yet
            way = router.choose_next(v, k)  # type: ignore[arg-type]
            n = (exits_o if way == outer else exits_i).index(v.ring_exit)
            assert (way == inner) == (n >= 2)  # the third exit and beyond from the inner lane
            taken.add(way)
            # The plan stands through the entry and onto the ring.
            assert router._pick(v, k, [outer, inner], commit=False) == way
            plan = v.ring_exit
            lane = way
            while lanes[lane].movement == "entry":
                lane = router.choose_next(v, lane)  # type: ignore[arg-type]
            assert v.ring_exit == plan and lanes[lane].movement == "ring"
        assert taken == {outer, inner}
        ego = SimpleNamespace(is_ego=True, movement=None, ring_exit=None, LENGTH=4.5)
        assert router.choose_next(ego, k) == outer  # type: ignore[arg-type]


def test_two_lane_roundabout_traffic_uses_the_inner_lane() -> None:
    """Simulated traffic on the roundabout scenario: vehicles drive the inner ring and leave it
    by its exits, without a collision or an off-road box (the simulation checks every tick)."""
    import dataclasses

    sc = load_scenario("roundabout")
    # The roundabouts alone (no lot traffic drawing from the same stream), over two seeds.
    sc = dataclasses.replace(
        sc,
        map=dataclasses.replace(sc.map, lot_prob=0.0),
        traffic=dataclasses.replace(sc.traffic, lot_pullouts=0, lot_parkins=0),
    )
    on_inner, leaving = set(), set()
    for seed in (1, 2):
        road_map = build_scene_map(sc, seed, 20.0)
        lanes = road_map.lanes
        radius = {k: round(i.lane.radius, 3) for k, i in lanes.items() if i.movement == "ring"}
        inner_r = min(radius.values())
        inner_exit = {k for k, i in lanes.items() if i.movement == "exit" and i.priority == 2}
        sim = TrafficSimulation(road_map, sc.traffic, seed=seed * 1000, dt=0.1, n_frames=200)
        sim.populate()
        for _ in range(199):
            sim.tick()
            for v in sim.road.vehicles:
                if radius.get(v.lane_index) == inner_r:
                    on_inner.add((seed, v.actor_id))
                if v.lane_index in inner_exit:
                    leaving.add((seed, v.actor_id))
    assert len(on_inner) >= 2 and leaving
