"""Giving way without hard brakes: roundabout exits planned at the entry, turn speeds braked
for from the lane before the approach, followers on one curved lane."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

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
    return [k for k, info in road_map.lanes.items() if info.movement == "entry"]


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
