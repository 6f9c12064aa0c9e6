"""Pull-outs: parked vehicles leaving a roadside slot or a driveway into the curb lane. :class:`PullOutPlan`
is one planned manoeuvre (its path ends and start time); :class:`PullOutScheduler` plans them
at population time (clearing parked vehicles out of the way), starts each when the curb lane is
free and hands finished ones over to ordinary lane following."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from scenegym.geometry import wrap_angle_float
from scenegym.maps.lanes import LaneIndex
from scenegym.traffic.actors import Actor
from scenegym.traffic.conflicts import boxes_overlap
from scenegym.traffic.routing import RouteProvider
from scenegym.traffic.vehicles import (
    POSE_TANGENT,
    PullOutVehicle,
    SceneRoad,
    SceneVehicle,
    bezier_points,
)

__all__ = [
    "JOIN_AHEAD",
    "BACKOUT_BACK",
    "BACKOUT_JOIN",
    "LOT_JOIN",
    "LOT_SPEED",
    "PULLOUT_SPEED",
    "PullOutPlan",
    "PullOutScheduler",
    "can_back_out",
    "can_leave_lot",
    "can_pull_out",
    "lot_busy",
]

JOIN_AHEAD = 14.0  # [m] the path joins the curb lane this far past the slot centre
PULLOUT_SPEED = 4.0  # [m/s] top speed along the pull-out path
LOT_SPEED = 3.0  # [m/s] top speed in and out of an off-street lot
LOT_JOIN = 9.0  # [m] a way out of a lot joins the curb lane this far past the entrance
BACKOUT_BACK = 6.0  # [m] a car backing out of a driveway stops this far upstream of it
BACKOUT_JOIN = 10.0  # [m] ... then drives this far down the curb lane before it follows it


class BackOutVehicle(PullOutVehicle):
    """A car parked nose first in a driveway that backs out into its curb lane, stops with its
    nose down the lane and drives off forwards (``setup_backout``); when the forward path is
    done the simulation replaces it by a ``SceneVehicle``, as a pull-out.

    While it reverses, its path and ``pose_at`` run in the direction of travel (backwards:
    what the conflict checks and the pedestrians' yield need), its ``heading`` the other way.
    """

    REVERSE_SPEED = 1.5  # [m/s] top speed backwards
    REVERSE_BRAKE = 0.8  # [m/s^2] braking to the stop where it changes direction
    BACK_GAP = 1.0  # [m] it keeps this far from a vehicle behind it
    reversing = False  # backing along the path (set by ``setup_backout``)

    def setup_backout(
        self,
        p0: np.ndarray,
        h0: float,
        cusp: np.ndarray,
        h_cusp: float,
        p3: np.ndarray,
        h3: float,
        speed: float,
    ) -> None:
        """Back from ``(p0, h0)`` (the car's pose) to ``(cusp, h_cusp)`` (a quarter-circle-like
        Bezier, tangents ``POSE_TANGENT``), then forwards to ``(p3, h3)`` at up to ``speed``."""
        k = POSE_TANGENT
        self._set_points(
            bezier_points(p0, h0 + math.pi, cusp, h_cusp + math.pi, k, k), self.REVERSE_SPEED
        )
        self.reversing = True
        self._forward = (np.asarray(cusp, dtype=np.float64), float(h_cusp), p3, float(h3), speed)

    def boxes_along(self, length: float, width: float, beyond: float = 0.0) -> np.ndarray:
        """``PullOutVehicle.boxes_along`` of the way back and, after it, of the way forwards."""
        back = super().boxes_along(length, width, beyond)
        fwd = PullOutVehicle.__new__(PullOutVehicle)
        fwd.setup_path(*self._forward)
        return np.concatenate([back, fwd.boxes_along(length, width, beyond)])

    def act(self, action: Any = None) -> None:
        if not self.reversing:
            super().act(action)
            return
        left = max(self.path_len - self.path_pos, 0.0)
        # A vehicle behind (in the way backwards): stop short of it, or change direction at
        # once when already turned into the lane.
        free = self._free_behind(left)
        if free < left:
            lane_h = float(self.lane.heading_at(self.lane.local_coordinates(self.position)[0]))
            if abs(math.remainder(self.heading - lane_h, 2 * math.pi)) < 0.35:
                self._cusp_here()
                super().act(action)
                return
            left = free
        v_target = min(self.REVERSE_SPEED, math.sqrt(2 * self.REVERSE_BRAKE * left))
        if left > 0.05 and free >= self.path_len - self.path_pos:
            v_target = max(v_target, 0.3)  # creep the last centimetres
        acc = float(np.clip((v_target - self.speed) / 0.5, -2.0, 0.8))
        if self.yield_acc is not None:
            acc = min(acc, self.yield_acc)
        self.action = {"steering": 0.0, "acceleration": acc}

    def _free_behind(self, left: float) -> float:
        """How far [m] it can back along its path (at most ``left``) keeping ``BACK_GAP``
        from every other vehicle's box."""
        others = [
            v
            for v in self.road.vehicles
            if v is not self and float(np.hypot(*(v.position - self.position))) < left + 12.0
        ]
        if not others:
            return left
        ahead = np.arange(0.0, left + 0.25, 0.5)
        pos, h = self.pose_at(self.path_pos + ahead)
        n = len(ahead)
        probe = np.column_stack(
            [pos, np.full(n, self.LENGTH + 2 * self.BACK_GAP), np.full(n, self.WIDTH + 0.4), h]
        )
        boxes = np.array(
            [[*v.position, v.LENGTH, v.WIDTH, float(v.heading)] for v in others], dtype=np.float64
        )
        hit = boxes_overlap(probe[:, None, :], boxes[None, :, :]).any(1)
        if not hit.any():
            return left
        return max(float(ahead[int(np.argmax(hit))]) - 0.5, 0.0)

    def _cusp_here(self) -> None:
        """Stop backing here and drive off forwards along the rest of the way."""
        self._drive_off(self.position.copy(), float(self.heading))

    def _drive_off(self, pos: np.ndarray, heading: float) -> None:
        """Change direction at ``(pos, heading)``: standing, then forwards to the join."""
        _, _, p3, h3, speed = self._forward
        self.reversing = False
        self.speed = 0.0
        self._forward = (pos, heading, p3, h3, speed)
        self.setup_path(pos, heading, p3, h3, speed)
        self.position = pos.copy()
        self.heading = heading

    def step(self, dt: float) -> None:
        reversing = self.reversing
        super().step(dt)
        if not reversing:
            return
        self.heading = math.remainder(self.heading + math.pi, 2 * math.pi)
        self.done = False
        if self.path_len - self.path_pos < 0.06:
            cusp, h_cusp = self._forward[0], self._forward[1]
            self._drive_off(cusp, float(h_cusp))  # at the stop: change direction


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
    cusp: tuple[float, float, float] | None = None

    @property
    def lot(self) -> bool:
        return bool(self.via)

    def poses(self) -> list[tuple[np.ndarray, float]]:
        """The path's poses: start, ``via``, join."""
        mid = [(np.array(v[:2]), float(v[2])) for v in self.via]
        return [(self.p0, self.h0), *mid, (self.p3, self.h3)]

    def setup(self, v: PullOutVehicle) -> None:
        """Set ``v``'s path to this plan's."""
        if self.cusp is not None:
            assert isinstance(v, BackOutVehicle)
            c = np.array(self.cusp[:2])
            v.setup_backout(self.p0, self.h0, c, self.cusp[2], self.p3, self.h3, PULLOUT_SPEED)
        elif self.via:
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
        if self.cusp is not None and (
            len(self.cusp) != 3 or not all(math.isfinite(c) for c in self.cusp)
        ):
            raise ValueError(
                f"PullOutPlan.cusp must be a finite (x, y, heading), got {self.cusp!r}"
            )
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


def can_back_out(actor: Actor) -> bool:
    """Whether a parked actor stands nose first in a driveway (it backs out into the curb
    lane)."""
    spot, box = actor.spot, actor.parked_box
    if spot is None or spot.lane is None or box is None or spot.kind != "driveway":
        return False
    return math.cos(float(box[4]) - spot.heading) > 0.0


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
        # Path boxes of the lot plans waiting to start, by plan (``_blocked``).
        self._waiting_boxes: dict[int, np.ndarray] = {}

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
        boxes = v.boxes_along(actor.length, actor.width)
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
        """Boxes ``[K, 5]`` along the plan's path (both ways of a back-out) every 0.5 m."""
        cls = BackOutVehicle if plan.cusp is not None else PullOutVehicle
        v = cls.__new__(cls)
        plan.setup(v)
        return v.boxes_along(length, width)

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
        spot = self.actors[aid].spot
        assert spot is not None and spot.lane is not None
        s_join = spot.s + LOT_JOIN
        if s_join > self.road.network.get_lane(spot.lane).length - 5.0:
            return None
        via = tuple((x, y, wrap_angle_float(h + math.pi)) for x, y, h in reversed(spot.via))
        return self._clear_plan(aid, s_join, via=via)

    def _clear_plan(self, aid: int, s_end: float, **path: Any) -> PullOutPlan | None:
        """Actor ``aid``'s plan from its parked box to its curb lane's centre at ``s_end`` [m]
        (``path``: the plan's ``via`` or ``cusp``); None where the path touches another parked
        actor."""
        actor = self.actors[aid]
        spot, box0 = actor.spot, actor.parked_box
        assert spot is not None and spot.lane is not None and box0 is not None
        lane = self.road.network.get_lane(spot.lane)
        plan = PullOutPlan(
            aid,
            spot.lane,
            box0[:2].copy(),
            float(box0[4]),
            lane.position(s_end, 0.0),
            float(lane.heading_at(s_end)),
            **path,
        )
        if self._hits_parked(self._path_boxes(plan, actor.length, actor.width), aid):
            return None
        return plan

    def _schedule_each(
        self,
        rng: np.random.Generator,
        limit: int,
        can: Callable[[Actor], bool],
        plan: Callable[[int], PullOutPlan | None],
        t_max: float,
    ) -> None:
        """Plan up to ``limit`` manoeuvres of the parked actors that ``can`` leave, in random
        order (``plan``: None where there is no way out), each starting at a random time in
        ``[0.5, t_max]`` s."""
        if limit <= 0:
            return
        candidates = [i for i in self.parked_ids if can(self.actors[i])]
        if not candidates:
            return
        n = 0
        for k in rng.permutation(len(candidates)):
            if n >= limit:
                break
            found = plan(candidates[int(k)])
            if found is None:
                continue
            t_start = float(rng.uniform(0.5, max(0.6, t_max)))
            self.plans.append(dataclasses.replace(found, t_start=t_start))
            n += 1

    def schedule_lots(self, rng: np.random.Generator, horizon: float, limit: int) -> None:
        """Plan up to ``limit`` ways out of lots, in random order, from the bays of vehicles
        standing nose to the aisle, each starting at a random time in ``[0.5, horizon - 12]``
        s (later while its lot is busy)."""
        self._schedule_each(rng, limit, can_leave_lot, self.plan_lot, horizon - 12.0)

    def plan_backout(self, aid: int) -> PullOutPlan | None:
        """Actor ``aid``'s way back out of its driveway: backwards into the curb lane, stopping
        ``BACKOUT_BACK`` upstream of the driveway with its nose down the lane, then forwards
        ``BACKOUT_JOIN`` along it; None if it would touch a parked actor or the lane is too
        short."""
        spot = self.actors[aid].spot
        assert spot is not None and spot.lane is not None
        lane = self.road.network.get_lane(spot.lane)
        s_cusp = spot.s - BACKOUT_BACK
        if s_cusp < 3.0 or s_cusp + BACKOUT_JOIN > lane.length - 5.0:
            return None
        c = lane.position(s_cusp, 0.0)
        cusp = (float(c[0]), float(c[1]), float(lane.heading_at(s_cusp)))
        return self._clear_plan(aid, s_cusp + BACKOUT_JOIN, cusp=cusp)

    def schedule_backouts(self, rng: np.random.Generator, horizon: float, limit: int) -> None:
        """Plan up to ``limit`` cars backing out of driveways they stand in nose first, in
        random order, each starting at a random time in ``[0.5, horizon - 10]`` s."""
        self._schedule_each(rng, limit, can_back_out, self.plan_backout, horizon - 10.0)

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
            boxes = self._waiting_boxes.get(id(plan))
            if boxes is None:  # the path is fixed; only the parked actors change
                boxes = self._waiting_boxes[id(plan)] = self._path_boxes(
                    plan, actor.length, actor.width
                )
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
            cls = BackOutVehicle if plan.cusp is not None else PullOutVehicle
            v = cls(self.road, p0.copy(), plan.h0, 0.0, target_lane_index=plan.lane)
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
            if type(v) in (PullOutVehicle, BackOutVehicle) and v.done:
                lane_index = v.target_lane_index
                nv = SceneVehicle(
                    self.road, v.position.copy(), v.heading, v.speed, target_lane_index=lane_index
                )
                self.road.vehicles[self.road.vehicles.index(v)] = nv
                del self.vehicles[aid]
                attach(nv, self.actors[aid], lane_index)
