"""Crosswalks at the junction arms and the junction records that traffic lights need.

Every arm of a junction built by :func:`scenegym.maps.junctions.connect_junction` gets a
crosswalk just outside its mouth when both sides of the arm's road have a sidewalk: a strip
``CROSSWALK_WIDTH`` wide along the road, across it from the centre line of one sidewalk to
the centre line of the other (over the lanes, the shoulders and any parking strip). The
painted part (on the drivable surface) is the ``crosswalks`` map layer; the records keep the
whole strip, the two ends where pedestrians wait and the lanes that cross it. Parking slots
that reach into a crosswalk (or within ``PARKING_CLEARANCE`` of it) are dropped.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import shapely

from scenegym.geometry import box_corners, wrap_angle
from scenegym.maps.builder import MapBuilder, ParkingSpot
from scenegym.maps.lanes import LaneIndex, LaneInfo

__all__ = [
    "CROSSWALK_WIDTH",
    "Crosswalk",
    "JunctionSite",
    "place_crosswalks",
    "crosswalk_surface",
    "clear_parking",
]

CROSSWALK_WIDTH = 3.0  # [m] along the road
CROSSWALK_SETBACK = 1.0  # [m] from the junction mouth to the crosswalk's near edge
SIDEWALK_REACH = 12.0  # [m] how far beyond the paved edge a sidewalk is looked for
PARKING_CLEARANCE = 1.5  # [m] no parking slot this close to a crosswalk


@dataclasses.dataclass(frozen=True, eq=False)
class Crosswalk:
    """One crosswalk across a junction arm.

    Attributes:
        index: position in ``RoadMap.crosswalks``.
        junction: index of its junction in ``RoadMap.junctions``.
        arm: index of the arm in that junction.
        box: float64 ``[5]`` ``(x, y, l, w, theta)``: ``l`` across the road between the two
            sidewalk centre lines, ``w = CROSSWALK_WIDTH`` along it, ``theta`` from end 0 to end 1
            [m, rad].
        ends: float64 ``[2, 2]``: where the crosswalk meets the two sidewalks [m].
        heading: outward heading of the arm [rad].
    """

    index: int
    junction: int
    arm: int
    box: np.ndarray
    ends: np.ndarray
    heading: float

    @property
    def length(self) -> float:
        return float(self.box[2])


@dataclasses.dataclass(frozen=True, eq=False)
class JunctionSite:
    """A junction as the traffic lights see it.

    Attributes:
        index: position in ``RoadMap.junctions``.
        headings: float64 ``[K]`` outward arm headings [rad].
        approach: per arm, the lanes that end at its mouth (toward the centre).
        connectors: per arm, the junction lanes its approach lanes lead into (all pieces of each
            connector chain).
        base_priority: the map's right-of-way rank of every connector lane (the lights raise and
            lower it from this base).
        crosswalks: per arm, the index of its crosswalk in ``RoadMap.crosswalks`` or -1.
    """

    index: int
    headings: np.ndarray
    approach: tuple[tuple[LaneIndex, ...], ...]
    connectors: tuple[tuple[LaneIndex, ...], ...]
    base_priority: dict[LaneIndex, int]
    crosswalks: tuple[int, ...]

    @property
    def n_arms(self) -> int:
        return int(len(self.headings))


def _connector_chains(lanes: dict[LaneIndex, LaneInfo], approach: list[LaneIndex]) -> list:
    out: list[LaneIndex] = []
    stack = [s for a in approach for s in lanes[a].successors if lanes[s].junction]
    while stack:
        idx = stack.pop()
        if idx in out:
            continue
        out.append(idx)
        stack.extend(s for s in lanes[idx].successors if lanes[s].junction)
    return sorted(out)


def _sidewalk_offsets(
    sidewalks: Any, centre: np.ndarray, nrm: np.ndarray, lo: float, hi: float
) -> tuple[float, float] | None:
    """Offsets along ``nrm`` of the centres of the nearest sidewalk piece below ``lo`` and above
    ``hi`` on the line through ``centre`` (None when a side has none within reach)."""
    a = centre + (lo - SIDEWALK_REACH) * nrm
    b = centre + (hi + SIDEWALK_REACH) * nrm
    hit = shapely.intersection(sidewalks, shapely.LineString([a, b]))
    pieces = [p for p in shapely.get_parts(hit) if p.geom_type == "LineString" and p.length > 0.8]
    below, above = None, None
    for p in pieces:
        xy = np.asarray(p.coords)
        offs = (xy - centre) @ nrm
        mid = 0.5 * (offs.min() + offs.max())
        if offs.max() <= lo + 0.5 and (below is None or mid > below):
            below = float(mid)
        if offs.min() >= hi - 0.5 and (above is None or mid < above):
            above = float(mid)
    if below is None or above is None:
        return None
    return below, above


def place_crosswalks(
    b: MapBuilder, layers: dict[str, Any]
) -> tuple[list[Crosswalk], list[JunctionSite]]:
    """The crosswalks and junction records of a built map.

    Args:
        b: the builder (its ``junctions``: the arms of every junction, and its lanes).
        layers: the map layers (``sidewalks`` and ``drivable``).
    """
    sidewalks = layers["sidewalks"]
    crosswalks: list[Crosswalk] = []
    sites: list[JunctionSite] = []
    kept: list[Any] = []
    for j, arms in enumerate(b.junctions):
        cw_of_arm = []
        for k, arm in enumerate(arms):
            u = np.array([math.cos(arm.heading), math.sin(arm.heading)])
            nrm = np.array([-u[1], u[0]])
            centre = arm.mouth + (CROSSWALK_SETBACK + CROSSWALK_WIDTH / 2) * u
            offs = (
                None
                if sidewalks.is_empty
                else _sidewalk_offsets(sidewalks, centre, nrm, arm.lo, arm.hi)
            )
            if offs is None:
                cw_of_arm.append(-1)
                continue
            lo, hi = offs
            mid = centre + 0.5 * (lo + hi) * nrm
            box = np.array(
                [mid[0], mid[1], hi - lo, CROSSWALK_WIDTH, wrap_angle(arm.heading + math.pi / 2)]
            )
            poly = shapely.Polygon(box_corners(box))
            if any(poly.intersects(q) for q in kept):
                cw_of_arm.append(-1)  # a neighbouring arm's crosswalk is in the way
                continue
            kept.append(poly)
            ends = np.stack([centre + lo * nrm, centre + hi * nrm])
            cw_of_arm.append(len(crosswalks))
            crosswalks.append(Crosswalk(len(crosswalks), j, k, box, ends, float(arm.heading)))
        approach = tuple(tuple(arm.approach) for arm in arms)
        connectors = tuple(tuple(_connector_chains(b.lanes, list(a))) for a in approach)
        base = {idx: int(b.lanes[idx].priority) for c in connectors for idx in c}
        sites.append(
            JunctionSite(
                j,
                np.array([arm.heading for arm in arms], dtype=np.float64),
                approach,
                connectors,
                base,
                tuple(cw_of_arm),
            )
        )
    return crosswalks, sites


def crosswalk_surface(crosswalks: list[Crosswalk], drivable: Any) -> Any:
    """The painted crosswalks (their strips on the drivable surface): a (Multi)Polygon."""
    if not crosswalks:
        return shapely.MultiPolygon()
    strips = shapely.polygons(box_corners(np.stack([c.box for c in crosswalks])))
    paint = shapely.intersection(shapely.union_all(strips), drivable)
    parts = [p for p in shapely.get_parts(paint) if p.geom_type == "Polygon" and p.area > 0.05]
    if not parts:
        return shapely.MultiPolygon()
    return shapely.union_all(parts) if len(parts) > 1 else parts[0]


def clear_parking(spots: list[ParkingSpot], crosswalks: list[Crosswalk]) -> list[ParkingSpot]:
    """``spots`` without the slots within ``PARKING_CLEARANCE`` of a crosswalk."""
    if not crosswalks or not spots:
        return list(spots)
    grown = np.stack([c.box for c in crosswalks]) + np.array(
        [0.0, 0.0, 0.0, 2 * PARKING_CLEARANCE, 0.0]
    )
    tree = shapely.STRtree(shapely.polygons(box_corners(grown)))
    boxes = np.array([[s.x, s.y, s.length, s.width, s.heading] for s in spots])
    polys = shapely.polygons(box_corners(boxes))
    hit = np.zeros(len(spots), dtype=bool)
    idx = tree.query(polys, predicate="intersects")
    hit[idx[0]] = True
    return [s for s, h in zip(spots, hit) if not h]
