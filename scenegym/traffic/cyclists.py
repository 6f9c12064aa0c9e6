"""Cyclists: highway-env vehicles of class ``cyclist`` riding at the right edge of the curb lane.

A :class:`Cyclist` is a :class:`~scenegym.traffic.vehicles.SceneVehicle` (so the IDM following,
the conflict resolver, the stop zones and the lights treat it as any vehicle, and the vehicles
behind it follow it) with its own speed and lateral models: a desired speed of 3-7 m/s
(``CYCLIST_SPEED``), gentle acceleration and braking, no lane changes (it turns right or goes
straight from the curb lane, and turns left from a single-lane road), and a lane-keeping offset
that keeps its box ``EDGE_GAP`` from the right edge of its lane, with a small wobble.
"""

from __future__ import annotations

import math

import numpy as np

from scenegym.maps.lanes import LaneIndex
from scenegym.traffic.drivers import truncated_normal
from scenegym.traffic.vehicles import SceneVehicle

__all__ = ["CYCLIST_SPEED", "EDGE_GAP", "Cyclist", "cyclist_speed"]

CYCLIST_SPEED = (3.0, 7.0)  # [m/s] range of desired speeds (urban cycling, mean about 5 m/s)
EDGE_GAP = 0.35  # [m] between the box and the right edge of the lane
WOBBLE = 0.08  # [m] amplitude of the lateral wobble


def cyclist_speed(rng: np.random.Generator) -> float:
    """A cyclist's desired speed [m/s]: normal around 5 m/s, truncated to ``CYCLIST_SPEED``."""
    return truncated_normal(rng, 5.0, 1.0, *CYCLIST_SPEED)


class Cyclist(SceneVehicle):
    """A cyclist on the road (see the module docstring)."""

    MAX_BRAKE = 5.0  # [m/s^2] a bicycle's emergency braking
    COMFORT_BRAKE = 2.0

    def set_cyclist(self, rng: np.random.Generator) -> None:
        """Cyclist parameters: desired speed, soft IDM gains, no drift process."""
        self.target_speed = cyclist_speed(rng)
        self.COMFORT_ACC_MAX = float(rng.uniform(0.6, 1.0))
        self.COMFORT_ACC_MIN = -float(rng.uniform(1.5, 2.0))
        self.TIME_WANTED = float(rng.uniform(1.0, 1.5))
        self.min_gap = 1.5
        self.drift_std = 0.0
        self.drift = 0.0
        self.drift_u = 0.0
        self.drift_bias = 0.0
        self.phase = float(rng.uniform(0.0, 2 * math.pi))
        self.clock = 0.0

    def keep_offset(self, idx: LaneIndex) -> float:
        """At the right edge of lane ``idx`` (the centre line inside junctions)."""
        lane = self.road.network.get_lane(idx)
        info = self.router.lane_info(idx) if self.router is not None else None
        if info is not None and info.junction:
            return 0.0
        half = float(lane.width_at(0.0)) / 2
        wobble = WOBBLE * math.sin(0.9 * getattr(self, "clock", 0.0) + getattr(self, "phase", 0.0))
        return -(half - self.WIDTH / 2 - EDGE_GAP) + wobble

    def change_lane_policy(self) -> None:
        """Cyclists keep their lane (a change already under way finishes)."""
        if self.lane_index != self.target_lane_index:
            super().change_lane_policy()

    def step(self, dt: float) -> None:
        self.clock = getattr(self, "clock", 0.0) + dt
        super().step(dt)
