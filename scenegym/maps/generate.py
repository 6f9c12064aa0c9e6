"""Compose blocks into a map: ``build_map(config, seed) -> RoadMap``."""

from __future__ import annotations

import dataclasses
import heapq
import math
from typing import TYPE_CHECKING, Any

import numpy as np
from highway_env.road.road import RoadNetwork

from scenegym.maps.blocks import BLOCKS, TERMINAL_BLOCKS, BlockParams
from scenegym.maps.builder import CrossSection, MapBuilder, ParkingSpot, Socket, StraightPath
from scenegym.maps.lanes import LaneIndex, LaneInfo
from scenegym.maps.layers import build_layers, build_structures
from scenegym.scene import MapLayers

if TYPE_CHECKING:
    from scenegym.scenario import MapConfig

__all__ = ["RoadMap", "build_map"]


@dataclasses.dataclass(eq=False)
class RoadMap:
    """A generated map: the highway-env network, lane metadata and the shapely layers.

    Attributes:
        network: the highway-env ``RoadNetwork`` (vehicles drive on it).
        lanes: lane index -> ``LaneInfo`` (successors, movement, priority, entry/exit flags).
        layers: the shapely layers and static structures (``scenegym.scene.MapLayers``).
        parking_spots: roadside parking slots and driveways.
        entries: lanes whose start is a map entry (vehicles spawn there).
        exits: lanes whose end leaves the map (vehicles are removed there).
        main_lanes: the forward main chain (the ego's preferred route).
        exit_distance: lane -> shortest driving distance from its start to leaving the map [m].
        section: the cross-section (lane width, median, sidewalk, speed limit).
        n_lanes: lanes per direction on ordinary roads.
        blocks: names of the blocks in the order they were placed.
    """

    network: RoadNetwork
    lanes: dict[LaneIndex, LaneInfo]
    layers: MapLayers
    parking_spots: list[ParkingSpot]
    entries: list[LaneIndex]
    exits: list[LaneIndex]
    main_lanes: frozenset[LaneIndex]
    exit_distance: dict[LaneIndex, float]
    section: CrossSection
    n_lanes: int
    blocks: tuple[str, ...]
    start_lanes: tuple[LaneIndex, ...] = ()

    @property
    def drivable(self):
        return self.layers.drivable


def _exit_distances(lanes: dict[LaneIndex, LaneInfo]) -> dict[LaneIndex, float]:
    """Dijkstra on the reversed lane graph from every exit lane."""
    preds: dict[LaneIndex, list[LaneIndex]] = {k: [] for k in lanes}
    for k, info in lanes.items():
        for s in info.successors:
            preds[s].append(k)
    dist = {k: math.inf for k in lanes}
    heap: list[tuple[float, int, LaneIndex]] = []
    order = {k: i for i, k in enumerate(lanes)}
    for k, info in lanes.items():
        if info.exit:
            dist[k] = info.length
            heapq.heappush(heap, (info.length, order[k], k))
    while heap:
        d, _, k = heapq.heappop(heap)
        if d > dist[k]:
            continue
        for p in preds[k]:
            nd = d + lanes[p].length
            if nd < dist[p]:
                dist[p] = nd
                heapq.heappush(heap, (nd, order[p], p))
    return dist


def _pair(values: Any) -> tuple[float, float]:
    """A ``(low, high)`` range of a scenario field."""
    low, high = values
    return float(low), float(high)


def build_map(config: MapConfig, seed: int, min_length: float = 0.0) -> RoadMap:
    """Build a map from a scenario's map configuration.

    Args:
        config: the scenario's ``MapConfig`` (block sequence, lane counts and widths, ...).
        seed: map seed; the same ``(config, seed, min_length)`` give the same map.
        min_length: the forward main chain is extended with straight blocks (before a terminal
            block) until it is at least this long [m], so that the ego stays on the map.

    Returns:
        The ``RoadMap``.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x6D6170]))
    n = int(rng.integers(config.lanes_per_direction[0], config.lanes_per_direction[1] + 1))
    width = float(rng.uniform(*config.lane_width))
    median = width if config.left_turn_lanes else float(config.median)
    section = CrossSection(
        lane_width=width,
        median=median,
        sidewalk=float(config.sidewalk),
        speed_limit=config.speed_limit,
    )
    params = BlockParams(
        straight_length=_pair(config.straight_length),
        curve_radius=_pair(config.curve_radius),
        curve_angle_deg=_pair(config.curve_angle_deg),
        parking_prob=float(config.parking_prob),
        left_turn_lanes=bool(config.left_turn_lanes),
    )
    b = MapBuilder(section, rng, urban=bool(config.urban))
    start = Socket(np.zeros(2), 0.0, n, n, b.node("start_f"), b.node("start_b"))
    sock = b.road_segment(start, StraightPath(start.pos, 0.0, float(rng.uniform(40.0, 60.0))))
    for idx in sock.fwd_lanes:
        b.lanes[idx].entry = True
        b.entries.append(idx)
    for idx in sock.bwd_lanes:
        b.lanes[idx].exit = True
        b.exits.append(idx)
    start_lanes = tuple(sock.fwd_lanes)
    names = list(config.blocks)
    placed: list[str] = ["straight"]
    terminal = bool(names) and names[-1] in TERMINAL_BLOCKS
    body = names[:-1] if terminal else names
    for name in body:
        sock = BLOCKS[name](b, sock, params)
        placed.append(name)
    while sock.main_length < min_length:
        sock = BLOCKS["straight"](b, sock, params)
        placed.append("straight")
    if terminal:
        BLOCKS[names[-1]](b, sock, params)
        placed.append(names[-1])
    else:
        b.terminate(sock)
    layers = build_layers(b)
    structures = build_structures(b, layers, float(config.structure_density))
    map_layers = MapLayers(layers, structures)
    map_layers.validate()  # an invalid geometry is never stored
    return RoadMap(
        network=b.network,
        lanes=b.lanes,
        layers=map_layers,
        parking_spots=b.parking_spots,
        entries=b.entries,
        exits=b.exits,
        main_lanes=frozenset(b.main_lanes),
        exit_distance=_exit_distances(b.lanes),
        section=section,
        n_lanes=n,
        blocks=tuple(placed),
        start_lanes=start_lanes,
    )
