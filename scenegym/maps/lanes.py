"""Lane helpers: vectorized sampling of highway-env lanes and lane metadata.

highway-env's ``lane.position(s, r)`` works on one point at a time; map building samples every
lane edge, so :func:`sample_lane` evaluates the same formulas on arrays. ``sample_lane_reference``
is the plain loop it is tested against.

The traffic asks for ``lane.local_coordinates(position)`` a few hundred thousand times per city
scene, and highway-env computes it with numpy on 2-vectors (microseconds of overhead per call).
:func:`accelerate_lanes` gives every straight, sine and circular lane of a network the same
formulas on Python floats; the class's own method stays the reference.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane

__all__ = [
    "accelerate_lanes",
    "fast_coordinates",
    "LaneIndex",
    "LaneInfo",
    "sample_lane",
    "sample_lane_reference",
    "lane_stations",
    "lane_polygon_ring",
]

LaneIndex = tuple[str, str, int]

#: Movement kinds of a lane (used for priorities and for turning statistics).
MOVEMENTS: tuple[str, ...] = ("road", "straight", "right", "left", "uturn", "ring", "entry", "exit")


@dataclasses.dataclass
class LaneInfo:
    """What the traffic needs to know about one lane beyond its highway-env geometry.

    Attributes:
        index: highway-env lane index ``(from, to, id)``.
        lane: the highway-env lane.
        movement: one of ``MOVEMENTS``; ``"road"`` for ordinary road segments.
        junction: the lane lies inside a junction (no lane changes there).
        priority: right-of-way rank; higher goes first when paths conflict.
        successors: lane indices a vehicle may continue on at the end of this lane.
        exit: the lane leaves the map (vehicles are removed at its end).
        ending: the lane ends without successor inside the map (a merge or lane drop):
            vehicles must change to a side lane before its end.
        entry: vehicles may be spawned at the start of this lane.
        long_ok: long vehicles (trucks, buses) may be placed here: a straight way on exists.
    """

    index: LaneIndex
    lane: AbstractLane
    movement: str = "road"
    junction: bool = False
    priority: int = 1
    successors: list[LaneIndex] = dataclasses.field(default_factory=list)
    exit: bool = False
    ending: bool = False
    entry: bool = False
    long_ok: bool = True

    @property
    def width(self) -> float:
        return float(self.lane.width_at(0.0))

    @property
    def length(self) -> float:
        return float(self.lane.length)


def _straight_coordinates(
    sx: float, sy: float, ux: float, uy: float, vx: float, vy: float, position: np.ndarray
) -> tuple[float, float]:
    dx = float(position[0]) - sx
    dy = float(position[1]) - sy
    return dx * ux + dy * uy, dx * vx + dy * vy


def _sine_coordinates(
    sx: float, sy: float, ux: float, uy: float, vx: float, vy: float,
    amplitude: float, pulsation: float, phase: float, position: np.ndarray,
) -> tuple[float, float]:  # fmt: skip
    dx = float(position[0]) - sx
    dy = float(position[1]) - sy
    lon = dx * ux + dy * uy
    return lon, dx * vx + dy * vy - amplitude * math.sin(pulsation * lon + phase)


def _circular_coordinates(
    cx: float, cy: float, start_phase: float, direction: float, radius: float,
    position: np.ndarray,
) -> tuple[float, float]:  # fmt: skip
    dx = float(position[0]) - cx
    dy = float(position[1]) - cy
    # highway-env's wrap_to_pi: ((x + pi) % (2 pi)) - pi.
    phi = start_phase + ((math.atan2(dy, dx) - start_phase + math.pi) % (2 * math.pi) - math.pi)
    r = math.sqrt(dx * dx + dy * dy)
    return direction * (phi - start_phase) * radius, direction * (radius - r)


def fast_coordinates(lane: AbstractLane) -> functools.partial | None:
    """``lane.local_coordinates`` of a straight, sine or circular lane as a function of the
    position on Python floats (the class's formulas), or None for other lane types."""
    kind = type(lane)
    if kind is StraightLane or kind is SineLane:
        sx, sy = (float(v) for v in lane.start)
        ux, uy = (float(v) for v in lane.direction)
        vx, vy = (float(v) for v in lane.direction_lateral)
        if kind is SineLane:
            assert isinstance(lane, SineLane)
            return functools.partial(
                _sine_coordinates, sx, sy, ux, uy, vx, vy,
                float(lane.amplitude), float(lane.pulsation), float(lane.phase),
            )  # fmt: skip
        return functools.partial(_straight_coordinates, sx, sy, ux, uy, vx, vy)
    if kind is CircularLane:
        return functools.partial(
            _circular_coordinates,
            float(lane.center[0]),
            float(lane.center[1]),
            float(lane.start_phase),
            float(lane.direction),
            float(lane.radius),
        )
    return None


def accelerate_lanes(network: Any) -> None:
    """Give each straight, sine and circular lane of a highway-env ``RoadNetwork`` a
    ``local_coordinates`` on Python floats (:func:`fast_coordinates`: same formulas, same
    results to rounding), set on the lane object; other lanes keep their own. The lanes must
    not be moved afterwards."""
    for to_dict in network.graph.values():
        for lanes in to_dict.values():
            for lane in lanes:
                fast = fast_coordinates(lane)
                if fast is not None:
                    lane.local_coordinates = fast


def lane_stations(lane: AbstractLane, step: float = 2.0) -> np.ndarray:
    """Longitudinal stations to sample a lane at: float64 ``[N]`` [m], ends included.

    Straight lanes need only their two ends; curved lanes one station every ``step`` metres
    (at least 4 per curve).
    """
    length = float(lane.length)
    if type(lane) is StraightLane:
        return np.array([0.0, length])
    n = max(4, int(np.ceil(length / step)) + 1)
    return np.linspace(0.0, length, n)


def sample_lane(lane: AbstractLane, s: np.ndarray, lateral: float | np.ndarray = 0.0) -> np.ndarray:
    """World positions of lane coordinates, vectorized.

    Args:
        lane: a StraightLane, SineLane or CircularLane (other lanes fall back to the loop).
        s: float ``[N]`` longitudinal coordinates [m].
        lateral: lateral offset(s) [m], positive to the left of the lane direction.

    Returns:
        float64 ``[N, 2]`` world positions [m].
    """
    s = np.asarray(s, dtype=np.float64)
    r = np.broadcast_to(np.asarray(lateral, dtype=np.float64), s.shape)
    if type(lane) is StraightLane:
        return (
            lane.start[None, :] + s[:, None] * lane.direction + r[:, None] * lane.direction_lateral
        )
    if type(lane) is SineLane:
        rr = r + lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        return (
            lane.start[None, :] + s[:, None] * lane.direction + rr[:, None] * lane.direction_lateral
        )
    if type(lane) is CircularLane:
        phi = lane.direction * s / lane.radius + lane.start_phase
        rad = lane.radius - r * lane.direction
        return lane.center[None, :] + rad[:, None] * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    return sample_lane_reference(lane, s, r)


def sample_lane_reference(
    lane: AbstractLane, s: np.ndarray, lateral: float | np.ndarray = 0.0
) -> np.ndarray:
    """Plain loop over ``lane.position``: the reference for :func:`sample_lane`."""
    s = np.asarray(s, dtype=np.float64)
    r = np.broadcast_to(np.asarray(lateral, dtype=np.float64), s.shape)
    return np.array([lane.position(float(a), float(b)) for a, b in zip(s, r)], dtype=np.float64)


def lane_headings(lane: AbstractLane, s: np.ndarray) -> np.ndarray:
    """Lane heading at stations ``s`` [rad], float64 ``[N]``, vectorized."""
    s = np.asarray(s, dtype=np.float64)
    if type(lane) is StraightLane:
        return np.full(s.shape, float(lane.heading))
    if type(lane) is SineLane:
        return lane.heading + np.arctan(
            lane.amplitude * lane.pulsation * np.cos(lane.pulsation * s + lane.phase)
        )
    if type(lane) is CircularLane:
        phi = lane.direction * s / lane.radius + lane.start_phase
        return phi + np.pi / 2 * lane.direction
    return np.array([lane.heading_at(float(a)) for a in s])


def lane_polygon_ring(
    lane: AbstractLane, width: float | None = None, step: float = 2.0, extend: float = 0.0
) -> np.ndarray:
    """Closed outline of a lane surface: float64 ``[2N, 2]`` (left edge forward, right edge back).

    ``extend`` lengthens the surface at both ends [m] (so that consecutive pieces overlap).
    """
    w = float(lane.width_at(0.0)) if width is None else float(width)
    s = lane_stations(lane, step)
    s = np.concatenate([[s[0] - extend], s[1:-1], [s[-1] + extend]])
    left = sample_lane(lane, s, w / 2)
    right = sample_lane(lane, s, -w / 2)
    return np.concatenate([left, right[::-1]], axis=0)
