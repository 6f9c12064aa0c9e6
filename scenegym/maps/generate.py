"""Compose a map: ``build_map(config, seed) -> RoadMap``.

A chain network draws its block sequence per seed (``block_sequence``) and places the blocks one
after another, drawing again when the chain runs into itself; a grid network is a city grid
(``scenegym.maps.network``).
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from typing import TYPE_CHECKING, Any

import numpy as np
import shapely
from highway_env.road.road import RoadNetwork

from scenegym.maps.blocks import BLOCKS, JUNCTION_BLOCKS, TERMINAL_BLOCKS, BlockParams
from scenegym.maps.builder import (
    BusStop,
    CrossSection,
    MapBuilder,
    ParkingSpot,
    SidewalkLine,
    Socket,
    StraightPath,
)
from scenegym.maps.crosswalks import (
    Crosswalk,
    JunctionSite,
    clear_parking,
    crosswalk_surface,
    place_crosswalks,
)
from scenegym.maps.lanes import LaneIndex, LaneInfo, accelerate_lanes
from scenegym.maps.layers import build_layers, build_structures, drop_blocked_lots
from scenegym.maps.network import build_grid
from scenegym.scene import MapLayers

if TYPE_CHECKING:
    from scenegym.scenario import MapConfig

__all__ = ["RoadMap", "build_map", "block_sequence"]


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
        start_lanes: the lanes the ego may start on.
        sidewalk_lines: centre lines of the sidewalk strips (pedestrians walk along them).
        bus_stops: bus-stop platforms behind the sidewalks.
        crosswalks: crosswalks at the junction arms (``scenegym.maps.crosswalks``).
        junctions: the junctions with their arms, lanes and crosswalks (for traffic lights).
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
    sidewalk_lines: tuple[SidewalkLine, ...] = ()
    bus_stops: tuple[BusStop, ...] = ()
    crosswalks: tuple[Crosswalk, ...] = ()
    junctions: tuple[JunctionSite, ...] = ()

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


def block_sequence(config: MapConfig, rng: np.random.Generator) -> list[str]:
    """The blocks of one map, in order: ``config.blocks`` as written, or drawn per seed.

    With ``config.block_count = [lo, hi]`` (``hi > 0``) a count in that range is drawn; every
    body block of ``config.blocks`` is placed once, the others are drawn from
    ``config.block_weights`` and the order is shuffled; a block without a junction comes first
    (a run-up from the start of the map) and two identical junctions in a row are spread apart
    where possible. A terminal block of ``config.blocks`` comes last.
    """
    names = list(config.blocks)
    terminal = [names.pop()] if names and names[-1] in TERMINAL_BLOCKS else []
    lo, hi = config.block_count
    if hi <= 0:
        return names + terminal
    count = max(int(rng.integers(lo, hi + 1)), len(names))
    keys = sorted(config.block_weights)
    w = np.array([config.block_weights[k] for k in keys], dtype=np.float64)
    extra = count - len(names)
    if extra > 0 and w.sum() > 0:
        names += [keys[int(i)] for i in rng.choice(len(keys), size=extra, p=w / w.sum())]
    order = [names[int(i)] for i in rng.permutation(len(names))]
    # The road starts with a run-up before the first junction (as the first block of MetaDrive).
    first = next((j for j, name in enumerate(order) if name not in JUNCTION_BLOCKS), None)
    if first is not None:
        order.insert(0, order.pop(first))
    for i in range(1, len(order)):
        if order[i] == order[i - 1] and order[i] in JUNCTION_BLOCKS:
            swap = next(
                (j for j in range(i + 1, len(order)) if order[j] not in JUNCTION_BLOCKS), None
            )
            if swap is not None:
                order[i], order[swap] = order[swap], order[i]
    return order + terminal


def _block_footprints(b: MapBuilder, marks: list[tuple[int, int, int]]) -> list:
    """The paved footprint of each placed block: the surfaces it added (``marks`` holds the
    builder's surface counts before each block, and one final entry)."""
    out = []
    for (r0, j0, p0), (r1, j1, p1) in zip(marks[:-1], marks[1:]):
        polys = [shapely.Polygon(r) for r in b.road_surfaces[r0:r1] + b.junction_surfaces[j0:j1]]
        polys += list(b.junction_polygons[p0:p1])
        out.append(shapely.union_all([p.buffer(0) for p in polys]))
    return out


def _overlaps(footprints: list, clearance: float) -> bool:
    """Two blocks that do not follow each other come closer than ``clearance`` [m]."""
    for i in range(len(footprints)):
        for j in range(i + 2, len(footprints)):
            if shapely.distance(footprints[i], footprints[j]) < clearance:
                return True
    return False


def _chain(
    config: MapConfig,
    rng: np.random.Generator,
    section: CrossSection,
    params: BlockParams,
    n: int,
    min_length: float,
) -> tuple[MapBuilder, list[str], tuple[LaneIndex, ...]]:
    """A chain of blocks from the origin along +x; returns the builder, the placed block names
    and the ego's start lanes."""
    b = MapBuilder.for_config(section, rng, config)
    start = Socket(np.zeros(2), 0.0, n, n, b.node("start_f"), b.node("start_b"))
    sock = b.road_segment(start, StraightPath(start.pos, 0.0, float(rng.uniform(40.0, 60.0))))
    for idx in sock.fwd_lanes:
        b.lanes[idx].entry = True
        b.entries.append(idx)
    for idx in sock.bwd_lanes:
        b.lanes[idx].exit = True
        b.exits.append(idx)
    start_lanes = tuple(sock.fwd_lanes)
    names = block_sequence(config, rng)
    placed: list[str] = ["straight"]
    marks = [(0, 0, 0)]

    def mark() -> None:
        marks.append((len(b.road_surfaces), len(b.junction_surfaces), len(b.junction_polygons)))

    terminal = bool(names) and names[-1] in TERMINAL_BLOCKS
    body = names[:-1] if terminal else names
    for name in body:
        sock = BLOCKS[name](b, sock, params)
        placed.append(name)
        mark()
    while sock.main_length < min_length:
        sock = BLOCKS["straight"](b, sock, params)
        placed.append("straight")
        mark()
    if terminal:
        BLOCKS[names[-1]](b, sock, params)
        placed.append(names[-1])
    else:
        b.terminate(sock)
    mark()
    if config.block_count[1] > 0 and _overlaps(_block_footprints(b, marks), CLEARANCE):
        raise _Overlap
    return b, placed, start_lanes


class _Overlap(Exception):
    """A drawn chain of blocks runs into itself."""


#: Blocks of a chain that do not follow each other keep at least this far apart [m].
CLEARANCE = 8.0

#: Attempts at drawing a chain that does not run into itself (then the blocks as written).
MAX_DRAWS = 12


def build_map(config: MapConfig, seed: int, min_length: float = 0.0) -> RoadMap:
    """Build a map from a scenario's map configuration.

    Args:
        config: the scenario's ``MapConfig`` (block sequence or ranges, lane counts and
            widths, network kind, ...).
        seed: map seed; the same ``(config, seed, min_length)`` give the same map.
        min_length: a chain's forward main road is extended with straight blocks (before a
            terminal block) until it is at least this long [m], so that the ego stays on the
            map; a grid network ignores it (the ego drives around its blocks).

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
        junction_angle_deg=_pair(config.junction_angle_deg),
    )
    if config.network == "grid":
        b, placed, start_lanes = build_grid(config, rng, section, params, n)
    else:
        for draw in range(MAX_DRAWS + 1):
            sub = rng if draw == 0 else np.random.default_rng([int(seed), 0x6D6170, draw])
            cfg = config if draw < MAX_DRAWS else dataclasses.replace(config, block_count=(0, 0))
            try:
                b, placed, start_lanes = _chain(cfg, sub, section, params, n, min_length)
                break
            except _Overlap:
                continue
    accelerate_lanes(b.network)
    drop_blocked_lots(b)
    layers = build_layers(b)
    crosswalks, junctions = place_crosswalks(b, layers)
    layers["crosswalks"] = crosswalk_surface(crosswalks, layers["drivable"])
    structures = build_structures(b, layers, float(config.structure_density))
    map_layers = MapLayers(layers, structures)
    map_layers.validate()  # an invalid geometry is never stored
    return RoadMap(
        network=b.network,
        lanes=b.lanes,
        layers=map_layers,
        parking_spots=clear_parking(b.parking_spots, crosswalks),
        entries=b.entries,
        exits=b.exits,
        main_lanes=frozenset(b.main_lanes),
        exit_distance=_exit_distances(b.lanes),
        section=section,
        n_lanes=n,
        blocks=tuple(placed),
        start_lanes=start_lanes,
        sidewalk_lines=tuple(b.sidewalk_lines),
        bus_stops=tuple(b.bus_stops),
        crosswalks=tuple(crosswalks),
        junctions=tuple(junctions),
    )
