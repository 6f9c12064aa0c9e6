"""Vulnerable road users and traffic lights in the tick loop: what the traffic simulation calls.

:class:`RoadUsers` holds a simulation's traffic lights (``signals``), pedestrians
(``pedestrians``) and the stop zones (``stops``), places the pedestrians and cyclists
(``cyclists``), and per tick: sets the lights (before the conflict resolver runs, so that green
arms go first: the resolver reads their ranks through ``signals.priority``), makes the vehicles
stop at red and yellow lights they can still stop at comfortably and before crossings pedestrians
use (after it), steps the pedestrians once the vehicles have moved and logs them. The walk
network and the zone stations depend only on the map and are built once per map.
"""

from __future__ import annotations

import math
import weakref
from typing import Any, Protocol

import numpy as np

from scenegym.maps.crosswalks import CROSSWALK_WIDTH
from scenegym.maps.generate import RoadMap
from scenegym.maps.lanes import LaneIndex
from scenegym.scenario import TrafficConfig
from scenegym.traffic.actors import Actor, sample_size
from scenegym.traffic.conflicts import boxes_overlap
from scenegym.traffic.cyclists import Cyclist
from scenegym.traffic.pedestrians import PedestrianCrowd, WalkNetwork
from scenegym.traffic.signals import GREEN, SignalController
from scenegym.traffic.stops import (
    COMFORT_STOP,
    VEHICLE_REACH,
    StopZones,
    required_deceleration,
    stop_acceleration,
    stop_line_boxes,
)
from scenegym.traffic.vehicles import PullOutVehicle, SceneVehicle

__all__ = ["RoadUsers", "SimulationHost"]

#: Walk networks and zone stations per map (they depend on the map only).
_NETWORKS: weakref.WeakKeyDictionary[RoadMap, tuple[StopZones, WalkNetwork]] = (
    weakref.WeakKeyDictionary()
)

PROBE_TIME = 1.5  # [s] vehicles look this far ahead for pedestrians in the road
PULLOUT_PROBE_SPEED = 2.0  # [m/s] pull-outs and park-ins look at least this fast ahead
KEEP_CLEAR_REACH = 25.0  # [m] the keep-clear rule looks at crosswalks this close ahead


class SimulationHost(Protocol):
    """What :class:`RoadUsers` uses of the traffic simulation."""

    map: RoadMap
    road: Any
    actors: dict[int, Actor]
    vehicles: dict[int, SceneVehicle]
    parked_ids: list[int]
    frame: int
    dt: float

    def _new_actor(
        self, cls: str, kind: str, size: tuple[float, float, float] | None = None
    ) -> Actor: ...

    def _attach(self, v: SceneVehicle, actor: Actor, lane_index: LaneIndex) -> None: ...

    def _clear(self, box: np.ndarray, margin_long: float, margin_lat: float) -> bool: ...

    def _parked_box(self, aid: int) -> np.ndarray: ...


def _set_yield(v: SceneVehicle, acc: float) -> None:
    acc = float(max(acc, -v.MAX_BRAKE))
    v.yield_acc = acc if v.yield_acc is None else min(v.yield_acc, acc)


def _networks(road_map: RoadMap) -> tuple[StopZones, WalkNetwork]:
    cached = _NETWORKS.get(road_map)
    if cached is None:
        zones = StopZones(road_map)
        cached = _NETWORKS[road_map] = (zones, WalkNetwork(road_map, zones))
    return cached


class RoadUsers:
    """Lights, pedestrians and cyclists of one simulation; deterministic in ``seed``.

    Args:
        road_map: the map.
        config: the scenario's traffic (densities, light probability and cycle).
        seed: the simulation's seed (the draws here have their own streams).
        dt: time step [s].
    """

    def __init__(self, road_map: RoadMap, config: TrafficConfig, seed: int, dt: float) -> None:
        self.map = road_map
        self.config = config
        self.dt = float(dt)
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x767275]))
        self.signals = SignalController(
            road_map,
            float(config.signals),
            tuple(config.signal_cycle),  # type: ignore[arg-type]
            np.random.default_rng(np.random.SeedSequence([int(seed), 0x736967])),
        )
        self.active = config.pedestrians > 0 or config.cyclists > 0 or config.cyclist_spawn_rate > 0
        self.active = self.active or bool(self.signals.plans)
        self.zones: StopZones | None = None
        self.crowd: PedestrianCrowd | None = None
        if self.active:
            self.zones, net = _networks(road_map)
            self.crowd = PedestrianCrowd(
                net, self.signals, self.rng, float(config.midblock_crossing), self.dt
            )
        # Stop lines of the signalised arms: lane -> station.
        self.stop_lines: dict[tuple[int, int], dict[LaneIndex, float]] = {}
        for j in self.signals.plans:
            site = road_map.junctions[j]
            for k, lanes in enumerate(site.approach):
                cw = site.crosswalks[k]
                line: dict[LaneIndex, float] = {}
                if cw >= 0 and self.zones is not None:
                    line = self.zones.entries(road_map.crosswalks[cw].box, set(lanes))
                for idx in lanes:
                    line.setdefault(idx, road_map.lanes[idx].length - 0.3)
                self.stop_lines[(j, k)] = line
        self._decided: dict[tuple[int, int, int], bool] = {}  # (vehicle, junction, arm) -> stops
        # (vehicle, lane, station) -> whether it waits before that crosswalk (keep-clear rule).
        self._keep_clear_decided: dict[tuple[int, LaneIndex, float], bool] = {}
        # Lane -> stations where its vehicles reach a crosswalk (the keep-clear rule).
        self.crosswalk_stations: dict[LaneIndex, list[float]] = {}
        if self.zones is not None:
            for c in road_map.crosswalks:
                for idx, st in self.zones.entries(c.box).items():
                    self.crosswalk_stations.setdefault(idx, []).append(st)

    def light_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """The stop lines of the signalised arms as lane strips (:func:`stop_line_boxes`):
        float64 ``[N, 5]`` boxes and int64 ``[N]`` the column of each box's arm in the lights
        log (``signals.arms`` order)."""
        return stop_line_boxes(self.map, [self.stop_lines[jk] for jk in self.signals.arms])

    @property
    def pedestrian_ids(self) -> list[int]:
        return list(self.crowd.peds) if self.crowd is not None else []

    # -- placement ------------------------------------------------------------------------

    def populate(self, sim: SimulationHost) -> None:
        """Place the cyclists on the curb lanes and the pedestrians on the sidewalks."""
        cfg = self.config
        if cfg.cyclists > 0:
            spacing = 100.0 / cfg.cyclists
            for idx, info in self.map.lanes.items():
                if info.junction or info.ending or idx[2] != 0 or info.length < 15.0:
                    continue
                s = float(self.rng.uniform(0.0, spacing))
                while s < info.length - 5.0:
                    self._place_cyclist(sim, idx, s)
                    s += spacing * float(self.rng.uniform(0.6, 1.4))
        if self.crowd is not None and cfg.pedestrians > 0:
            total = self.crowd.net.total_length
            n = int(self.rng.poisson(cfg.pedestrians * total / 100.0))
            n_stand = int(round(n * cfg.pedestrian_standing))
            obstacles = [sim._parked_box(i) for i in sim.parked_ids]
            obstacles += [_box_of(v) for v in sim.road.vehicles]

            def new_id(size: tuple[float, float, float]) -> int:
                return sim._new_actor("pedestrian", "pedestrian", size).actor_id

            self.crowd.populate(n - n_stand, n_stand, new_id, np.array(obstacles).reshape(-1, 5))

    def _place_cyclist(self, sim: SimulationHost, idx: LaneIndex, s: float) -> bool:
        size = sample_size("cyclist", self.rng)
        lane = self.map.lanes[idx].lane
        half = float(lane.width_at(0.0)) / 2
        lat = -(half - size[1] / 2 - 0.35)
        p = lane.position(s, lat)
        box = np.array([p[0], p[1], size[0], size[1], float(lane.heading_at(s))])
        if s <= size[0] / 2 + 0.5 or not sim._clear(box, 4.0, 0.3):
            return False
        actor = sim._new_actor("cyclist", "cyclist", size)
        speed = float(self.rng.uniform(3.0, 5.0))
        v = Cyclist(sim.road, p, lane.heading_at(s), speed, target_lane_index=idx)
        sim._attach(v, actor, idx)
        v.set_cyclist(self.rng)
        v.position = lane.position(s, v.keep_offset(idx))
        return True

    def spawn(self, sim: SimulationHost) -> None:
        """Cyclists entering the map at entry curb lanes."""
        rate = self.config.cyclist_spawn_rate / 60.0
        if rate <= 0:
            return
        for idx in self.map.entries:
            if idx[2] != 0 or self.rng.random() >= rate * self.dt:
                continue
            self._place_cyclist(sim, idx, 1.5)

    # -- the tick -------------------------------------------------------------------------

    def before_resolve(self, t: float) -> None:
        """Set the lights to time ``t`` [s] (and so the right of way of the junction lanes that
        the conflict resolver reads through ``signals.priority``)."""
        self.signals.update(t)
        if self._decided:
            for key in [k for k in self._decided if self.signals.state(k[1], k[2]) == GREEN]:
                del self._decided[key]

    def after_resolve(self, vehicles: list[SceneVehicle]) -> None:
        """Lower the vehicles' ``yield_acc`` for red lights and occupied crossings."""
        zones = self.zones
        if zones is None:
            return
        lane_vs = [v for v in vehicles if not isinstance(v, PullOutVehicle)]
        chains = {id(v): zones.chain(v) for v in lane_vs}
        # Which vehicles' ways pass each lane: a stop line is measured only for those.
        on_lane: dict[LaneIndex, list[int]] = {}
        for n, v in enumerate(lane_vs):
            for idx, _ in chains[id(v)]:
                on_lane.setdefault(idx, []).append(n)
        for j, k in self.signals.stopping_arms():
            line = self.stop_lines[(j, k)]
            near = sorted({n for idx in line for n in on_lane.get(idx, ())})
            for v in (lane_vs[n] for n in near):
                d = zones.distance(chains[id(v)], line)
                if d is None or d < 0:
                    continue
                key = (v.actor_id, j, k)
                stops = self._decided.get(key)
                if stops is None:
                    speed = max(float(v.speed), 0.0)
                    stops = required_deceleration(speed, d, 0.3) <= COMFORT_STOP
                    self._decided[key] = stops
                if stops:
                    _set_yield(v, stop_acceleration(v, d))
        self._keep_clear(lane_vs, chains)
        crowd = self.crowd
        if crowd is None or not crowd.peds:
            return
        for c in crowd.occupied():
            near = sorted({n for idx in c.entries for n in on_lane.get(idx, ())})
            for v in (lane_vs[n] for n in near):
                d = zones.distance(chains[id(v)], c.entries)
                if d is None or d < -0.3:
                    continue
                _set_yield(v, stop_acceleration(v, d))
        self._maneuvers_yield(vehicles)
        # Safety net: pedestrians in the road right ahead of a vehicle.
        road_peds = [p for p in crowd.peds.values() if p.mode == "cross"]
        if not road_peds or not vehicles:
            return
        pboxes = np.array([p.box() for p in road_peds])
        for v in vehicles:
            speed = max(float(v.speed), 0.0)
            reach = 1.5 + speed * PROBE_TIME + speed**2 / (2 * COMFORT_STOP)
            u = np.array([math.cos(v.heading), math.sin(v.heading)])
            near = np.linalg.norm(pboxes[:, :2] - v.position, axis=1) < reach + v.LENGTH
            if not near.any():
                continue
            centre = v.position + u * (v.LENGTH / 2 + reach / 2)
            probe = np.array([centre[0], centre[1], reach, v.WIDTH + 0.6, v.heading])
            hit = boxes_overlap(probe[None], pboxes[near])
            if not hit.any():
                continue
            ahead = (pboxes[near][hit, :2] - v.position) @ u
            d = float(ahead.min()) - v.LENGTH / 2 - 0.6
            _set_yield(v, stop_acceleration(v, d + 0.8))

    def _maneuvers_yield(self, vehicles: list[SceneVehicle]) -> None:
        """Pull-outs and park-ins stop for pedestrians on their paths (a driveway's crosses the
        sidewalk): the path ahead, within the stopping distance and ``PROBE_TIME`` of travel,
        is probed every 0.5 m against every pedestrian's box."""
        assert self.crowd is not None
        moves = [v for v in vehicles if isinstance(v, PullOutVehicle)]
        if not moves:
            return
        pboxes = np.array([p.box() for p in self.crowd.peds.values()])
        for v in moves:
            speed = max(float(v.speed), 0.0)
            reach = (
                1.5 + max(speed, PULLOUT_PROBE_SPEED) * PROBE_TIME + speed**2 / (2 * COMFORT_STOP)
            )
            near = np.linalg.norm(pboxes[:, :2] - v.position, axis=1) < reach + v.LENGTH
            if not near.any():
                continue
            ahead = np.arange(0.0, reach + 0.25, 0.5)
            pos, h = v.pose_at(v.path_pos + ahead)
            probe = np.column_stack(
                [pos, np.full(len(h), v.LENGTH + 0.6), np.full(len(h), v.WIDTH + 0.6), h]
            )
            hit = boxes_overlap(probe[:, None, :], pboxes[near][None, :, :]).any(1)
            if hit.any():
                # Stop with the front short of the probe box that first touches a pedestrian.
                _set_yield(v, stop_acceleration(v, float(ahead[int(np.argmax(hit))])))

    def _keep_clear(self, vehicles: list[SceneVehicle], chains: dict[int, list]) -> None:
        """Vehicles do not stop on a crosswalk: one that could not clear it behind a slow
        vehicle standing beyond its entry waits before it, when it can still stop there
        comfortably (decided when the rule first applies, kept while it applies)."""
        if not vehicles:
            self._keep_clear_decided = {}
            return
        depth = CROSSWALK_WIDTH + 2 * VEHICLE_REACH
        # Only slow vehicles can hold one up: the tests below run on them alone.
        slow_idx = np.flatnonzero([float(v.speed) <= 1.5 for v in vehicles])
        waiting: dict[tuple[int, LaneIndex, float], bool] = {}
        if not len(slow_idx):
            self._keep_clear_decided = waiting
            return
        pos = np.array([vehicles[i].position for i in slow_idx.tolist()])
        length = np.array([vehicles[i].LENGTH for i in slow_idx.tolist()])
        for k, v in enumerate(vehicles):
            d = None
            where: tuple[LaneIndex, float] | None = None
            for idx, base in chains[id(v)]:
                for st in self.crosswalk_stations.get(idx, ()):
                    dd = base + st
                    if 0.0 <= dd <= KEEP_CLEAR_REACH and (d is None or dd < d):
                        d, where = dd, (idx, st)
            if d is None or where is None:
                continue
            u = np.array([math.cos(v.heading), math.sin(v.heading)])
            rel = pos - v.position
            lon = rel @ u
            lat = rel[:, 1] * u[0] - rel[:, 0] * u[1]
            gap = lon - (length + v.LENGTH) / 2
            ahead = (lon > 0) & (np.abs(lat) < 1.6) & (gap < d + depth + v.LENGTH + 8.0)
            ahead &= slow_idx != k
            if not ahead.any():
                continue
            g = float(gap[ahead].min())
            if g > d and g - v.min_gap < d + depth + v.LENGTH:
                # Decided once per crosswalk (as at a yellow light): a vehicle that can no
                # longer stop comfortably before the crosswalk follows its leader onto it
                # (the followers' gap keeps it clear of the leader) rather than brake hard.
                key = (v.actor_id, *where)
                stops = self._keep_clear_decided.get(key)
                if stops is None:
                    speed = max(float(v.speed), 0.0)
                    stops = required_deceleration(speed, d, 0.3) <= COMFORT_STOP
                waiting[key] = stops
                if stops:
                    _set_yield(v, stop_acceleration(v, d))
        self._keep_clear_decided = waiting

    def after_step(self, sim: SimulationHost) -> None:
        """Step the pedestrians (the vehicles have moved)."""
        if self.crowd is None or not self.crowd.peds:
            return
        boxes = [_box_of(v) for v in sim.road.vehicles]
        boxes += [sim._parked_box(i) for i in sim.parked_ids]
        vboxes = np.array(boxes).reshape(-1, 5)
        self.crowd.step(list(sim.road.vehicles), vboxes)

    def log(self, sim: SimulationHost) -> None:
        """Write the pedestrians' boxes and speeds of frame ``sim.frame``."""
        if self.crowd is None:
            return
        f = sim.frame
        for aid, p in self.crowd.peds.items():
            a = sim.actors[aid]
            a.boxes[f] = p.box()
            a.speeds[f] = p.speed_now

    def remove_pedestrian(self, aid: int) -> None:
        if self.crowd is not None:
            self.crowd.peds.pop(aid, None)

    def finish(self) -> None:
        """End of the run (the lights leave the map as it was)."""
        self.signals.restore()


def _box_of(v: SceneVehicle) -> np.ndarray:
    return np.array([v.position[0], v.position[1], v.LENGTH, v.WIDTH, float(v.heading)])
