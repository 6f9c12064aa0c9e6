"""IDM building blocks shared by the vehicles and the routing: the jam gap and the IDM braking
toward a standing obstacle (the end of a lane)."""

from __future__ import annotations

import math
from typing import Protocol

__all__ = ["MIN_GAP", "IDMParameters", "idm_stop_acceleration"]

MIN_GAP = 2.0  # [m] bumper-to-bumper jam distance


class IDMParameters(Protocol):
    """What :func:`idm_stop_acceleration` reads of a vehicle (a highway-env ``IDMVehicle``)."""

    speed: float
    COMFORT_ACC_MAX: float
    COMFORT_ACC_MIN: float
    TIME_WANTED: float
    DELTA: float


def idm_stop_acceleration(vehicle: IDMParameters, distance: float) -> float:
    """IDM acceleration [m/s^2] of ``vehicle`` toward a standing obstacle ``distance`` [m] ahead
    of its front bumper (its desired speed is ``target_speed`` [m/s] where it has one)."""
    v = max(vehicle.speed, 0.0)
    v0 = max(getattr(vehicle, "target_speed", v), 0.1)
    ab = -vehicle.COMFORT_ACC_MAX * vehicle.COMFORT_ACC_MIN
    d_star = MIN_GAP * 0.5 + v * vehicle.TIME_WANTED * 0.5 + v * v / (2 * math.sqrt(ab))
    d = max(distance, 0.05)
    return float(vehicle.COMFORT_ACC_MAX * (1 - (v / v0) ** vehicle.DELTA - (d_star / d) ** 2))
