"""Pull-outs: parked vehicles leaving a roadside slot or a driveway into the curb lane. :class:`PullOutPlan`
is one planned manoeuvre (its path ends and start time); :class:`PullOutScheduler` plans them
at population time (clearing parked vehicles out of the way), starts each when the curb lane is
free and hands finished ones over to ordinary lane following."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from scenegym.geometry import wrap_angle, wrap_angle_float
from scenegym.maps.lanes import LaneIndex
from scenegym.traffic.actors import Actor
from scenegym.traffic.conflicts import boxes_overlap
from scenegym.traffic.routing import RouteProvider
from scenegym.traffic.vehicles import PullOutVehicle, SceneRoad, SceneVehicle

__all__ = [
    "JOIN_AHEAD",
    "LOT_JOIN",
    "LOT_SPEED",
    "PULLOUT_SPEED",
    "PullOutPlan",
    "PullOutScheduler",
    "can_leave_lot",
    "can_pull_out",
    "lot_busy",
]

JOIN_AHEAD = 14.0  # [m] the path joins the curb lane this far past the slot centre
PULLOUT_SPEED = 4.0  # [m/s] top speed along the pull-out path
LOT_SPEED = 3.0  # [m/s] top speed in and out of an off-street lot
LOT_JOIN = 9.0  # [m] a way out of a lot joins the curb lane this far past the entrance


@dataclasses.dataclass(frozen=True, eq=False)
class PullOutPlan:
    """One planned pull-out.

    Attributes:
        actor: id of the parked actor that leaves (>= 0).
        lane: index ``(from, to, id)`` of the curb lane it joins.
        p0: start centre, float ``[2]`` [m] (the centre of the parked box).
        h0: start heading [rad] (the parked box's heading).
        p3: join centre, float ``[2]`` [m], on the lane's centre line ``JOIN_AHEAD`` past the
            slot.
        h3: heading of the lane at the join point [rad].
        t_start: earliest start [s] after the first frame (>= 0; 0 until scheduled).
        via: poses ``(x, y, heading)`` between the start and the join (a lot bay's way out:
            the aisle and the entrance); empty for a slot or driveway (one Bezier).
    """

    actor: int
    lane: LaneIndex
    p0: np.ndarray
    h0: float
    p3: np.ndarray
    h3: float
    t_start: float = 0.0
    via: tuple[tuple[float, float, float], ...] = ()

    @property
    def lot(self) -> bool:
        return bool(self.via)

    def poses(self) -> list[tuple[np.ndarray, float]]:
        """The path's poses: start, ``via``, join."""
        mid = [(np.array(v[:2]), float(v[2])) for v in self.via]
        return [(self.p0, self.h0), *mid, (self.p3, self.h3)]

    def setup(self, v: PullOutVehicle) -> None:
        """Set ``v``'s path to this plan's."""
        if self.via:
            v.setup_poses(self.poses(), LOT_SPEED)
        else:
            v.setup_path(self.p0, self.h0, self.p3, self.h3, PULLOUT_SPEED)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field."""
        if isinstance(self.actor, bool) or not isinstance(self.actor, (int, np.integer)):
            raise ValueError(f"PullOutPlan.actor must be an integer id, got {self.actor!r}")
        if self.actor < 0:
            raise ValueError(f"PullOutPlan.actor must be >= 0, got {self.actor}")
        if not (isinstance(self.lane, tuple) and len(self.lane) == 3):
            raise ValueError(
                f"PullOutPlan.lane must be a lane index (from, to, id), got {self.lane!r}"
            )
        for name in ("p0", "p3"):
            p = np.asarray(getattr(self, name))
            if p.shape != (2,) or not np.isfinite(p).all():
                raise ValueError(f"PullOutPlan.{name} must be a finite [2] point [m], got {p!r}")
        for name in ("h0", "h3"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"PullOutPlan.{name} must be a finite heading [rad]")
        if not (math.isfinite(self.t_start) and self.t_start >= 0.0):
            raise ValueError(f"PullOutPlan.t_start must be a time >= 0 [s], got {self.t_start}")
        for v in self.via:
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ValueError(
                    f"PullOutPlan.via must hold finite (x, y, heading) poses, got {v!r}"
                )


def can_leave_lot(actor: Actor) -> bool:
    """Whether a parked actor stands in a lot bay nose to the aisle (backed in: it can drive
    out forwards)."""
    spot, box = actor.spot, actor.parked_box
    if spot is None or spot.lane is None or box is None or spot.kind != "lot":
        return False
    return math.cos(float(box[4]) - spot.heading) < 0.0


def lot_busy(actors: dict[int, Actor], vehicles: dict[int, SceneVehicle], lot: int) -> bool:
    """Whether a vehicle drives in or out of lot ``lot`` (one at a time in a lot)."""
    for aid, v in vehicles.items():
        if isinstance(v, PullOutVehicle):
            spot = actors[aid].spot
            if spot is not None and spot.lot == lot:
                return True
    return False


def can_pull_out(actor: Actor) -> bool:
    """Whether a parked actor can pull out forwards: it stands in a strip slot, or in a
    driveway with its nose to the road; either with a curb lane to join."""
    spot, box = actor.spot, actor.parked_box
    if spot is None or spot.lane is None or box is None:
        return False
    if spot.kind == "strip":
        return True
    # A driveway's heading points away from the road.
    return spot.kind == "driveway" and math.cos(float(box[4]) - spot.heading) < 0.0


class PullOutScheduler:
    """The pull-outs of one simulation.

    Works on the simulation's own containers (shared, not copied): ``actors`` (id -> actor),
    ``parked_ids`` (ids of the actors standing in their slots, in placement order) and
    ``vehicles`` (id -> moving vehicle on ``road``).

    Args:
        road: the road the vehicles drive on.
        router: routing of the vehicles that pull out.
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
        self.plans: list[PullOutPlan] = []
        self.started: set[int] = set()

    def plan(self, aid: int) -> tuple[PullOutPlan, list[int]] | None:
        """A path from the parking slot of actor ``aid`` into its curb lane and the parked
        actors in its way (at most two, none of them planned to pull out themselves; they
        leave the scene before it starts); None if there is no such path."""
        actor = self.actors[aid]
        spot = actor.spot
        box0 = actor.parked_box
        assert spot is not None and spot.lane is not None and box0 is not None
        lane_index = spot.lane
        lane = self.road.network.get_lane(lane_index)
        s_join = spot.s + JOIN_AHEAD
        if s_join > lane.length - 5.0 or spot.s < 5.0:
            return None
        p0, h0 = box0[:2], float(box0[4])
        p3 = lane.position(s_join, 0.0)
        h3 = lane.heading_at(s_join)
        v = PullOutVehicle.__new__(PullOutVehicle)
        PullOutVehicle.setup_path(v, p0, h0, p3, h3, PULLOUT_SPEED)
        s = np.arange(0.0, v.path_len, 0.5)
        pos, hh = v.pose_at(s)
        boxes = np.column_stack(
            [pos, np.full(len(s), actor.length), np.full(len(s), actor.width), wrap_angle(hh)]
        )
        blockers: list[int] = []
        others = [i for i in self.parked_ids if i != aid]
        if others:
            ob = np.array([self.actors[i].parked_box for i in others])
            hit = boxes_overlap(boxes[:, None, :], ob[None, :, :]).any(0)
            blockers = [others[k] for k in np.flatnonzero(hit)]
            planned = {p.actor for p in self.plans}
            if len(blockers) > 2 or planned.intersection(blockers):
                return None
        return PullOutPlan(aid, lane_index, p0, h0, p3, h3), blockers

    def _path_boxes(self, plan: PullOutPlan, length: float, width: float) -> np.ndarray:
        """Boxes ``[K, 5]`` along the plan's path every 0.5 m."""
        v = PullOutVehicle.__new__(PullOutVehicle)
        plan.setup(v)
        pos, hh = v.pose_at(np.arange(0.0, v.path_len, 0.5))
        n = len(hh)
        return np.column_stack([pos, np.full(n, length), np.full(n, width), wrap_angle(hh)])

    def _hits_parked(self, boxes: np.ndarray, aid: int) -> bool:
        """Whether ``boxes [K, 5]`` overlap any parked actor but ``aid``."""
        others = [i for i in self.parked_ids if i != aid]
        if not others:
            return False
        ob = np.array([self.actors[i].parked_box for i in others])
        return bool(boxes_overlap(boxes[:, None, :], ob[None, :, :]).any())

    def plan_lot(self, aid: int) -> PullOutPlan | None:
        """The way out of actor ``aid``'s lot bay into the curb lane (the bay's way in
        backwards, then a right turn ``LOT_JOIN`` down the lane); None if it would touch a
        parked actor or the lane ends too soon."""
        actor = self.actors[aid]
        spot, box0 = actor.spot, actor.parked_box
        assert spot is not None and spot.lane is not None and box0 is not None
        lane = self.road.network.get_lane(spot.lane)
        s_join = spot.s + LOT_JOIN
        if s_join > lane.length - 5.0:
            return None
        via = tuple((x, y, wrap_angle_float(h + math.pi)) for x, y, h in reversed(spot.via))
        plan = PullOutPlan(
            aid,
            spot.lane,
            box0[:2].copy(),
            float(box0[4]),
            lane.position(s_join, 0.0),
            float(lane.heading_at(s_join)),
            via=via,
        )
        if self._hits_parked(self._path_boxes(plan, actor.length, actor.width), aid):
            return None
        return plan

    def schedule_lots(self, rng: np.random.Generator, horizon: float, limit: int) -> None:
        """Plan up to ``limit`` ways out of lots, in random order, from the bays of vehicles
        standing nose to the aisle, each starting at a random time in ``[0.5, horizon - 12]``
        s (later while its lot is busy)."""
        if limit <= 0:
            return
        candidates = [i for i in self.parked_ids if can_leave_lot(self.actors[i])]
        if not candidates:
            return
        n = 0
        for k in rng.permutation(len(candidates)):
            if n >= limit:
                break
            plan = self.plan_lot(candidates[int(k)])
            if plan is None:
                continue
            t_start = float(rng.uniform(0.5, max(0.6, horizon - 12.0)))
            self.plans.append(dataclasses.replace(plan, t_start=t_start))
            n += 1

    def schedule(self, rng: np.random.Generator, horizon: float, limit: int) -> None:
        """Plan up to ``limit`` pull-outs in random order, each starting at a random time in
        ``[0.5, horizon - 9]`` s; parked actors in their way are removed. Candidates: the
        vehicles in strip slots, and those in driveways that stand nose to the road (a right
        turn across the sidewalk into the curb lane)."""
        candidates = [i for i in self.parked_ids if can_pull_out(self.actors[i])]
        order = rng.permutation(len(candidates))
        for k in order:
            if len(self.plans) >= limit:
                break
            aid = candidates[int(k)]
            if aid not in self.parked_ids:  # cleared away for another pull-out
                continue
            found = self.plan(aid)
            if found is None:
                continue
            plan, blockers = found
            for i in blockers:
                self.parked_ids.remove(i)
                del self.actors[i]
            t_start = float(rng.uniform(0.5, max(0.6, horizon - 9.0)))
            self.plans.append(dataclasses.replace(plan, t_start=t_start))

    def _blocked(self, plan: PullOutPlan) -> bool:
        """A vehicle on the curb lane (or beside it) is near the slot or closing in; for a
        lot's way out (the lane is far: the vehicle gives way at the entrance), another
        vehicle driving in or out of the lot, or a parked one in the way."""
        if plan.lot:
            actor = self.actors[plan.actor]
            assert actor.spot is not None
            if lot_busy(self.actors, self.vehicles, actor.spot.lot):
                return True
            boxes = self._path_boxes(plan, actor.length, actor.width)
            return self._hits_parked(boxes, plan.actor)
        lane = self.road.network.get_lane(plan.lane)
        s_slot = lane.local_coordinates(plan.p0)[0]
        for v in self.road.vehicles:
            lon, lat = lane.local_coordinates(v.position)
            if (
                abs(lat) > 1.6 * lane.width
                or abs(math.remainder(v.heading - lane.heading_at(lon), 2 * math.pi)) > 1.0
            ):
                continue
            if s_slot - 12.0 - 4.0 * v.speed < lon < s_slot + 22.0:
                return True
        return False

    def start(self, t: float) -> None:
        """Put every parked actor whose pull-out is due at time ``t`` [s] and whose curb lane
        is free on the road as a ``PullOutVehicle``."""
        for plan in self.plans:
            if plan.actor in self.started or t < plan.t_start:
                continue
            actor = self.actors[plan.actor]
            if self._blocked(plan):
                continue
            self.started.add(plan.actor)
            self.parked_ids.remove(actor.actor_id)
            actor.parked = False
            actor.kind = "pullout"
            p0 = plan.p0
            v = PullOutVehicle(self.road, p0.copy(), plan.h0, 0.0, target_lane_index=plan.lane)
            plan.setup(v)
            v.router = self.router
            v.actor_id = actor.actor_id
            v.actor_class = actor.cls
            v.height = actor.height
            v.set_size(actor.length, actor.width)
            v.next_lane = self.router.choose_next(v, plan.lane)
            self.vehicles[actor.actor_id] = v
            self.road.vehicles.append(v)

    def finish(self, attach: Callable[[SceneVehicle, Actor, LaneIndex], None]) -> None:
        """Replace every finished ``PullOutVehicle`` by a ``SceneVehicle`` in the same state
        on its curb lane; ``attach(vehicle, actor, lane)`` registers the new vehicle."""
        for aid, v in list(self.vehicles.items()):
            if type(v) is PullOutVehicle and v.done:
                lane_index = v.target_lane_index
                nv = SceneVehicle(
                    self.road, v.position.copy(), v.heading, v.speed, target_lane_index=lane_index
                )
                self.road.vehicles[self.road.vehicles.index(v)] = nv
                del self.vehicles[aid]
                attach(nv, self.actors[aid], lane_index)
