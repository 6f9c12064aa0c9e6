"""Lane-level routing of the scene vehicles: :class:`Router` picks the lane after each lane
(junction movements drawn from the scenario's turn weights, roundabout exits, the ego's way
along the map), names the lanes a vehicle must change to, vetoes lane changes that break the
route and brakes for lane ends and slower lanes ahead. Vehicles see it through the
:class:`RouteProvider` protocol and are seen by it through :class:`RoutedVehicle`, so that
neither the vehicles nor the router depend on the simulation."""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from scenegym.maps.generate import RoadMap
from scenegym.maps.lanes import LaneIndex, LaneInfo
from scenegym.scenario import TrafficConfig
from scenegym.traffic.idm import IDMParameters, idm_stop_acceleration

__all__ = [
    "LONG_VEHICLE",
    "RoutedVehicle",
    "RouteProvider",
    "Router",
    "default_next",
    "ring_next",
    "sdv_next",
]

LONG_VEHICLE = 7.0  # [m] longer vehicles avoid tight turns where they can


class RoutedVehicle(IDMParameters, Protocol):
    """What the routing reads and writes of a vehicle (a ``SceneVehicle``).

    Attributes:
        is_ego: the vehicle is the ego (it follows the map's main way to the far exit).
        movement: the planned movement at the next junction (``LaneInfo.movement``) or None.
        ring_exit: the exit lane planned on the roundabout the vehicle is in (None: none).
        LENGTH: length [m].
        lane_index: the lane the vehicle is on.
        target_lane_index: the lane the vehicle drives toward.
        next_lane: the lane it takes after ``target_lane_index`` (None: none planned).
        position: centre ``[2]`` [m].
    """

    is_ego: bool
    movement: str | None
    ring_exit: LaneIndex | None
    LENGTH: float
    lane_index: LaneIndex
    target_lane_index: LaneIndex
    next_lane: LaneIndex | None
    position: np.ndarray


class RouteProvider(Protocol):
    """The routing and the tick facts a vehicle needs (implemented by :class:`Router`).

    Attributes:
        dt: time step of the simulation [s].
        lane_changes: discretionary (MOBIL) lane changes are allowed.
    """

    dt: float
    lane_changes: bool

    def lane_info(self, idx: LaneIndex) -> LaneInfo:
        """The map's metadata of lane ``idx``."""
        ...

    def choose_next(self, v: RoutedVehicle, idx: LaneIndex) -> LaneIndex | None:
        """The lane ``v`` takes after lane ``idx`` (None at exits and ending lanes)."""
        ...

    def wanted_lanes(self, v: RoutedVehicle) -> list[int] | None:
        """Lane ids of v's road that lead where v goes, when v is not on one (else None)."""
        ...

    def keeps_route(self, v: RoutedVehicle, side: LaneIndex) -> bool:
        """A discretionary lane change to ``side`` keeps v's planned movement possible."""
        ...

    def lane_end_acceleration(self, v: RoutedVehicle) -> float:
        """Braking for the end of an ending lane and for slower lanes ahead [m/s^2]."""
        ...


def sdv_next(road_map: RoadMap, succ: list[LaneIndex]) -> LaneIndex:
    """The SDV's way on among the successors ``succ`` of a lane: toward the far exit (main
    lanes first on a tie), never a U-turn where there is another way."""
    lanes = road_map.lanes
    ahead = [k for k in succ if lanes[k].movement != "uturn"] or succ
    entries = [k for k in ahead if lanes[k].movement == "entry"]
    if len(entries) > 1:
        # A two-lane roundabout's entries (the outer one first): the SDV keeps to the outer lane.
        ahead = [k for k in ahead if k not in entries[1:]]
    dist = road_map.exit_distance
    return max(ahead, key=lambda k: (dist[k], k in road_map.main_lanes))


def default_next(road_map: RoadMap, succ: list[LaneIndex]) -> LaneIndex:
    """The way on of a vehicle whose planned movement a lane does not offer: straight on, else
    the first that is not a U-turn (a U-turn is only taken when chosen)."""
    lanes = road_map.lanes
    moves = [lanes[k].movement for k in succ]
    if "straight" in moves:
        return succ[moves.index("straight")]
    return next((k for k in succ if lanes[k].movement != "uturn"), succ[0])


def ring_next(road_map: RoadMap, v: RoutedVehicle, succ: list[LaneIndex]) -> LaneIndex | None:
    """At a roundabout's exit (``succ`` holds a ring lane), the way on of a vehicle that
    planned its exit: the exit when it is the planned one, else on along the ring; None for
    other successors or without a plan."""
    planned = getattr(v, "ring_exit", None)
    if planned is None:
        return None
    moves = [road_map.lanes[k].movement for k in succ]
    if "ring" not in moves:
        return None
    return planned if planned in succ else succ[moves.index("ring")]


class Router:
    """Routing on one ``RoadMap``.

    Args:
        road_map: the map (lane graph, main lanes, distances to the exits).
        config: the scenario's traffic configuration (turn weights, lane changes).
        rng: the generator the draws come from (shared with the simulation: the draw order is
            part of a scene's determinism).
        dt: time step of the simulation [s].
    """

    def __init__(
        self, road_map: RoadMap, config: TrafficConfig, rng: np.random.Generator, dt: float
    ) -> None:
        self.map = road_map
        self.config = config
        self.rng = rng
        self.dt = float(dt)
        self.lane_changes = bool(config.lane_changes)
        self._movements: dict[LaneIndex, list[str]] = {}
        # The map's ring exits by ring lane and the ring an entry leads onto (static).
        self._exits: dict[LaneIndex, list[LaneIndex]] = {}
        self._entry_ring: dict[LaneIndex, LaneIndex | None] = {}

    def lane_info(self, idx: LaneIndex) -> LaneInfo:
        """The map's metadata of lane ``idx``."""
        return self.map.lanes[idx]

    def choose_next(self, v: RoutedVehicle, idx: LaneIndex) -> LaneIndex | None:
        """The lane ``v`` takes after lane ``idx`` (None at exits and ending lanes).

        Sets ``v.movement`` to the movement chosen for the next junction (None once ``idx``
        is the junction lane itself).
        """
        info = self.map.lanes[idx]
        succ = info.successors
        if info.junction and info.movement in ("left", "right", "straight", "uturn", "entry"):
            v.movement = None
        if not succ:
            return None
        if (
            info.movement == "entry"
            and not v.is_ego
            and v.ring_exit is None
            and self.map.lanes[succ[0]].movement == "ring"
        ):
            # Onto the ring. (A two-lane roundabout's exit is planned where its entries part,
            # :meth:`_pick_entry`; the inner entry's first part leads to its second.)
            v.ring_exit = self._plan_ring_exit(succ[0])
        if len(succ) == 1:
            return succ[0]
        return self._pick(v, idx, succ, commit=True)

    def _pick(
        self, v: RoutedVehicle, idx: LaneIndex, succ: list[LaneIndex], *, commit: bool
    ) -> LaneIndex | None:
        """The way on among the successors ``succ`` (two or more) of lane ``idx``: the ego's
        toward the far exit, a roundabout's planned exit (else a draw), straight on for long
        vehicles, else the planned movement's (drawn now if not yet). ``commit``: this is the
        choice itself (:meth:`choose_next`: it records the movement, takes the planned exit
        off the plan and draws on the ring); without it, the choice foreseen (None where it
        will be a draw of its own: a roundabout's exit or ring without a plan)."""
        lanes = self.map.lanes
        if v.is_ego:
            best = sdv_next(self.map, succ)
            if commit:
                v.movement = lanes[best].movement
            return best
        moves = [lanes[k].movement for k in succ]
        if all(m == "entry" for m in moves):  # a two-lane roundabout's outer and inner entries
            return self._pick_entry(v, succ, commit=commit)
        if "ring" in moves:  # roundabout: leave at the planned exit, else draw
            planned = ring_next(self.map, v, succ)
            if planned is not None or not commit:
                if commit and planned == v.ring_exit:
                    v.ring_exit = None
                return planned
            want = "exit" if self.rng.random() < 0.45 else "ring"
            return succ[moves.index(want)] if want in moves else succ[0]
        if v.LENGTH > LONG_VEHICLE and "straight" in moves:
            if commit:
                v.movement = "straight"  # trucks and buses keep to the main roads
            return succ[moves.index("straight")]
        self.plan_movement(v, idx)
        if v.movement in moves:
            return succ[moves.index(v.movement)]
        return default_next(self.map, succ)

    def _ring_exits(self, ring0: LaneIndex) -> list[LaneIndex]:
        """The exits of the ring that ring lane ``ring0`` is on, in driving order from it
        (cached: the map does not change)."""
        exits = self._exits.get(ring0)
        if exits is None:
            exits = self._exits[ring0] = self._ring_exits_uncached(ring0)
        return exits

    def _ring_exits_uncached(self, ring0: LaneIndex) -> list[LaneIndex]:
        lanes = self.map.lanes
        exits: list[LaneIndex] = []
        lane = ring0
        for _ in range(64):
            succ = lanes[lane].successors
            exits += [k for k in succ if lanes[k].movement == "exit"]
            ring = [k for k in succ if lanes[k].movement == "ring"]
            if not ring or ring[0] == ring0:
                break
            lane = ring[0]
        return exits

    def _ring_of_entry(self, entry: LaneIndex) -> LaneIndex | None:
        """The ring lane an entry (a chain of ``entry`` lanes) leads onto (cached)."""
        if entry in self._entry_ring:
            return self._entry_ring[entry]
        lanes = self.map.lanes
        lane, ring = entry, None
        for _ in range(8):
            succ = lanes[lane].successors
            if not succ:
                break
            if lanes[succ[0]].movement == "ring":
                ring = succ[0]
                break
            lane = succ[0]
        self._entry_ring[entry] = ring
        return ring

    def _pick_entry(
        self, v: RoutedVehicle, succ: list[LaneIndex], *, commit: bool
    ) -> LaneIndex | None:
        """Where a two-lane roundabout's entries part (``succ``: the outer one first): the
        exit is drawn here, as on a single-lane ring (:meth:`_plan_ring_exit`, from the outer
        ring), and the first two exits are taken from the outer lane, later ones (left turns,
        U-turns) from the inner one, at the same arm. Without ``commit``: the entry of a plan
        already drawn, else None."""
        if v.ring_exit is None and not commit:
            return None
        rings = [self._ring_of_entry(k) for k in succ]
        exits = [self._ring_exits(r) if r is not None else [] for r in rings]
        if v.ring_exit is not None:
            for k, ex in zip(succ, exits):
                if v.ring_exit in ex:
                    return k
            if not commit:
                return None
        outer = exits[0]
        planned = self._plan_ring_exit(rings[0]) if rings[0] is not None else None
        if planned is None or planned not in outer:
            return succ[0]
        n = outer.index(planned)
        lane = 0 if n < 2 or len(succ) < 2 or len(exits[1]) != len(outer) else 1
        v.ring_exit = exits[lane][n]
        return succ[lane]

    def _plan_ring_exit(self, ring0: LaneIndex) -> LaneIndex | None:
        """The exit a vehicle entering a roundabout on ring lane ``ring0`` leaves by: the
        exits in driving order get the scenario's turn weights (the first ``right``, the last
        before the vehicle's own arm ``left``, those between ``straight``); its own arm's
        exit, a U-turn, gets the ``uturn`` weight (0 where the scenario has none)."""
        exits = self._ring_exits(ring0)
        if len(exits) < 2:
            return exits[0] if exits else None
        turns = self.config.turns
        n = len(exits) - 1  # the last one is the vehicle's own arm
        w = [turns.get("straight", 0.0)] * n
        w[0] = turns.get("right", 0.0)
        if n > 1:
            w[-1] = turns.get("left", 0.0)
        w.append(turns.get("uturn", 0.0))
        p = np.asarray(w, dtype=np.float64)
        if p[:n].sum() <= 0:
            p[:n] = 1.0
        return exits[int(self.rng.choice(len(exits), p=p / p.sum()))]

    def plan_movement(self, v: RoutedVehicle, idx: LaneIndex) -> None:
        """Draw ``v.movement`` for the junction after lane ``idx`` (from the movements its road
        offers, weighted by the scenario's turns) unless one of them is drawn already."""
        available = self._road_movements(idx)
        if v.movement is not None and v.movement in available:
            return
        w = np.array([self.config.turns.get(mv, 0.0) for mv in available])
        if w.sum() <= 0:
            w = np.ones(len(available))
        v.movement = available[int(self.rng.choice(len(available), p=w / w.sum()))]

    def _way_on(self, v: RoutedVehicle, idx: LaneIndex) -> LaneIndex | None:
        """The lane ``v`` will take after lane ``idx`` of the road before its next junction,
        as :meth:`choose_next` will choose it (:meth:`_pick` without committing)."""
        succ = self.map.lanes[idx].successors
        if len(succ) <= 1:
            return succ[0] if succ else None
        return self._pick(v, idx, succ, commit=False)

    def _road_movements(self, idx: LaneIndex) -> list[str]:
        """Movements offered by any lane of the road of ``idx`` (in lane and successor order,
        for determinism; kept per lane: the map does not change)."""
        out = self._movements.get(idx)
        if out is None:
            out = []
            for side in self.map.network.all_side_lanes(idx):
                for k in self.map.lanes[side].successors:
                    mv = self.map.lanes[k].movement
                    if mv not in out:
                        out.append(mv)
            self._movements[idx] = out
        return out

    def wanted_lanes(self, v: RoutedVehicle) -> list[int] | None:
        """Lane ids of v's road that lead where v goes, when v is not on one (else None)."""
        idx = v.lane_index
        info = self.map.lanes[idx]
        sides = self.map.network.all_side_lanes(idx)
        if v.movement is not None:
            good = [
                s[2]
                for s in sides
                if any(
                    self.map.lanes[k].movement == v.movement for k in self.map.lanes[s].successors
                )
            ]
            if good and idx[2] not in good:
                return good
        if info.ending or (not info.successors and not info.exit):
            good = [
                s[2]
                for s in sides
                if not self.map.lanes[s].ending
                and (self.map.lanes[s].successors or self.map.lanes[s].exit)
            ]
            return good or None
        return None

    def keeps_route(self, v: RoutedVehicle, side: LaneIndex) -> bool:
        """A discretionary lane change to ``side`` keeps v's planned movement possible."""
        info = self.map.lanes[side]
        if info.ending:
            return False
        if v.movement is None:
            return True
        return any(self.map.lanes[k].movement == v.movement for k in info.successors)

    def lane_end_acceleration(self, v: RoutedVehicle) -> float:
        """Braking for the end of an ending lane and for slower lanes ahead (turns) [m/s^2];
        ``inf`` when there is nothing to brake for."""
        net = self.map.network
        idx = v.target_lane_index
        lane = net.get_lane(idx)
        s, _ = lane.local_coordinates(v.position)
        dist = lane.length - s - v.LENGTH / 2
        acc = math.inf
        info = self.map.lanes[idx]
        if info.ending or (not info.successors and not info.exit):
            acc = idm_stop_acceleration(v, dist - 0.5)
        nxt = v.next_lane
        ahead = dist
        for _ in range(3):
            if nxt is None or ahead > 80.0:
                break
            limit = net.get_lane(nxt).speed_limit
            if limit is not None and v.speed > limit:
                acc = min(acc, (limit**2 - v.speed**2) / (2 * max(ahead, 1.0)))
            ninfo = self.map.lanes[nxt]
            ahead += ninfo.length
            if ninfo.junction:
                # Past the next junction the way on is not planned yet.
                nxt = ninfo.successors[0] if len(ninfo.successors) == 1 else None
            else:
                # Up to it, the movement there decides (drawn now if not yet: a turn's
                # lower speed is braked for from the lane before the approach already).
                nxt = self._way_on(v, nxt)
        return acc
