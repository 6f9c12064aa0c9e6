"""Stop zones: where vehicles must stop short of an area (a crosswalk with pedestrians on it, a
red light's stop line) and whether a vehicle can still do so comfortably.

A zone is an oriented box; :class:`StopZones` finds, once per zone, the station at which each
lane's centre line comes within ``VEHICLE_REACH`` of it, so that per tick a vehicle's distance to
the zone is a lookup along its lanes (the lane it follows, the next one and that one's
successors). :func:`stop_acceleration` is the braking that stops a vehicle there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import shapely

from scenegym.geometry import box_corners
from scenegym.maps.generate import RoadMap
from scenegym.maps.lanes import LaneIndex, lane_stations, sample_lane
from scenegym.traffic.idm import idm_stop_acceleration
from scenegym.traffic.vehicles import PullOutVehicle, SceneVehicle

__all__ = [
    "VEHICLE_REACH",
    "COMFORT_STOP",
    "StopZones",
    "stop_acceleration",
    "required_deceleration",
    "STOP_STRIP",
    "stop_line_boxes",
]

VEHICLE_REACH = 1.4  # [m] a lane's centre line this close to a zone means its vehicles touch it
STOP_MARGIN = 0.8  # [m] vehicles stop this far before a zone
COMFORT_STOP = 3.0  # [m/s^2] the hardest braking a vehicle takes for a light turning yellow
REACTION = 0.7  # [s] time before a braking request takes full effect (jerk limit, reaction)
STOP_STRIP = 2.0  # [m] length of the lane strip that ends at a stop line (BEV channel, replays)


def stop_acceleration(v: Any, distance: float) -> float:
    """Acceleration [m/s^2] that stops ``v`` with its front ``distance`` [m] short of a zone
    (``STOP_MARGIN`` before it): IDM's stop law, no harder than the constant deceleration that
    just stops in time (plus 0.5 m/s^2)."""
    d = distance - STOP_MARGIN
    speed = max(float(v.speed), 0.0)
    kinematic = -(speed**2) / (2 * max(d, 0.1))
    return float(max(idm_stop_acceleration(v, max(d, 0.05)), kinematic - 0.5, -v.MAX_BRAKE))


def required_deceleration(speed: float, distance: float, reaction: float = REACTION) -> float:
    """Constant deceleration [m/s^2] that stops a vehicle at ``speed`` [m/s] within
    ``distance`` [m] after ``reaction`` [s] at that speed (inf when it cannot)."""
    if speed <= 0.5:  # creeping: stops at once
        return 0.0
    d = distance - STOP_MARGIN - speed * reaction
    return math.inf if d <= 0.05 else speed**2 / (2 * d)


def stop_line_boxes(
    road_map: RoadMap, lines: Sequence[Mapping[LaneIndex, float]]
) -> tuple[np.ndarray, np.ndarray]:
    """The lane strips that end at stop lines, as oriented boxes.

    Args:
        road_map: the map (its lanes).
        lines: per stop line, lane -> station [m] of the line on that lane.

    Returns:
        ``(boxes, line)``: float64 ``[N, 5]`` ``(x, y, l, w, theta)``, one per lane of each line:
        the lane's full width over the ``STOP_STRIP`` metres before the station (its front edge
        is the stop line, ``theta`` the direction of travel); int64 ``[N]``: the index of each
        box's line in ``lines``.
    """
    boxes: list[list[float]] = []
    owner: list[int] = []
    for i, line in enumerate(lines):
        for idx, station in line.items():
            lane = road_map.lanes[idx].lane
            s1 = float(station)
            s0 = max(s1 - STOP_STRIP, 0.0)
            if s1 - s0 < 0.1:
                continue
            mid = 0.5 * (s0 + s1)
            p = lane.position(mid, 0.0)
            width = float(lane.width_at(mid))
            boxes.append([float(p[0]), float(p[1]), s1 - s0, width, float(lane.heading_at(mid))])
            owner.append(i)
    return (
        np.asarray(boxes, dtype=np.float64).reshape(-1, 5),
        np.asarray(owner, dtype=np.int64),
    )


class StopZones:
    """Lane stations of stop zones on one map.

    Args:
        road_map: the map (its lanes).
    """

    def __init__(self, road_map: RoadMap) -> None:
        self.map = road_map
        self.keys = list(road_map.lanes)
        lines = []
        for idx in self.keys:
            lane = road_map.lanes[idx].lane
            s = lane_stations(lane, 1.0)
            lines.append(shapely.LineString(sample_lane(lane, s, 0.0)))
        self.lines = lines
        self.tree = shapely.STRtree(lines)
        self.lengths = {idx: road_map.lanes[idx].length for idx in self.keys}

    def entries(
        self, box: np.ndarray, lanes: set[LaneIndex] | None = None
    ) -> dict[LaneIndex, float]:
        """Lane -> station [m] where the lane's centre line comes within ``VEHICLE_REACH`` of the
        zone ``box [5]`` (only ``lanes`` when given)."""
        zone = shapely.Polygon(box_corners(np.asarray(box, dtype=np.float64)))
        grown = zone.buffer(VEHICLE_REACH, join_style="mitre")
        out: dict[LaneIndex, float] = {}
        for i in self.tree.query(grown, predicate="intersects").tolist():
            idx = self.keys[i]
            if lanes is not None and idx not in lanes:
                continue
            line = self.lines[i]
            hit = line.intersection(grown)
            if hit.is_empty:
                continue
            stations = [
                line.project(shapely.Point(c))
                for part in shapely.get_parts(hit)
                for c in np.asarray(shapely.get_coordinates(part))
            ]
            out[idx] = float(min(stations))
        return out

    def chain(self, v: SceneVehicle) -> list[tuple[LaneIndex, float]]:
        """``(lane, station of its start relative to v's front bumper [m])`` along v's way:
        its lane, the next one and that one's successors."""
        idx = v.target_lane_index
        lane = self.map.network.get_lane(idx)
        s, _ = lane.local_coordinates(v.position)
        front = float(s) + v.LENGTH / 2
        out = [(idx, -front)]
        nxt = v.next_lane
        if nxt is not None:
            base = self.lengths[idx] - front
            out.append((nxt, base))
            base2 = base + self.lengths[nxt]
            out.extend((k, base2) for k in self.map.lanes[nxt].successors)
        return out

    @staticmethod
    def distance(
        chain: list[tuple[LaneIndex, float]], entries: dict[LaneIndex, float]
    ) -> float | None:
        """Distance [m] from the front bumper to the zone along ``chain`` (negative: the front
        is past the zone's entry), or None when the way does not reach it."""
        best = None
        for idx, base in chain:
            s = entries.get(idx)
            if s is None:
                continue
            d = base + s
            if best is None or d < best:
                best = d
            if d >= 0:
                break
        return best

    @staticmethod
    def lane_vehicles(vehicles: list[SceneVehicle]) -> list[SceneVehicle]:
        """The vehicles that follow lanes (not pull-outs or park-ins on their own paths)."""
        return [v for v in vehicles if not isinstance(v, PullOutVehicle)]
