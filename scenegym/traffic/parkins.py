"""Park-ins: moving vehicles that leave their curb lane into a free roadside slot or driveway
and park there (the pull-out the other way round). :class:`ParkInPlan` is one free slot waiting for a
vehicle; :class:`ParkInScheduler` picks the slots at population time, chooses a passing vehicle,
slows it down to the start of the manoeuvre, drives it into the slot as a ``ParkInVehicle`` and
parks it when it stands."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenegym.geometry import wrap_angle_float
from scenegym.maps.builder import ParkingSpot
from scenegym.maps.lanes import LaneIndex, LaneInfo
from scenegym.traffic.actors import Actor
from scenegym.traffic.conflicts import boxes_overlap
from scenegym.traffic.pullouts import JOIN_AHEAD, LOT_SPEED, PullOutPlan, lot_busy
from scenegym.traffic.routing import RouteProvider
from scenegym.traffic.vehicles import ParkInVehicle, SceneRoad, SceneVehicle

__all__ = ["LOT_BACK", "PARK_BACK", "PARK_SPEED", "ParkInPlan", "ParkInScheduler"]

PARK_BACK = 16.0  # [m] the manoeuvre starts this far before the slot centre, along the lane
PARK_SPEED = 3.5  # [m/s] speed at the start of the manoeuvre
APPROACH_BRAKE = 1.5  # [m/s^2] braking of the approach on the lane
PARK_CLASSES = ("car", "suv")
LOT_BACK = 8.0  # [m] the way into a lot starts this far before its entrance, along the lane


@dataclasses.dataclass(eq=False)
class ParkInPlan:
    """One free slot waiting for a vehicle to park in it.

    Attributes:
        spot: the slot (a strip slot or a driveway, with a curb lane).
        s_start: station on the curb lane where the manoeuvre starts [m].
        vehicle: id of the vehicle approaching it (-1: none yet).
        started: the vehicle is in the manoeuvre (or the plan was given up).
    """

    spot: ParkingSpot
    s_start: float
    vehicle: int = -1
    started: bool = False

    @property
    def lane(self) -> LaneIndex:
        assert self.spot.lane is not None
        return self.spot.lane


def _feeders(lanes: dict[LaneIndex, LaneInfo]) -> dict[LaneIndex, tuple[LaneIndex, ...]]:
    """For each lane, the lanes that lead into it (its predecessors)."""
    out: dict[LaneIndex, list[LaneIndex]] = {}
    for idx, info in lanes.items():
        for nxt in info.successors:
            out.setdefault(nxt, []).append(idx)
    return {k: tuple(v) for k, v in out.items()}


class ParkInScheduler:
    """The park-ins of one simulation, on the simulation's own containers (shared, not
    copied): ``actors``, ``parked_ids`` and ``vehicles`` as for
    :class:`~scenegym.traffic.pullouts.PullOutScheduler`.

    Args:
        road: the road the vehicles drive on.
        router: routing (the lane metadata).
        actors, parked_ids, vehicles: the simulation's containers.
    """

    def __init__(
        self,
        road: SceneRoad,
        router: RouteProvider,
        actors: dict[int, Actor],
        parked_ids: list[int],
        vehicles: dict[int, SceneVehicle],
    ) -> None:
        self.road = road
        self.router = router
        self.actors = actors
        self.parked_ids = parked_ids
        self.vehicles = vehicles
        self.plans: list[ParkInPlan] = []
        self.limit = 0
        self.n_started = 0
        self.lot_limit = 0
        self.n_lot_started = 0
        self._feeders: dict[LaneIndex, tuple[LaneIndex, ...]] = {}

    def _set_way_in(
        self, v: ParkInVehicle, p0: np.ndarray, h0: float, spot: ParkingSpot, speed: float
    ) -> None:
        """Set ``v``'s path from ``(p0, h0)`` on the curb lane into ``spot``: one Bezier into a
        slot or driveway (at up to ``speed``), a lot bay's way in (at ``LOT_SPEED``)."""
        if spot.kind == "lot":
            mid = [(np.array(p[:2]), float(p[2])) for p in spot.via]
            bay = (np.array([spot.x, spot.y]), spot.heading)
            v.setup_poses([(p0, h0), *mid, bay], LOT_SPEED)
        else:
            v.setup_path(p0, h0, np.array([spot.x, spot.y]), spot.heading, speed)

    def _path_boxes(
        self, p0: np.ndarray, h0: float, spot: ParkingSpot, length: float, width: float
    ) -> np.ndarray:
        """Boxes ``[K, 5]`` along the path from ``(p0, h0)`` into ``spot`` every 0.5 m."""
        v = ParkInVehicle.__new__(ParkInVehicle)
        self._set_way_in(v, p0, h0, spot, PARK_SPEED)
        return v.boxes_along(length, width, 0.25)

    def _blockers(self, boxes: np.ndarray) -> list[int]:
        """Parked actors whose boxes overlap any of ``boxes [K, 5]``."""
        if not self.parked_ids:
            return []
        ob = np.array([self.actors[i].parked_box for i in self.parked_ids])
        hit = boxes_overlap(boxes[:, None, :], ob[None, :, :]).any(0)
        return [self.parked_ids[k] for k in np.flatnonzero(hit)]

    def schedule(
        self,
        rng: np.random.Generator,
        spots: list[ParkingSpot],
        limit: int,
        pullouts: list[PullOutPlan],
    ) -> None:
        """Plan up to ``limit`` park-ins: free strip slots and driveways (entered nose first, a
        right turn across the sidewalk) with no parked actor in them, away from planned
        pull-outs, in random order, three times as many waiting for a vehicle as may be used;
        parked actors in the way of a path from the lane (at most two, none about to pull out)
        leave the scene."""
        self.limit = int(limit)
        if limit <= 0:
            return
        taken = {id(a.spot) for a in self.actors.values() if a.spot is not None}
        busy = [
            (p.lane, self.road.network.get_lane(p.lane).local_coordinates(p.p0)[0])
            for p in pullouts
        ]
        # Strip slots and driveways alike: every spot with a curb lane (lots: schedule_lots).
        free = [
            sp for sp in spots if sp.lane is not None and sp.kind != "lot" and id(sp) not in taken
        ]
        for k in rng.permutation(len(free)):
            if len(self.plans) >= 3 * limit:
                break
            sp = free[int(k)]
            if any(ln == sp.lane and abs(s - sp.s) < JOIN_AHEAD + 12.0 for ln, s in busy):
                continue
            way = self._way_in(sp, PARK_BACK, 8.0)
            if way is None:
                continue
            s_start, boxes = way
            blockers = self._blockers(boxes)
            if len(blockers) > 2 or any(p.actor in blockers for p in pullouts):
                continue
            for i in blockers:
                self.parked_ids.remove(i)
                del self.actors[i]
            self.plans.append(ParkInPlan(sp, s_start))

    def _way_in(
        self, sp: ParkingSpot, back: float, s_min: float
    ) -> tuple[float, np.ndarray] | None:
        """Where a way into ``sp`` starts on its curb lane, ``back`` [m] before the spot, and
        the boxes ``[K, 5]`` of a 4.9 x 2.0 m car along it; None when that start is before
        ``s_min`` [m] or the spot too near the lane's end."""
        assert sp.lane is not None
        lane = self.road.network.get_lane(sp.lane)
        s_start = sp.s - back
        if s_start < s_min or sp.s > lane.length - 3.0:
            return None
        p0 = lane.position(s_start, 0.0)
        return s_start, self._path_boxes(p0, lane.heading_at(s_start), sp, 4.9, 2.0)

    def schedule_lots(
        self,
        rng: np.random.Generator,
        spots: list[ParkingSpot],
        limit: int,
        lanes: dict[LaneIndex, LaneInfo],
    ) -> None:
        """Plan up to ``limit`` ways into free lot bays (nose first), three times as many
        waiting for a vehicle as may be used, in random order; a bay whose way in touches a
        parked actor is left out. ``lanes``: the map's lanes (a vehicle may be chosen on a
        lane into the bay's curb lane)."""
        self.lot_limit = int(limit)
        if limit <= 0:
            return
        taken = {id(a.spot) for a in self.actors.values() if a.spot is not None}
        free = [sp for sp in spots if sp.kind == "lot" and id(sp) not in taken]
        if not free:
            return
        self._feeders = _feeders(lanes)
        n = 0
        for k in rng.permutation(len(free)):
            if n >= 3 * limit:
                break
            sp = free[int(k)]
            way = self._way_in(sp, LOT_BACK, 2.0)
            if way is None or self._blockers(way[1]):
                continue
            s_start = way[0]
            self.plans.append(ParkInPlan(sp, s_start))
            n += 1

    def _coming(self, plan: ParkInPlan, v: SceneVehicle) -> bool:
        """Whether ``v`` drives on a lane into a lot plan's lane, routed onto it."""
        if plan.spot.kind != "lot" or v.lane_index not in self._feeders.get(plan.lane, ()):
            return False
        # Near the feeder's end the target is already the next lane (highway-env's follow_road).
        if v.target_lane_index == plan.lane:
            return True
        return v.target_lane_index == v.lane_index and v.next_lane == plan.lane

    def _distance(self, plan: ParkInPlan, v: SceneVehicle) -> float:
        """Distance [m] along the lanes from ``v`` to the start of the plan's manoeuvre."""
        if v.lane_index == plan.lane:
            lane = self.road.network.get_lane(plan.lane)
            return plan.s_start - float(lane.local_coordinates(v.position)[0])
        feeder = self.road.network.get_lane(v.lane_index)
        s = float(feeder.local_coordinates(v.position)[0])
        return float(feeder.length) - s + plan.s_start

    def _eligible(self) -> list[SceneVehicle]:
        """The vehicles that could be sent to park this tick, in the road's order: ordinary
        lane-following cars and SUVs (not the SDV), not changing lanes."""
        return [
            v
            for v in self.road.vehicles
            if type(v) is SceneVehicle
            and not v.is_ego
            and v.actor_class in PARK_CLASSES
            and v.lane_change is None
        ]

    def _candidate(
        self, plan: ParkInPlan, eligible: list[SceneVehicle] | None = None
    ) -> SceneVehicle | None:
        """The nearest vehicle of ``eligible`` (default: ``_eligible()``) not yet sent to a
        slot, on the plan's lane (for a lot, also on a lane into it), that fits the slot and
        can slow down to ``PARK_SPEED`` before the start."""
        best, best_d = None, math.inf
        for v in self._eligible() if eligible is None else eligible:
            if v.approach is not None:
                continue
            on = v.lane_index == plan.lane and v.target_lane_index == plan.lane
            if not (on or self._coming(plan, v)):
                continue
            if v.LENGTH > plan.spot.length - 0.6 or v.WIDTH > plan.spot.width - 0.3:
                continue
            d = self._distance(plan, v)
            d_min = max(10.0, (v.speed**2 - PARK_SPEED**2) / (2 * APPROACH_BRAKE))
            if d_min <= d <= 120.0 and d < best_d:
                best, best_d = v, d
        return best

    def update(self) -> None:
        """Assign approaching vehicles to waiting slots and start the manoeuvres that are due
        (call once per tick, before the conflicts are resolved)."""
        eligible: list[SceneVehicle] | None = None
        for plan in self.plans:
            lot = plan.spot.kind == "lot"
            if plan.started or (
                self.n_lot_started >= self.lot_limit if lot else self.n_started >= self.limit
            ):
                continue
            if plan.vehicle < 0:
                if eligible is None:
                    eligible = self._eligible()
                v = self._candidate(plan, eligible)
                if v is not None:
                    plan.vehicle = v.actor_id
                    v.approach = (plan.lane, plan.s_start, PARK_SPEED)
                continue
            v = self.vehicles.get(plan.vehicle)
            on = (
                v is not None
                and type(v) is SceneVehicle
                and v.lane_index == plan.lane
                and v.target_lane_index == plan.lane
            )
            if not on and (v is None or type(v) is not SceneVehicle or not self._coming(plan, v)):
                if v is not None:
                    v.approach = None
                plan.vehicle = -1
                continue
            if not on:
                continue  # still on the lane into the plan's
            assert v is not None
            lane = self.road.network.get_lane(plan.lane)
            if lane.local_coordinates(v.position)[0] < plan.s_start - 0.3:
                continue
            self._start(plan, v)
            eligible = None  # v left the lane-following vehicles

    def _start(self, plan: ParkInPlan, v: SceneVehicle) -> None:
        plan.started = True
        v.approach = None
        spot = plan.spot
        lot = spot.kind == "lot"
        if lot and lot_busy(self.actors, self.vehicles, spot.lot):
            return  # given up: another vehicle drives in or out of the lot
        boxes = self._path_boxes(v.position, v.heading, spot, v.LENGTH, v.WIDTH)
        if self._blockers(boxes):
            return  # given up: the vehicle drives on
        if lot:
            self.n_lot_started += 1
        else:
            self.n_started += 1
        actor = self.actors[v.actor_id]
        actor.kind = "parkin"
        actor.spot = spot
        p = ParkInVehicle(
            self.road, v.position.copy(), v.heading, v.speed, target_lane_index=plan.lane
        )
        self._set_way_in(p, v.position.copy(), float(v.heading), spot, max(float(v.speed), 0.5))
        p.router = self.router
        p.actor_id = v.actor_id
        p.actor_class = v.actor_class
        p.height = v.height
        p.set_size(v.LENGTH, v.WIDTH)
        self.road.vehicles[self.road.vehicles.index(v)] = p
        self.vehicles[v.actor_id] = p

    def finish(self) -> None:
        """Park every ``ParkInVehicle`` that stands in its slot: it leaves the road and stands
        in the slot as a parked box from the next frame on."""
        for aid, v in list(self.vehicles.items()):
            if isinstance(v, ParkInVehicle) and v.done:
                actor = self.actors[aid]
                actor.parked_box = np.array(
                    [v.position[0], v.position[1], v.LENGTH, v.WIDTH, wrap_angle_float(v.heading)]
                )
                self.road.vehicles.remove(v)
                del self.vehicles[aid]
                self.parked_ids.append(aid)
