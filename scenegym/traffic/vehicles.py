"""highway-env vehicles and road with the behaviour a scene needs.

- :class:`SceneRoad` is a highway-env ``Road`` (``neighbour_vehicles_connected_lanes=True``)
  whose ``neighbour_vehicles`` runs the on-lane tests vectorized and cached per tick, on the
  lanes that continue the searched one (``continuous_lanes``; with it off, the same answer as
  highway-env's loop over all vehicles, see ``neighbour_vehicles_reference``),
  and whose ``step`` leaves collision handling to the traffic simulation (which prevents them).
- :class:`SceneVehicle` is an ``IDMVehicle`` (IDM + MOBIL) with a per-instance size, a lane-level
  route (asked of a :class:`~scenegym.traffic.routing.RouteProvider`), yielding to conflicting
  traffic, forced merges at ending lanes, anticipation of slower lanes ahead (turns), and
  human-like control (per-driver parameters, planned lane changes, a drifting offset in the
  lane, a rate-limited acceleration; see the class).
- :class:`PullOutVehicle` leaves a roadside parking slot along a smooth path into the curb lane,
  then hands over to a ``SceneVehicle``; :class:`ParkInVehicle` drives the other way, from the
  lane into a free slot, and is then parked by the simulation.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane, CircularLane, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from scenegym.geometry import wrap_angle
from scenegym.maps.lanes import LaneIndex
from scenegym.traffic.idm import MIN_GAP, acc_blend, idm_stop_acceleration
from scenegym.traffic.lane_table import LaneTable
from scenegym.traffic.routing import RouteProvider

#: Rear axle behind the box centre, as a fraction of the length, by class (car: wheelbase about
#: 2.55 m of 4.5 m with equal overhangs; a 12 m bus has a wheelbase of about 6 m and a 3.3 m
#: rear overhang, a rigid truck about 5.5 m and 2.5 m).
REAR_AXLE = {"car": 0.28, "suv": 0.28, "truck": 0.25, "bus": 0.22}

__all__ = [
    "REAR_AXLE",
    "LaneChangePlan",
    "SceneRoad",
    "SceneVehicle",
    "PullOutVehicle",
    "ParkInVehicle",
    "bezier_points",
    "lane_hits",
    "idm_stop_acceleration",
]


def lane_hits(lane: AbstractLane, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which positions ``pos [N, 2]`` ``lane.on_lane(p, margin=1)`` accepts, and their
    longitudinal coordinates: ``(indices [M], lon [M])``.

    A plain loop over the lane's own ``local_coordinates`` and ``width_at``: the reference of
    :class:`~scenegym.traffic.lane_table.LaneTable` (all straight, sine and circular lanes at
    once) and the path of the lane types that table does not hold.
    """
    if len(pos) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    coords = np.array([lane.local_coordinates(p) for p in pos], dtype=np.float64)
    lon, lat = coords[:, 0], coords[:, 1]
    width = np.array([lane.width_at(x) for x in lon])
    ext = lane.VEHICLE_LENGTH
    ok = (np.abs(lat) <= width / 2 + 1.0) & (lon >= -ext) & (lon < lane.length + ext)
    idx = np.flatnonzero(ok)
    return idx, lon[idx]


class SceneRoad(Road):
    """A highway-env road with a spatially pruned ``neighbour_vehicles`` (on the lanes that
    continue the searched one, see ``continuous_lanes``)."""

    CONTINUITY_TOL = 0.5  # [m] a lane continues another when it starts this close to its end

    def __init__(self, network: RoadNetwork, np_random: np.random.Generator, **kw: Any) -> None:
        super().__init__(
            network=network,
            vehicles=[],
            np_random=np_random,
            neighbour_vehicles_connected_lanes=True,
            **kw,
        )
        self._prev: dict[str, list] = {}
        for to_dict in network.graph.values():
            for to, lanes in to_dict.items():
                self._prev.setdefault(to, []).append(lanes)
        self._positions = np.zeros((0, 2))
        #: search only the lanes continuing this one (highway-env's connected-lane search
        #: takes lane ``id`` of every road after the lane's end node: at a junction, the
        #: connectors of the other approach lanes too, whose vehicles become phantom leaders)
        self.continuous_lanes = True
        self._offsets: dict[LaneIndex, tuple[AbstractLane, list[tuple[AbstractLane, float]]]] = {}
        self._hits: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._cands: dict[LaneIndex, list[tuple[int, float]]] = {}
        #: every straight and circular lane's on-lane tests at once (updated lazily per tick)
        self._table = LaneTable(network)
        self._table_fresh = False
        #: ``SceneVehicle.candidate_lanes`` by (target lane, lane, next lane)
        self.candidate_cache: dict[tuple, list[LaneIndex]] = {}

    def refresh(self) -> None:
        """Cache the vehicles' positions; call whenever vehicles moved, came or went."""
        self._positions = (
            np.array([v.position for v in self.vehicles]) if self.vehicles else np.zeros((0, 2))
        )
        self._hits = {}
        self._cands = {}
        self._table_fresh = False

    def _lane_hits(self, lane: AbstractLane) -> tuple[np.ndarray, np.ndarray]:
        key = id(lane)
        hit = self._hits.get(key)
        if hit is None:
            if not self._table_fresh:
                self._table.update(self._positions)
                self._table_fresh = True
            hit = self._table.hits(lane)
            if hit is None:
                hit = lane_hits(lane, self._positions)
            self._hits[key] = hit
        return hit

    def _lanes_offsets(
        self, lane_index: LaneIndex
    ) -> tuple[AbstractLane, list[tuple[AbstractLane, float]]]:
        """The lane of ``lane_index`` and the lanes searched for its neighbours with their
        longitudinal offsets (cached: the network does not change)."""
        hit = self._offsets.get(lane_index)
        if hit is None:
            hit = self._offsets[lane_index] = self._lanes_offsets_uncached(lane_index)
        return hit

    def _lanes_offsets_uncached(
        self, lane_index: LaneIndex
    ) -> tuple[AbstractLane, list[tuple[AbstractLane, float]]]:
        lane = self.network.get_lane(lane_index)
        lanes_offsets: list[tuple[AbstractLane, float]] = [(lane, 0)]
        _from, _to, _id = lane_index
        if self.continuous_lanes:
            # The lanes that start where this one ends and end where it starts.
            end, start = lane.position(lane.length, 0.0), lane.position(0.0, 0.0)
            tol = self.CONTINUITY_TOL
            for next_lanes in self.network.graph.get(_to, {}).values():
                for ln in next_lanes:
                    if np.linalg.norm(ln.position(0.0, 0.0) - end) < tol:
                        lanes_offsets.append((ln, lane.length))
            for prev_lanes in self._prev.get(_from, []):
                for ln in prev_lanes:
                    if np.linalg.norm(ln.position(ln.length, 0.0) - start) < tol:
                        lanes_offsets.append((ln, -ln.length))
            return lane, lanes_offsets
        for next_lanes in self.network.graph.get(_to, {}).values():
            if _id < len(next_lanes):
                lanes_offsets.append((next_lanes[_id], lane.length))
            elif next_lanes:
                lanes_offsets.append((next_lanes[0], lane.length))
        for prev_lanes in self._prev.get(_from, []):
            if _id < len(prev_lanes):
                prev_lane = prev_lanes[_id]
            elif prev_lanes:
                prev_lane = prev_lanes[0]
            else:
                continue
            lanes_offsets.append((prev_lane, -prev_lane.length))
        return lane, lanes_offsets

    def _candidates(
        self, lane_index: LaneIndex, lanes_offsets: list[tuple[AbstractLane, float]]
    ) -> list[tuple[int, float]]:
        """``(vehicle index, station on lane_index's frame)`` of the vehicles on the searched
        lanes, by index; cached until the next ``refresh``."""
        hit = self._cands.get(lane_index)
        if hit is None:
            # Each vehicle counts on the first searched lane that holds it (as in highway-env).
            first: dict[int, float] = {}
            for search_lane, offset in lanes_offsets:
                idx, lon = self._lane_hits(search_lane)
                for i, s_v in zip(idx.tolist(), lon.tolist()):
                    if i not in first:
                        first[i] = s_v + offset
            hit = self._cands[lane_index] = sorted(first.items())
        return hit

    def neighbour_vehicles(
        self, vehicle: Any, lane_index: LaneIndex | None = None
    ) -> tuple[Any, Any]:
        """Preceding and following vehicles of ``vehicle`` on ``lane_index`` (or its lane).

        Same result as highway-env's ``Road.neighbour_vehicles`` with connected lanes; the
        on-lane tests of all vehicles run vectorized, once per lane and tick (cached until the
        next ``refresh``).
        """
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane, lanes_offsets = self._lanes_offsets(lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        s_front = s_rear = None
        v_front = v_rear = None
        if len(self._positions) != len(self.vehicles):
            self.refresh()
        vehicles = self.vehicles
        for i, s_v in self._candidates(lane_index, lanes_offsets):
            v = vehicles[i]
            if v is vehicle:
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front = s_v
                v_front = v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear = s_v
                v_rear = v
        for v in self.objects:
            if v is vehicle or isinstance(v, Landmark):
                continue
            for search_lane, offset in lanes_offsets:
                s_v, lat_v = search_lane.local_coordinates(v.position)
                if not search_lane.on_lane(v.position, s_v, lat_v, margin=1):
                    continue
                s_v += offset
                if s <= s_v and (s_front is None or s_v <= s_front):
                    s_front = s_v
                    v_front = v
                if s_v < s and (s_rear is None or s_v > s_rear):
                    s_rear = s_v
                    v_rear = v
                break
        return v_front, v_rear

    def neighbour_vehicles_reference(
        self, vehicle: Any, lane_index: LaneIndex | None = None
    ) -> tuple[Any, Any]:
        """highway-env's own implementation (the reference for the pruned one)."""
        return Road.neighbour_vehicles(self, vehicle, lane_index)

    def step(self, dt: float) -> None:
        """Step the vehicles' dynamics (collisions are prevented by the simulation)."""
        for vehicle in self.vehicles:
            vehicle.step(dt)
        self.refresh()


@dataclasses.dataclass
class LaneChangePlan:
    """The lateral profile of one lane change over the distance travelled: a quintic from
    ``y0`` to the lane-keeping offset over ``length`` metres (zero lateral slope and curvature
    at both ends), so that its heading does not grow when the vehicle slows down.

    Attributes:
        y0: lateral coordinate in the target lane at the start [m].
        length: planned length along the road [m].
        s: distance travelled since the start [m].
    """

    y0: float
    length: float
    s: float = 0.0

    def profile(self, s: np.ndarray | float, y1: float) -> tuple[np.ndarray, np.ndarray]:
        """Lateral coordinate [m] and lateral slope ``dy/ds`` at distances ``s`` [m] since the
        start, toward the end offset ``y1`` [m]."""
        tau = np.clip(np.asarray(s, dtype=np.float64) / self.length, 0.0, 1.0)
        q = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        dq = 30.0 * tau**2 * (1.0 - tau) ** 2 / self.length
        return self.y0 + (y1 - self.y0) * q, (y1 - self.y0) * dq

    def curvature(self, s: float, y1: float) -> float:
        """Second derivative ``d2y/ds2`` [1/m] of the profile at distance ``s`` [m] since the
        start, toward the end offset ``y1`` [m] (zero outside the plan)."""
        tau = s / self.length
        if not 0.0 < tau < 1.0:
            return 0.0
        return (y1 - self.y0) * 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / self.length**2


class SceneVehicle(IDMVehicle):
    """An IDM/MOBIL vehicle of a scene (see the module docstring).

    Human-like control on top of highway-env's IDM/MOBIL decisions:

    - lateral: a planned quintic lateral profile per lane change (:class:`LaneChangePlan`, over
      the distance travelled: heading at most ``LC_HEADING``, lateral speed at most
      ``lat_speed``, ``LC_MIN`` to ``LC_MAX`` s at the start speed), a slowly drifting offset in
      the lane (an Ornstein-Uhlenbeck process, low-pass filtered, softly kept inside the lane),
      tracked by a lateral-position / heading cascade with lane-curvature feed-forward; a
      kinematic bicycle with the rear axle ``rear_axle`` behind the centre (``REAR_AXLE`` of the
      length by class: cars about 0.28, trucks and buses, with their long rear overhangs, less;
      the wheelbase twice that);
    - longitudinal: per-driver IDM parameters (``set_driver``) in the ACC model (IDM blended
      with the constant-acceleration heuristic, ``acc_blend``: no hard braking for leaders that
      cut in close ahead at their speed), the command rate-limited
      (``JERK_UP``, ``JERK_DOWN``) except in emergencies (a request harder than
      ``COMFORT_BRAKE``), braking released quickly; an optional ``approach`` slows the vehicle
      to the start of a parking manoeuvre.
    """

    ACC_MODEL = True  # IDM blended with the constant-acceleration heuristic (``acc_blend``)
    MAX_BRAKE = 8.0  # [m/s^2] emergency braking used when yielding
    COMFORT_BRAKE = 3.0  # [m/s^2] braking harder than this is an emergency (no jerk limit)
    JERK_UP = 2.5  # [m/s^3] rate limit of a rising acceleration command
    JERK_DOWN = 4.5  # [m/s^3] rate limit of a falling one (outside emergencies)
    LANE_CHANGE_DELAY = 1.0
    TAU_LAT = 1.2  # [s] lateral errors are corrected over this time's travel ...
    LOOKAHEAD = 8.0  # [m] ... or over this distance at least
    TAU_YAW = 0.45  # [s] heading time constant
    LC_MIN, LC_MAX = 3.2, 10.0  # [s] shortest and longest lane changes at the start speed
    LC_HEADING = math.radians(6.0)  # [rad] planned heading deviation of a lane change
    LC_ACCEL_TIME = 2.5  # [s] acceleration anticipated before a lane change's peak lateral speed
    DRIFT_TAU = 6.0  # [s] correlation time of the offset process
    DRIFT_FILTER = 3.0  # [s] its low-pass filter
    LANE_EDGE = 0.2  # [m] the box keeps this far inside its lane
    ZIPPER_RANGE = 60.0  # [m] a merger this far ahead on an ending side lane is let in ...
    ZIPPER_ZONE = 50.0  # [m] ... when it is this close to its lane's end
    ZIPPER_TIME = 4.0  # [s] a leader that began merging this recently was the last let in

    lane_index: LaneIndex
    target_lane_index: LaneIndex
    speed: float
    timer: float

    def __init__(
        self,
        road: Road,
        position: np.ndarray,
        heading: float = 0.0,
        speed: float = 0.0,
        target_lane_index: LaneIndex | None = None,
        **kw: Any,
    ) -> None:
        self.router: RouteProvider | None = None
        self.next_lane: LaneIndex | None = None
        self.min_gap = MIN_GAP
        self.lat_speed = 1.1
        self.lc_cooldown = 8.0
        self.since_lane_change = math.inf
        self.since_drop_merge = math.inf  # [s] since it began a merge off an ending lane
        self.zipper_for = -1  # actor id of the merging vehicle it lets in, -1: none
        self.lane_change: LaneChangePlan | None = None
        self._ref_lane: LaneIndex | None = None
        self.acc_prev = 0.0
        self.drift = 0.0
        self.drift_u = 0.0
        self.drift_std = 0.0
        self.drift_bias = 0.0
        self._noise = np.zeros(0)
        self._noise_i = 0
        self.drift_rng: np.random.Generator | None = None
        self._margins: dict[LaneIndex, float] = {}
        self.approach: tuple[LaneIndex, float, float] | None = None
        # highway-env looks up the closest lane of every new vehicle (a loop over all lanes);
        # a plain scene vehicle is put on its target lane (the simulation attaches it there).
        plain = target_lane_index is not None and type(self) is SceneVehicle and road is not None
        start_lane = target_lane_index
        super().__init__(
            None if plain else road,
            position,
            heading,
            speed,
            target_lane_index=target_lane_index,
            **kw,
        )
        if plain and start_lane is not None:
            self.road = road
            self.lane_index = start_lane
            self.lane = road.network.get_lane(start_lane)
        self.actor_id = -1
        self.actor_class = "car"
        self.rear_axle = REAR_AXLE["car"] * self.LENGTH
        self.height = 1.5
        self.is_ego = False
        self.movement: str | None = None  # planned movement at the next junction
        self.ring_exit: LaneIndex | None = None  # planned exit of the roundabout it is in
        self.yield_acc: float | None = None
        self.stuck_time = 0.0

    def set_size(self, length: float, width: float) -> None:
        """Per-instance ``LENGTH``/``WIDTH`` [m] and the derived ``diagonal``."""
        self.LENGTH = float(length)
        self.WIDTH = float(width)
        self.rear_axle = REAR_AXLE.get(self.actor_class, REAR_AXLE["car"]) * self.LENGTH
        self.diagonal = math.hypot(self.LENGTH, self.WIDTH)
        self._margins = {}

    def set_driver(self, driver: Any, rng: np.random.Generator) -> None:
        """Take the IDM/MOBIL and lateral parameters of a ``DriverProfile``; ``rng`` seeds the
        vehicle's own offset process (drawn once here)."""
        self.TIME_WANTED = driver.time_headway
        self.min_gap = driver.min_gap
        self.COMFORT_ACC_MAX = driver.acc
        self.COMFORT_ACC_MIN = -driver.brake
        self.DELTA = driver.delta
        self.POLITENESS = driver.politeness
        self.LANE_CHANGE_MIN_ACC_GAIN = driver.lc_threshold
        self.lc_cooldown = driver.lc_cooldown
        self.lat_speed = driver.lat_speed
        self.drift_std = driver.offset_std
        self.drift_bias = driver.offset_bias
        self.drift_rng = np.random.default_rng(int(rng.integers(2**63)))
        z = self.drift_rng.standard_normal(2)
        self.drift_u = self.drift_std * float(z[0])
        keep = math.sqrt(self.DRIFT_TAU / (self.DRIFT_TAU + self.DRIFT_FILTER))
        self.drift = self.drift_std * keep * float(z[1])
        self.timer = float(self.drift_rng.uniform(0.0, self.LANE_CHANGE_DELAY))

    def lane_margin(self, idx: LaneIndex) -> float:
        """How far [m] the centre may leave the centre line of lane ``idx`` with the box
        inside the lane (less inside junctions and on tight curves)."""
        m = self._margins.get(idx)
        if m is None:
            lane = self.road.network.get_lane(idx)
            m = (float(lane.width_at(0.0)) - self.WIDTH) / 2 - self.LANE_EDGE
            if isinstance(lane, CircularLane):
                m -= self.LENGTH**2 / (8.0 * lane.radius)
            info = self.router.lane_info(idx) if self.router is not None else None
            if info is not None and info.junction:
                m = min(m, 0.15)
            m = max(m, 0.0)
            self._margins[idx] = m
        return m

    def keep_offset(self, idx: LaneIndex) -> float:
        """The lane-keeping offset [m] in lane ``idx`` now: the drift, softly saturated."""
        m = self.lane_margin(idx)
        if m <= 0.0:
            return 0.0
        return m * math.tanh((self.drift + self.drift_bias) / m)

    def _drift_step(self, dt: float) -> None:
        if self.drift_rng is None or self.drift_std <= 0.0:
            return
        if self._noise_i >= len(self._noise):
            self._noise = self.drift_rng.standard_normal(64)
            self._noise_i = 0
        xi = float(self._noise[self._noise_i])
        self._noise_i += 1
        a = math.exp(-dt / self.DRIFT_TAU)
        self.drift_u = a * self.drift_u + self.drift_std * math.sqrt(1.0 - a * a) * xi
        self.drift += (self.drift_u - self.drift) * dt / self.DRIFT_FILTER

    def _plan_lane_change(self, lane: AbstractLane, s: float, y: float, idx: LaneIndex) -> None:
        """Plan the lateral profile from lateral coordinate ``y`` [m] (in the new target lane
        ``idx``, at station ``s`` [m]) to its lane-keeping offset."""
        dy = abs(self.keep_offset(idx) - y)
        v = max(self.speed, 1.0)
        length = max(
            1.875 * dy / math.tan(self.LC_HEADING),
            1.875 * dy * self._lc_peak_speed(v) / self.lat_speed,
            self.LC_MIN * v,
        )
        length = min(length, self.LC_MAX * v)
        # Merges from an ending lane finish before its end.
        cur = self.road.network.get_lane(self.lane_index)
        info = self.router.lane_info(self.lane_index) if self.router is not None else None
        if info is not None and info.ending:
            left = cur.length - cur.local_coordinates(self.position)[0] - self.LENGTH / 2
            length = min(length, max(2.0 * v, 0.8 * left))
            self.since_drop_merge = 0.0
        self.lane_change = LaneChangePlan(y0=float(y), length=float(max(length, 5.0)))

    def _lc_peak_speed(self, v: float) -> float:
        """The speed [m/s] expected at the middle of a lane change started at ``v``: a vehicle
        below its desired speed (merging from an acceleration lane) gains up to
        ``LC_ACCEL_TIME`` s of comfortable acceleration, so its lateral speed, planned over
        the distance, stays under ``lat_speed`` when it arrives there faster."""
        target = float(getattr(self, "target_speed", v))
        limit = self.lane.speed_limit if self.lane is not None else None
        if limit is not None:
            target = min(target, float(limit))
        return max(v, min(target, v + self.LC_ACCEL_TIME * self.COMFORT_ACC_MAX))

    def lateral_reference(self, idx: LaneIndex) -> tuple[float, float]:
        """Reference lateral coordinate [m] and slope ``dy/ds`` in target lane ``idx``."""
        y1 = self.keep_offset(idx)
        plan = self.lane_change
        if plan is None:
            return y1, 0.0
        y, slope = plan.profile(plan.s, y1)
        return float(y), float(slope)

    def predicted_lateral(self, ahead: np.ndarray) -> np.ndarray | None:
        """Lateral coordinates [m] in the target lane after ``ahead`` [m] more travel, float64
        ``[K]`` (None: no plan, the vehicle keeps its offset)."""
        plan = self.lane_change
        if plan is None:
            return None
        y, _ = plan.profile(plan.s + ahead, self.keep_offset(self.target_lane_index))
        return y

    def steering_control(self, target_lane_index: LaneIndex) -> float:
        """Steering angle [rad] that tracks the lateral reference in ``target_lane_index``:
        lateral position -> lateral speed -> heading -> yaw rate (plus the lane curvature's)
        -> steering of the kinematic bicycle of :meth:`step`."""
        lane = self.road.network.get_lane(target_lane_index)
        s, y = lane.local_coordinates(self.position)
        prev = self._ref_lane
        if prev is not None and target_lane_index != prev and target_lane_index[:2] == prev[:2]:
            self._plan_lane_change(lane, s, y, target_lane_index)
        self._ref_lane = target_lane_index
        y_ref, slope = self.lateral_reference(target_lane_index)
        v = max(self.speed, 0.5)
        # The plan's own heading rate, fed forward so the heading does not lag the profile
        # by TAU_YAW (which made the lateral speed overshoot the plan's by 10-25%).
        plan = self.lane_change
        plan_rate = 0.0
        if plan is not None:
            y1 = self.keep_offset(target_lane_index)
            plan_rate = v * plan.curvature(plan.s, y1) / (1.0 + slope * slope)
        slope += (y_ref - y) / max(self.TAU_LAT * v, self.LOOKAHEAD)
        heading_cmd = math.atan(max(-0.7, min(0.7, slope)))
        lane_heading = lane.heading_at(s)
        if type(lane) is StraightLane:
            curvature = 0.0
        elif type(lane) is CircularLane:
            curvature = lane.direction / lane.radius
        else:
            curvature = utils.wrap_to_pi(lane.heading_at(s + 1.0) - lane.heading_at(s - 1.0)) / 2
        rate = (
            v * curvature
            + plan_rate
            + utils.wrap_to_pi(lane_heading + heading_cmd - self.heading) / self.TAU_YAW
        )
        lr = self.rear_axle
        beta = math.asin(max(-0.9, min(0.9, rate * lr / v)))
        m = self.MAX_STEERING_ANGLE
        return float(min(max(math.atan(2 * math.tan(beta)), -m), m))

    def candidate_lanes(self) -> list[LaneIndex]:
        """Lanes the vehicle can be on after one step: its target and current lanes, their
        neighbours on the same road, and the planned next lane."""
        key = (self.target_lane_index, self.lane_index, self.next_lane)
        cache = getattr(self.road, "candidate_cache", None)
        if cache is not None:
            hit = cache.get(key)
            if hit is None:
                hit = cache[key] = self._candidate_lanes()
            return hit
        return self._candidate_lanes()

    def _candidate_lanes(self) -> list[LaneIndex]:
        net = self.road.network
        out: list[LaneIndex] = []
        for idx in (self.target_lane_index, self.lane_index):
            if idx is None:
                continue
            for c in [idx, *net.side_lanes(idx)]:
                if c not in out:
                    out.append(c)
        if self.next_lane is not None and self.next_lane not in out:
            out.append(self.next_lane)
        return out

    def on_state_update(self) -> None:
        if self.road is None:
            return
        if self.router is None or self.lane_index is None:
            super().on_state_update()
            return
        net = self.road.network
        best, best_d = None, math.inf
        for idx in self.candidate_lanes():
            d = net.get_lane(idx).distance_with_heading(self.position, self.heading)
            if d < best_d:
                best, best_d = idx, d
        assert best is not None
        self.lane_index = best
        self.lane = net.get_lane(best)

    def set_target(self, idx: LaneIndex) -> None:
        self.target_lane_index = idx
        self.next_lane = self.router.choose_next(self, idx) if self.router else None

    def follow_road(self) -> None:
        lane = self.road.network.get_lane(self.target_lane_index)
        if lane.after_end(self.position) and self.next_lane is not None:
            self.set_target(self.next_lane)

    def change_lane_policy(self) -> None:
        if self.lane_index != self.target_lane_index:
            super().change_lane_policy()
            if self.lane_index == self.target_lane_index or self.next_lane is None:
                self.set_target(self.target_lane_index)
            return
        if self.lane_change is not None:
            return  # still settling into the new lane
        if not utils.do_every(self.LANE_CHANGE_DELAY, self.timer):
            return
        self.timer = 0
        router = self.router
        if router is None:
            return
        info = router.lane_info(self.lane_index)
        if info.junction:
            return
        lane = info.lane
        s, _ = lane.local_coordinates(self.position)
        remaining = lane.length - s
        wanted = router.wanted_lanes(self)
        for side in self.road.network.side_lanes(self.lane_index):
            if not self.road.network.get_lane(side).is_reachable_from(self.position):
                continue
            if wanted is not None:
                # Mandatory: move toward the lanes that lead where the vehicle goes.
                if self.lane_index[2] in wanted:
                    continue
                target = min(wanted, key=lambda j: abs(j - self.lane_index[2]))
                if np.sign(side[2] - self.lane_index[2]) != np.sign(target - self.lane_index[2]):
                    continue
                if self.safe_lane_change(side):
                    self.set_target(side)
                    return
                continue
            if remaining < 25.0 or np.abs(self.speed) < 1 or not router.lane_changes:
                continue
            if self.since_lane_change < self.lc_cooldown:
                continue
            if router.keeps_route(self, side) and self.mobil(side) and self.safe_lane_change(side):
                self.set_target(side)
                return

    def zipper_acceleration(self) -> float:
        """Courtesy at a lane drop [m/s^2] (``inf``: none): the first vehicle behind one that
        waits to merge from an ending side lane near its end lets it in (follows it), unless
        its own leader has just merged from there (one by one: a zipper) or letting it in
        would take more than comfortable braking."""
        self.zipper_for = -1
        router = self.router
        if router is None or self.lane_index != self.target_lane_index:
            return math.inf
        info = router.lane_info(self.lane_index)
        if info.junction or info.ending:
            return math.inf
        best = math.inf
        for side in self.road.network.side_lanes(self.lane_index):
            if not router.lane_info(side).ending:
                continue
            merger, _ = self.road.neighbour_vehicles(self, side)
            if not isinstance(merger, SceneVehicle) or merger.lane_index != side:
                continue
            lane = self.road.network.get_lane(side)
            s_m = lane.local_coordinates(merger.position)[0]
            ahead = s_m - lane.local_coordinates(self.position)[0]
            if not 0.0 < ahead < self.ZIPPER_RANGE or lane.length - s_m > self.ZIPPER_ZONE:
                continue
            front, _ = self.road.neighbour_vehicles(self, self.lane_index)
            if front is not None:
                if self.lane_distance_to(front) < ahead:
                    continue  # someone else is behind the merger's way in
                if getattr(front, "since_drop_merge", math.inf) < self.ZIPPER_TIME:
                    continue  # my leader has just merged: the next one goes after me
            acc = float(self.acceleration(ego_vehicle=self, front_vehicle=merger))
            if acc >= -self.COMFORT_BRAKE and acc < best:
                best = acc
                self.zipper_for = merger.actor_id
        return best

    def drop_behind_acceleration(self) -> float:
        """On an ending lane, waiting to merge [m/s^2] (``inf``: nothing to do):
        a vehicle alongside on the lane to merge into (closer than the merge's clearance) is
        let go ahead at a comfortable deceleration, so that the two do not race to the lane's
        end side by side and the gap behind it opens while there is room to merge gently; and
        the speed is matched to the leader on that lane, behind which it will merge."""
        router = self.router
        if router is None or self.lane_index != self.target_lane_index:
            return math.inf
        info = router.lane_info(self.lane_index)
        if not info.ending:
            return math.inf
        lane = self.road.network.get_lane(self.lane_index)
        s_self = lane.local_coordinates(self.position)[0]
        wanted = router.wanted_lanes(self)
        if not wanted:
            return math.inf
        best = math.inf
        for side in self.road.network.side_lanes(self.lane_index):
            if side[2] not in wanted:
                continue
            front, rear = self.road.neighbour_vehicles(self, side)
            for other in (front, rear):
                if other is None or getattr(other, "zipper_for", -1) == self.actor_id:
                    continue
                gap = abs(lane.local_coordinates(other.position)[0] - s_self)
                if gap < (self.LENGTH + other.LENGTH) / 2 + self.min_gap and other.speed > 0.5:
                    return -0.5 * self.COMFORT_BRAKE
            if front is not None:
                # Fall in behind the leader of the lane to merge into (the gap it will take).
                acc = float(self.acceleration(ego_vehicle=self, front_vehicle=front))
                best = min(best, max(acc, -self.COMFORT_BRAKE))
        return best

    def safe_lane_change(self, lane_index: LaneIndex) -> bool:
        """MOBIL's safety criterion plus clearance alongside on the target lane (behind: the
        smaller of the two vehicles' jam gaps when the follower is letting this one in; a
        forced merge off an ending lane may impose up to ``COMFORT_BRAKE`` on the follower)."""
        front, rear = self.road.neighbour_vehicles(self, lane_index)
        lane = self.road.network.get_lane(lane_index)
        s_self = lane.local_coordinates(self.position)[0]
        for other, sign in ((front, 1), (rear, -1)):
            if other is None:
                continue
            gap = sign * (lane.local_coordinates(other.position)[0] - s_self)
            jam = self.min_gap
            if sign < 0 and getattr(other, "zipper_for", -1) == self.actor_id:
                jam = min(jam, other.min_gap)
            need = (self.LENGTH + other.LENGTH) / 2 + jam
            if gap < need:
                return False
        # A forced merge off an ending lane may ask the follower for comfortable braking.
        router = self.router
        forced = router is not None and router.lane_info(self.lane_index).ending
        imposed = self.COMFORT_BRAKE if forced else self.LANE_CHANGE_MAX_BRAKING_IMPOSED
        if rear is not None and isinstance(rear, IDMVehicle):
            pred = rear.acceleration(ego_vehicle=rear, front_vehicle=self)
            if pred < -imposed:
                return False
        if front is not None:
            if (
                self.acceleration(ego_vehicle=self, front_vehicle=front)
                < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED
            ):
                return False
        return True

    def desired_gap(
        self, ego_vehicle: Any, front_vehicle: Any = None, projected: bool = True
    ) -> float:
        """IDM desired centre distance: jam gap plus both half lengths (per-instance sizes),
        with the parameters of ``ego_vehicle`` where it has them."""
        d0 = (
            getattr(ego_vehicle, "min_gap", MIN_GAP)
            + (ego_vehicle.LENGTH + front_vehicle.LENGTH) / 2
        )
        tau = getattr(ego_vehicle, "TIME_WANTED", self.TIME_WANTED)
        ab = -getattr(ego_vehicle, "COMFORT_ACC_MAX", self.COMFORT_ACC_MAX) * getattr(
            ego_vehicle, "COMFORT_ACC_MIN", self.COMFORT_ACC_MIN
        )
        dv = (
            np.dot(ego_vehicle.velocity - front_vehicle.velocity, ego_vehicle.direction)
            if projected
            else ego_vehicle.speed - front_vehicle.speed
        )
        return d0 + ego_vehicle.speed * tau + ego_vehicle.speed * dv / (2 * np.sqrt(ab))

    def acceleration(
        self, ego_vehicle: Any, front_vehicle: Any = None, rear_vehicle: Any = None
    ) -> float:
        """highway-env's IDM acceleration (the same arithmetic, without numpy scalar calls),
        blended toward the constant-acceleration heuristic (the ACC model, ``acc_blend``)
        behind a leader when ``ACC_MODEL``."""
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        target = getattr(ego_vehicle, "target_speed", 0)
        lane = ego_vehicle.lane
        if lane and lane.speed_limit is not None:
            target = min(max(target, 0), lane.speed_limit)
        acc = self.COMFORT_ACC_MAX * (
            1 - np.power(max(ego_vehicle.speed, 0) / abs(utils.not_zero(target)), self.DELTA)
        )
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            g = self.desired_gap(ego_vehicle, front_vehicle) / utils.not_zero(d)
            acc -= self.COMFORT_ACC_MAX * (g * g)
            if self.ACC_MODEL:
                gap = d - (ego_vehicle.LENGTH + front_vehicle.LENGTH) / 2
                acc = acc_blend(
                    float(acc),
                    ego_vehicle.speed,
                    front_vehicle.speed,
                    float(getattr(front_vehicle, "acc_prev", 0.0)),
                    gap,
                    self.COMFORT_ACC_MAX,
                    -self.COMFORT_ACC_MIN,
                )
        return acc

    def _idm_act(self) -> None:
        """highway-env's ``IDMVehicle.act`` (MOBIL, steering, IDM on the current and the target
        lane), with scalar clipping."""
        action: dict[str, float] = {}
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        m = self.MAX_STEERING_ANGLE
        action["steering"] = min(max(self.steering_control(self.target_lane_index), -m), m)
        front, rear = self.road.neighbour_vehicles(self, self.lane_index)
        acc = self.acceleration(ego_vehicle=self, front_vehicle=front, rear_vehicle=rear)
        if self.lane_index != self.target_lane_index:
            front, rear = self.road.neighbour_vehicles(self, self.target_lane_index)
            acc = min(
                acc, self.acceleration(ego_vehicle=self, front_vehicle=front, rear_vehicle=rear)
            )
        action["acceleration"] = min(max(acc, -self.ACC_MAX), self.ACC_MAX)
        self.action = action

    def act(self, action: Any = None) -> None:
        if self.crashed:
            return
        self._idm_act()
        acc = float(self.action["acceleration"])
        router = self.router
        if router is not None:
            acc = min(
                acc,
                router.lane_end_acceleration(self),
                self.zipper_acceleration(),
                self.drop_behind_acceleration(),
            )
        if self.approach is not None:
            # Slow down to the start of a parking manoeuvre.
            idx, s_stop, v_stop = self.approach
            lane = self.road.network.get_lane(idx)
            d = s_stop - lane.local_coordinates(self.position)[0]
            acc = min(acc, (v_stop**2 - self.speed**2) / (2 * max(d, 1.0)))
        emergency = False
        if self.yield_acc is not None:
            acc = min(acc, self.yield_acc)
            emergency = self.yield_acc < -self.COMFORT_BRAKE
        dt = router.dt if router is not None else 0.1
        if acc < -self.COMFORT_BRAKE:
            emergency = True
        if not emergency:
            prev = self.acc_prev
            # Braking is released at the faster rate, and at once down to a comfortable level.
            rise = prev + (self.JERK_UP if prev >= 0.0 else self.JERK_DOWN) * dt
            rise = max(rise, -self.COMFORT_BRAKE)
            acc = min(max(acc, prev - self.JERK_DOWN * dt), rise)
        if self.speed + acc * dt < 0:
            acc = -self.speed / dt  # brake to a stop, never reverse
        acc = float(min(max(acc, -self.MAX_BRAKE), self.ACC_MAX))
        self.action["acceleration"] = acc

    def step(self, dt: float) -> None:
        """Kinematic bicycle (rear axle ``rear_axle`` behind the centre), then the lateral
        plan, the offset process and the lane-change timers advance by ``dt`` [s]."""
        self.timer += dt
        self.clip_actions()
        beta = math.atan(0.5 * math.tan(self.action["steering"]))
        h = self.heading + beta
        self.position += self.speed * dt * np.array([math.cos(h), math.sin(h)])
        self.heading += self.speed * math.sin(beta) / self.rear_axle * dt
        acc = self.action["acceleration"]
        self.speed += acc * dt
        if self.speed < 0:
            self.speed = 0.0
        self.acc_prev = acc if self.speed > 0.0 else 0.0
        plan = self.lane_change
        if plan is not None:
            plan.s += self.speed * dt
            if plan.s >= plan.length:
                self.lane_change = None
                self.since_lane_change = 0.0
        self.since_lane_change += dt
        self.since_drop_merge += dt
        self._drift_step(dt)
        self.on_state_update()


#: Tangent length of the pieces of ``PullOutVehicle.setup_poses``, a share of each chord
#: (0.39: a right-angled turn is within 0.03% of a quarter circle).
POSE_TANGENT = 0.39


def bezier_points(
    p0: np.ndarray, h0: float, p3: np.ndarray, h3: float, k0: float, k3: float
) -> np.ndarray:
    """101 points ``[101, 2]`` of the cubic Bezier from ``(p0, h0)`` to ``(p3, h3)`` whose
    tangents are ``k0`` and ``k3`` of the chord long."""
    d = float(np.linalg.norm(p3 - p0))
    p1 = p0 + k0 * d * np.array([math.cos(h0), math.sin(h0)])
    p2 = p3 - k3 * d * np.array([math.cos(h3), math.sin(h3)])
    t = np.linspace(0.0, 1.0, 101)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3


class PullOutVehicle(SceneVehicle):
    """A parked vehicle leaving its slot along a cubic Bezier path into the curb lane.

    The path runs from the slot pose to a point ``ahead`` metres down the curb lane; the speed
    ramps up to ``speed`` [m/s]. When the path is done the simulation replaces it by a
    ``SceneVehicle`` on the lane.
    """

    def setup_path(
        self, p0: np.ndarray, h0: float, p3: np.ndarray, h3: float, speed: float
    ) -> None:
        """One cubic Bezier from pose ``(p0, h0)`` to ``(p3, h3)`` (tangents 0.3 and 0.4 of
        the chord) driven at up to ``speed`` [m/s]."""
        self._set_points(bezier_points(p0, h0, p3, h3, 0.3, 0.4), speed)

    def setup_poses(self, poses: list[tuple[np.ndarray, float]], speed: float) -> None:
        """A path through ``poses`` (``(position [2] [m], heading [rad])`` each, at least two):
        one cubic Bezier per pair of neighbours, tangents ``POSE_TANGENT`` of the chord (a
        quarter circle for a right-angled turn), driven at up to ``speed`` [m/s]."""
        if len(poses) < 2:
            raise ValueError(f"setup_poses needs at least two poses, got {len(poses)}")
        k = POSE_TANGENT
        pieces = [
            bezier_points(
                np.asarray(a, dtype=np.float64), ha, np.asarray(b, dtype=np.float64), hb, k, k
            )
            for (a, ha), (b, hb) in zip(poses[:-1], poses[1:])
        ]
        self._set_points(np.concatenate([pieces[0]] + [p[1:] for p in pieces[1:]]), speed)

    def _set_points(self, pts: np.ndarray, speed: float) -> None:
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        self.path_pts = pts
        self.path_s = np.concatenate([[0.0], np.cumsum(seg)])
        d_pts = np.gradient(pts, axis=0)
        self.path_h = np.unwrap(np.arctan2(d_pts[:, 1], d_pts[:, 0]))
        self.path_len = float(self.path_s[-1])
        self.path_pos = 0.0
        self.path_speed = float(speed)
        self.done = False

    def pose_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(s, 0.0, self.path_len)
        x = np.interp(s, self.path_s, self.path_pts[:, 0])
        y = np.interp(s, self.path_s, self.path_pts[:, 1])
        h = np.interp(s, self.path_s, self.path_h)
        return np.stack([x, y], axis=-1), h

    def boxes_along(self, length: float, width: float, beyond: float = 0.0) -> np.ndarray:
        """Boxes ``[K, 5]`` of a ``length`` x ``width`` [m] vehicle every 0.5 m along the path,
        from its start to ``beyond`` [m] past its end (exclusive)."""
        pos, hh = self.pose_at(np.arange(0.0, self.path_len + beyond, 0.5))
        n = len(hh)
        return np.column_stack([pos, np.full(n, length), np.full(n, width), wrap_angle(hh)])

    def act(self, action: Any = None) -> None:
        acc = 1.5 if self.speed < self.path_speed else 0.0
        if self.yield_acc is not None:
            acc = min(acc, self.yield_acc)
        self.action = {"steering": 0.0, "acceleration": acc}

    def step(self, dt: float) -> None:
        self.speed = float(
            np.clip(self.speed + self.action["acceleration"] * dt, 0.0, self.path_speed)
        )
        self.path_pos = min(self.path_pos + self.speed * dt, self.path_len)
        pos, h = self.pose_at(np.array([self.path_pos]))
        self.position = pos[0].copy()
        self.heading = float(h[0])
        self.done = self.path_pos >= self.path_len - 1e-6
        self.on_state_update()

    def on_state_update(self) -> None:
        # Stays "on" its target curb lane for the neighbour search of the others.
        self.lane_index = self.target_lane_index
        self.lane = self.road.network.get_lane(self.target_lane_index)


class ParkInVehicle(PullOutVehicle):
    """A vehicle leaving its lane into a free roadside slot along a cubic Bezier path (the
    pull-out path the other way round), braking at ``BRAKE`` to a stop at the slot's centre.
    When it stands, the simulation parks it."""

    BRAKE = 1.2  # [m/s^2] braking along the path

    def act(self, action: Any = None) -> None:
        left = max(self.path_len - self.path_pos, 0.0)
        v_target = min(self.path_speed, math.sqrt(2 * self.BRAKE * left))
        acc = float(np.clip((v_target - self.speed) / 0.5, -2.5, 1.0))
        if self.speed > v_target:
            # Faster than the braking profile (it entered the path fast, or lags the profile):
            # the constant deceleration that stops it at the slot's centre, never a stop from
            # speed in one step at the end of the path.
            # (Exact for the semi-implicit step: stopping at a takes v^2 / (2 a) - v dt / 2.)
            dt = self.router.dt if self.router is not None else 0.1
            acc = min(acc, -(self.speed**2) / (2 * max(left + self.speed * dt / 2, 1e-3)))
        if self.yield_acc is not None:
            acc = min(acc, self.yield_acc)
        self.action = {"steering": 0.0, "acceleration": acc}

    def step(self, dt: float) -> None:
        super().step(dt)
        left = self.path_len - self.path_pos
        # In the slot once (nearly) still near its centre, or at the path's very end.
        self.done = left <= 1e-9 or (left < 0.3 and self.speed < 0.05)
        if self.done:
            self.speed = 0.0
