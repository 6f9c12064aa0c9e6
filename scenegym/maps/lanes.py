"""Lane helpers: vectorized sampling of highway-env lanes and lane metadata.

highway-env's ``lane.position(s, r)`` works on one point at a time; map building samples every
lane edge, so :func:`sample_lane` evaluates the same formulas on arrays. ``sample_lane_reference``
is the plain loop it is tested against.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane

__all__ = [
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
