"""World benchmark: time per scene by scenario, split into map build and traffic ticks.

The traffic is compared with highway-env's own ``Road.act`` + ``Road.step`` driving the same
vehicles (same network, positions, speeds, lanes and per-instance sizes) as plain highway-env
``IDMVehicle``s, measured in the same run, on a copy of the network with highway-env's own lane
methods (``scenegym.maps.lanes.accelerate_lanes`` undone). ``plain ticks/s`` is our traffic on
that copy too and without the per-tick ``LaneTable`` (every lane tested on its own): the same
simulation as it ran before those two (the fast lane coordinates agree with highway-env's to
rounding: ``plain_max_diff_m``, the largest difference of any box coordinate after the run, is
checked below ``PLAIN_TOLERANCE``); ``lane speedup`` = ours / plain.

Usage::

    python benchmarks/bench_world.py [--scenarios urban,highway] [--seeds 3] [--ticks 100]
        [--duration 20] [--json]

Targets: map build < 50 ms; traffic ticks/s >= 0.8x highway-env's.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle

from scenegym.maps.generate import RoadMap
from scenegym.progress import progress as progress_bar
from scenegym.scenario import load_scenario
from scenegym.traffic.lane_table import LaneTable
from scenegym.traffic.simulation import CollisionError, OffroadError, TrafficSimulation
from scenegym.traffic.vehicles import PullOutVehicle
from scenegym.world import DT, MAX_ATTEMPTS, build_scene_map, generate_scene

#: [m] largest box difference allowed between our traffic and its plain-lane copy after a run.
PLAIN_TOLERANCE = 1e-9


def plain_lanes(road_map: RoadMap) -> RoadMap:
    """A copy of ``road_map`` whose lanes use highway-env's own ``local_coordinates``."""
    out = copy.deepcopy(road_map)
    for to_dict in out.network.graph.values():
        for lanes in to_dict.values():
            for lane in lanes:
                vars(lane).pop("local_coordinates", None)
    return out


def bare_highway_env_road(sim: TrafficSimulation, road_map: RoadMap) -> Road:
    """A plain highway-env road on ``road_map`` with IDM/MOBIL copies of ``sim``'s current
    vehicles."""
    road = Road(
        network=road_map.network,
        vehicles=[],
        np_random=np.random.default_rng(0),
        neighbour_vehicles_connected_lanes=True,
    )
    for v in sim.road.vehicles:
        if isinstance(v, PullOutVehicle):
            continue
        c = IDMVehicle(
            road,
            v.position.copy(),
            heading=v.heading,
            speed=v.speed,
            target_lane_index=v.target_lane_index,
            target_speed=v.target_speed,
        )
        c.LENGTH, c.WIDTH = v.LENGTH, v.WIDTH
        c.diagonal = float(np.hypot(c.LENGTH, c.WIDTH))
        road.vehicles.append(c)
    return road


def bench_scenario(name: str, seeds: int, ticks: int, duration: float) -> dict:
    sc = load_scenario(name)
    build_ms, ours_tps, bare_tps, plain_tps, scene_s, n_vehicles = [], [], [], [], [], []
    max_diff: list[float] = []
    attempts: list[int] = []
    for seed in range(seeds):
        t0 = time.perf_counter()
        road_map = build_scene_map(sc, seed, duration)
        build_ms.append((time.perf_counter() - t0) * 1e3)
        plain_map = plain_lanes(road_map)

        def new_sim(m: RoadMap, sim_seed: int) -> TrafficSimulation:
            sim = TrafficSimulation(m, sc.traffic, seed=sim_seed, dt=DT, n_frames=ticks + 1)
            sim.populate()
            sim.frame = 0
            sim._log()
            return sim

        # The traffic draw generate_scene would keep: the first attempt (seed * 1000 + attempt)
        # whose timed ticks run without a collision or an off-road box.
        for attempt in range(MAX_ATTEMPTS):
            sim = new_sim(road_map, seed * 1000 + attempt)
            plain = new_sim(plain_map, seed * 1000 + attempt)
            plain.road._table = LaneTable(type(plain_map.network)())  # holds no lane
            bare = bare_highway_env_road(sim, plain_map)  # same vehicles, same starting state
            t0 = time.perf_counter()
            for _ in range(ticks):
                bare.act()
                bare.step(DT)
            bare_s = time.perf_counter() - t0
            # Tick by tick in turn, so that a change of the machine's speed hits both alike.
            spent = [0.0, 0.0]
            try:
                for _ in range(ticks):
                    for k, s in enumerate((plain, sim)):
                        t0 = time.perf_counter()
                        s.tick()
                        spent[k] += time.perf_counter() - t0
            except (CollisionError, OffroadError):
                continue
            break
        else:
            raise RuntimeError(f"{name} seed {seed}: no attempt ran {ticks} ticks cleanly")
        n_vehicles.append(len(bare.vehicles))
        attempts.append(attempt)
        bare_tps.append(ticks / bare_s)
        plain_tps.append(ticks / spent[0])
        ours_tps.append(ticks / spent[1])
        # The same traffic either way (to rounding: no decision came out otherwise).
        last = sim.frame - 1
        diff = max(
            (
                float(np.abs(np.asarray(act.boxes[last]) - plain.actors[aid].boxes[last]).max())
                for aid, act in sim.actors.items()
                if last in act.boxes
            ),
            default=0.0,
        )
        if not diff <= PLAIN_TOLERANCE:
            raise AssertionError(
                f"{name} seed {seed}: the plain-lane copy drifted {diff:.3g} m from ours"
            )
        max_diff.append(diff)
        t0 = time.perf_counter()
        generate_scene(name, seed=seed, duration_s=duration)
        scene_s.append(time.perf_counter() - t0)
    ours, bare_ = statistics.median(ours_tps), statistics.median(bare_tps)
    plain_ = statistics.median(plain_tps)
    return {
        "scenario": name,
        "map_build_ms": statistics.median(build_ms),
        "vehicles": statistics.median(n_vehicles),
        "ticks_per_s": ours,
        "highway_env_ticks_per_s": bare_,
        "ratio": ours / bare_,
        "plain_ticks_per_s": plain_,
        "lane_speedup": ours / plain_,
        "plain_max_diff_m": max(max_diff),
        "traffic_s_per_scene": (duration / DT) / ours,
        "scene_s": statistics.median(scene_s),
        "attempts": attempts,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenarios", default="urban,highway,roundabout,intersection,parking_merge,city"
    )
    parser.add_argument("--seeds", type=int, default=2, help="maps per scenario")
    parser.add_argument("--ticks", type=int, default=60, help="ticks timed per traffic run")
    parser.add_argument("--duration", type=float, default=20.0, help="scene duration [s]")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args(argv)
    rows = [
        bench_scenario(name, args.seeds, args.ticks, args.duration)
        for name in progress_bar(args.scenarios.split(","), desc="scenarios", file=sys.stderr)
    ]
    header = (
        f"{'scenario':<14}{'map ms':>9}{'vehicles':>10}{'ticks/s':>10}{'hw-env t/s':>12}"
        f"{'ratio':>8}{'plain t/s':>11}{'lane speedup':>14}{'traffic s':>11}{'scene s':>9}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['scenario']:<14}{r['map_build_ms']:>9.1f}{r['vehicles']:>10.0f}"
            f"{r['ticks_per_s']:>10.1f}{r['highway_env_ticks_per_s']:>12.1f}{r['ratio']:>8.2f}"
            f"{r['plain_ticks_per_s']:>11.1f}{r['lane_speedup']:>14.2f}"
            f"{r['traffic_s_per_scene']:>11.2f}{r['scene_s']:>9.2f}"
        )
    summary = {
        "benchmark": "world",
        "duration_s": args.duration,
        "rows": rows,
        "map_build_ms_max": max(r["map_build_ms"] for r in rows),
        "ratio_min": min(r["ratio"] for r in rows),
        "targets": {"map_build_ms": 50.0, "ratio": 0.8},
    }
    print(
        f"map build max {summary['map_build_ms_max']:.1f} ms (target < 50); "
        f"traffic ratio min {summary['ratio_min']:.2f} (target >= 0.8)"
    )
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
