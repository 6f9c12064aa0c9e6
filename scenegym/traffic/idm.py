"""IDM building blocks shared by the vehicles and the routing: the jam gap, the IDM braking
toward a standing obstacle (the end of a lane) and the ACC model's constant-acceleration
heuristic (M. Treiber, A. Kesting, "Traffic Flow Dynamics", Springer 2013, section 11.3.7), which
keeps IDM from braking hard when a leader appears close ahead (a cut-in, a merge) although the
kinematics need no more than a comfortable deceleration."""

from __future__ import annotations

import math
from typing import Protocol

__all__ = ["ACC_COOLNESS", "MIN_GAP", "IDMParameters", "acc_blend", "idm_stop_acceleration"]

MIN_GAP = 2.0  # [m] bumper-to-bumper jam distance
ACC_COOLNESS = 0.99  # the ACC model's coolness factor c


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


def acc_blend(
    a_idm: float,
    speed: float,
    lead_speed: float,
    lead_acc: float,
    gap: float,
    acc_max: float,
    brake: float,
) -> float:
    """The ACC model's acceleration [m/s^2] from the IDM's ``a_idm`` (Treiber and Kesting,
    eqs. 11.25-11.26).

    Args:
        a_idm: the IDM acceleration [m/s^2].
        speed, lead_speed: speeds of the vehicle and its leader [m/s].
        lead_acc: the leader's acceleration [m/s^2].
        gap: bumper-to-bumper gap [m].
        acc_max: the vehicle's maximum acceleration ``a`` [m/s^2].
        brake: its comfortable deceleration ``b`` [m/s^2] (positive).

    Where the constant-acceleration heuristic (CAH: the leader keeps its acceleration, the
    vehicle brakes just enough) needs less braking than IDM, the braking is blended toward it:
    a comfortable deceleration in situations that only look critical, IDM's where they are.
    """
    v, v_l = max(speed, 0.0), max(lead_speed, 0.0)
    s = max(gap, 0.1)
    a_l = min(lead_acc, acc_max)
    den = v_l * v_l - 2.0 * s * a_l
    if v_l * (v - v_l) <= -2.0 * s * a_l and den > 1e-9:
        a_cah = v * v * a_l / den
    else:
        a_cah = a_l - (max(v - v_l, 0.0) ** 2) / (2.0 * s)
    if a_idm >= a_cah:
        return a_idm
    c = ACC_COOLNESS
    return (1.0 - c) * a_idm + c * (a_cah + brake * math.tanh((a_idm - a_cah) / brake))
