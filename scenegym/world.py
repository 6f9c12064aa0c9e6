"""``generate_scene``: scenario -> map -> traffic -> (sensor) -> ``Scene``."""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from scenegym.maps.generate import RoadMap, build_map
from scenegym.presets import get_preset
from scenegym.scenario import Scenario, load_scenario
from scenegym.scene import Scene
from scenegym.sensors import make_lidar_source, terrain_record
from scenegym.traffic.simulation import (
    CollisionError,
    TrafficLog,
    TrafficSimulation,
    offroad_frames,
)

__all__ = ["generate_scene", "build_scene_map", "simulate_traffic", "MAX_ATTEMPTS", "DT"]

DT = 0.1  # [s] 10 Hz
MAX_ATTEMPTS = 6  # traffic re-draws before the last-resort repair


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def _check_duration(duration_s: Any) -> float:
    if isinstance(duration_s, bool) or not isinstance(duration_s, (int, float, np.floating)):
        raise ValueError(f"duration_s must be a number in [0.1, 600] s, got {duration_s!r}")
    d = float(duration_s)
    if not (math.isfinite(d) and 0.1 <= d <= 600.0):
        raise ValueError(f"duration_s must be in [0.1, 600] s, got {duration_s!r}")
    return d


def n_frames_for(duration_s: float, dt: float = DT) -> int:
    """Frames of a scene of ``duration_s`` seconds: ``round(duration_s / dt)`` (t = 0 .. F-1)."""
    return max(1, int(round(duration_s / dt)))


def build_scene_map(scenario: Scenario, seed: int, duration_s: float = 20.0) -> RoadMap:
    """The map of a scene, long enough for the ego to stay on it for ``duration_s``."""
    travel = scenario.map.speed_limit * scenario.traffic.ego_speed_factor * duration_s
    terminal = scenario.map.blocks[-1] == "u_turn"
    min_length = 0.5 * travel + 60.0 if terminal else travel + 80.0
    return build_map(scenario.map, seed, min_length=min_length)


def simulate_traffic(
    road_map: RoadMap, scenario: Scenario, seed: int, n_frames: int
) -> tuple[TrafficLog, int]:
    """Simulate traffic, re-drawing it (next attempt seed) on a collision or an off-road box.

    Returns:
        The log and the attempt that produced it (``MAX_ATTEMPTS`` means the repaired one).
    """
    for attempt in range(MAX_ATTEMPTS + 1):
        repair = attempt == MAX_ATTEMPTS
        sim = TrafficSimulation(
            road_map,
            scenario.traffic,
            seed=int(seed) * 1000 + attempt,
            dt=DT,
            n_frames=n_frames,
            repair=repair,
        )
        try:
            log = sim.run()
        except CollisionError:
            continue
        off = offroad_frames(log, road_map.layers.drivable)
        if off.any():
            if not repair:
                continue
            # Last resort: cut each off-road track at its first off-road frame.
            for a in np.flatnonzero(off.any(0)):
                if a == 0:
                    continue
                f0 = int(np.argmax(off[:, a]))
                log.boxes[f0:, a] = np.nan
                log.speeds[f0:, a] = np.nan
                log.valid[f0:, a] = False
                log.repairs += 1
        return log, attempt
    raise RuntimeError("unreachable")  # pragma: no cover


def generate_scene(
    scenario: str | os.PathLike | Scenario,
    seed: int = 0,
    preset: str = "cpu",
    *,
    duration_s: float = 20.0,
) -> Scene:
    """Generate one scene; deterministic in ``(scenario, seed, preset, duration_s)``.

    Args:
        scenario: a scenario name (``scenegym.scenario.scenario_names()``), a TOML path, or a
            ``Scenario``.
        seed: non-negative integer seed of the map, the traffic and the sensor noise.
        preset: ``"cpu"`` or ``"paper"`` (the sensor configuration).
        duration_s: scene length [s]; the scene has ``F = round(duration_s / 0.1)`` frames at
            t = 0, 0.1, ..., (F - 1) * 0.1 s (200 frames, t = 0 .. 19.9 s, by default).

    Returns:
        The ``Scene``: the map layers and structures, ``boxes [F, A, 5]`` (the ego is column
        ``ego_index`` = 0 and valid in every frame), ``valid``, ``parked``, ``z`` (ground-based
        ``(0, height)``), ``classes``, ``actor_ids`` and ``speeds``. ``metadata`` holds
        ``maneuver`` (bool [F, A], leaving a parking slot), ``kinds``, ``blocks``,
        ``lane_width``, ``lanes_per_direction``, ``attempt``, ``repairs`` and the traffic
        lights: ``lights`` (int8 [F, S], 0 green, 1 yellow, 2 red) of the signalised junction
        arms ``light_arms`` (``(junction, arm)`` each), and their stop lines as lane strips
        ``light_boxes`` (float64 [N, 5], front edge on the stop line) with ``light_box_arms``
        (int64 [N], each box's column in ``lights``): the BEV ``traffic_lights`` channel; and
        ``terrain``, the map's sloped terrain (``scenegym.sensors.terrain_record``, None: level).
    """
    seed = _check_seed(seed)
    duration_s = _check_duration(duration_s)
    preset_obj = get_preset(preset)
    sc = load_scenario(scenario)
    n_frames = n_frames_for(duration_s)
    road_map = build_scene_map(sc, seed, duration_s)
    log, attempt = simulate_traffic(road_map, sc, seed, n_frames)
    a = log.boxes.shape[1]
    z = np.zeros((a, 2), dtype=np.float64)
    z[:, 1] = log.heights
    ego_index = 0
    lidar_source = beam_angles = azimuths = sensor_offset = None
    # The LiDAR: a lazy, picklable frame -> (range, intensity) source, noise seeded by
    # (seed, frame); the SDV's own box is excluded from the hits.
    lidar = preset_obj.lidar
    lidar_source = make_lidar_source(
        road_map.layers, log.boxes, log.valid, z, log.classes, ego_index, lidar, seed
    )
    beam_angles = lidar.beam_angles()
    azimuths = lidar.azimuths()
    sensor_offset = np.array([lidar.mount_x, 0.0, lidar.mount_height], dtype=np.float64)
    return Scene(
        scenario=sc.name,
        seed=seed,
        preset=preset_obj.name,
        map=road_map.layers,
        boxes=log.boxes,
        valid=log.valid,
        parked=log.parked,
        z=z,
        classes=log.classes,
        actor_ids=log.actor_ids,
        speeds=log.speeds,
        ego_index=ego_index,
        dt=DT,
        lidar_source=lidar_source,
        beam_angles=beam_angles,
        azimuths=azimuths,
        sensor_offset=sensor_offset,
        metadata={
            "maneuver": log.maneuver,
            "kinds": log.kinds,
            "blocks": list(road_map.blocks),
            "lane_width": road_map.section.lane_width,
            "lanes_per_direction": road_map.n_lanes,
            "attempt": attempt,
            "repairs": log.repairs,
            "duration_s": duration_s,
            "lights": log.lights,
            "light_arms": log.light_arms,
            "light_boxes": log.light_boxes,
            "light_box_arms": log.light_box_arms,
            "terrain": terrain_record(lidar_source.ground_config.draw_terrain(seed)),
        },
    )
