"""The traffic simulation of one scene: highway-env vehicles on a generated map, logged at 10 Hz.

:class:`TrafficSimulation` populates the map (ego, initial traffic with per-vehicle drivers,
parked vehicles, pull-out and park-in schedules), runs the tick loop (spawn at entries, start
pull-outs and park-ins, resolve conflicts, let every vehicle act (IDM/MOBIL) and step, hand
finished pull-outs over, park finished park-ins, remove vehicles at exits, check that no two
boxes overlap, log every actor's box) and returns a :class:`TrafficLog`; it also
holds the error classes and :func:`offroad_frames`. If two boxes overlap,
:class:`CollisionError` is raised and the caller re-draws the traffic with the next attempt seed
(deterministically); ``repair=True`` (the last attempt) removes the vehicle that should have
yielded instead. Routing, conflicts and pull-outs live in their own modules.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import shapely

from scenegym.geometry import box_corners, wrap_angle_float
from scenegym.maps.generate import RoadMap
from scenegym.maps.lanes import LaneIndex, LaneInfo
from scenegym.scenario import TrafficConfig
from scenegym.scene import ACTOR_CLASSES
from scenegym.traffic.actors import ACTOR_SPECS, Actor, sample_class, sample_size
from scenegym.traffic.conflicts import ConflictResolver, boxes_overlap, overlapping_pairs
from scenegym.traffic.drivers import sample_driver
from scenegym.traffic.parkins import ParkInScheduler
from scenegym.traffic.pullouts import PullOutScheduler
from scenegym.traffic.routing import Router
from scenegym.traffic.vehicles import PullOutVehicle, SceneRoad, SceneVehicle
from scenegym.traffic.vru import RoadUsers

__all__ = [
    "Actor",
    "TrafficSimulation",
    "TrafficLog",
    "CollisionError",
    "OffroadError",
    "offroad_frames",
    "placement_margins",
]


def placement_margins(speed: float) -> tuple[float, float]:
    """``(longitudinal, lateral)`` margins [m] a vehicle placed at ``speed`` [m/s] keeps from
    every other box (a gap growing with the speed ahead and behind, a little room beside)."""
    return 2.0 + 0.6 * speed, 0.2


def _grown(box: np.ndarray, margin_long: float, margin_lat: float) -> np.ndarray:
    """``box`` ``(x, y, l, w, theta)`` grown by the margins on each side."""
    grown = np.array(box, dtype=np.float64)
    grown[2] += 2 * margin_long
    grown[3] += 2 * margin_lat
    return grown


class CollisionError(RuntimeError):
    """Two actor boxes overlap."""


class OffroadError(RuntimeError):
    """A moving actor left the drivable region."""


@dataclasses.dataclass
class TrafficLog:
    """Arrays of a simulated scene (``F`` frames, ``A`` actors, column order = actor id).

    Attributes:
        boxes: float64 ``[F, A, 5]``, NaN where not valid.
        valid: bool ``[F, A]``.
        speeds: float64 ``[F, A]``, NaN where not valid.
        parked: bool ``[A]``.
        classes: int64 ``[A]``.
        heights: float64 ``[A]``.
        actor_ids: int64 ``[A]``.
        maneuver: bool ``[F, A]``: entering or leaving parking, and standing in the slot before
            leaving or after entering it (allowed off the drivable region).
        kinds: actor kind per column.
        repairs: vehicles removed by the last-resort repair.
        lights: int8 ``[F, S]`` state of each signalised junction arm per frame (0 green,
            1 yellow, 2 red); ``light_arms`` names them as ``(junction, arm)``.
        light_boxes: float64 ``[N, 5]``: the lane strips ending at the stop lines of those arms
            (``scenegym.traffic.stops.stop_line_boxes``: front edge on the stop line, heading the
            direction of travel); ``light_box_arms`` int64 ``[N]``: each box's column in ``lights``.
    """

    boxes: np.ndarray
    valid: np.ndarray
    speeds: np.ndarray
    parked: np.ndarray
    classes: np.ndarray
    heights: np.ndarray
    actor_ids: np.ndarray
    maneuver: np.ndarray
    kinds: list[str]
    repairs: int = 0
    lights: np.ndarray | None = None
    light_arms: list[tuple[int, int]] = dataclasses.field(default_factory=list)
    light_boxes: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 5)))
    light_box_arms: np.ndarray = dataclasses.field(
        default_factory=lambda: np.zeros(0, dtype=np.int64)
    )


class TrafficSimulation:
    """Traffic on a ``RoadMap``; deterministic in ``(road_map, config, seed)``.

    Args:
        road_map: the map.
        config: the scenario's traffic configuration.
        seed: traffic seed.
        dt: time step [s].
        n_frames: frames to log (the horizon of pull-out scheduling).
        repair: remove a vehicle instead of raising on a collision or an off-road box.

    ``run`` first simulates ``config.warmup_s`` seconds without the ego (frames ``< 0``, not
    logged, overlaps of the placed traffic repaired silently), so that the log starts on
    settled traffic rather than on the placement; the ego enters at frame 0 at its start.
    """

    def __init__(
        self,
        road_map: RoadMap,
        config: TrafficConfig,
        seed: int,
        dt: float = 0.1,
        n_frames: int = 200,
        repair: bool = False,
    ) -> None:
        self.map = road_map
        self.config = config
        self.dt = float(dt)
        self.n_frames = int(n_frames)
        self.repair = repair
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x747266]))
        self.road = SceneRoad(
            road_map.network, np.random.default_rng(np.random.SeedSequence([int(seed), 0x686576]))
        )
        self.router = Router(road_map, config, self.rng, self.dt)
        self.users = RoadUsers(road_map, config, seed, self.dt)  # lights, pedestrians, cyclists
        self.conflicts = ConflictResolver(road_map, self.dt, priority=self.users.signals.priority)
        self.actors: dict[int, Actor] = {}
        self.vehicles: dict[int, SceneVehicle] = {}
        self.parked_ids: list[int] = []
        self.pullouts = PullOutScheduler(
            self.road, self.router, self.actors, self.parked_ids, self.vehicles
        )
        self.parkins = ParkInScheduler(
            self.road, self.router, self.actors, self.parked_ids, self.vehicles
        )
        self.frame = 0
        self.repairs = 0
        self._next_id = 0
        speed = road_map.section.speed_limit
        self.ego_speed = speed * config.ego_speed_factor
        self._drivable = road_map.layers.drivable
        shapely.prepare(self._drivable)

    def _new_actor(
        self, cls: str, kind: str, size: tuple[float, float, float] | None = None
    ) -> Actor:
        length, width, height = size if size is not None else sample_size(cls, self.rng)
        actor = Actor(self._next_id, cls, length, width, height, kind == "parked", kind)
        self.actors[actor.actor_id] = actor
        self._next_id += 1
        return actor

    def _make_vehicle(
        self, actor: Actor, lane_index: LaneIndex, s: float, speed: float
    ) -> SceneVehicle:
        lane = self.map.network.get_lane(lane_index)
        v = SceneVehicle(
            self.road,
            lane.position(s, 0.0),
            lane.heading_at(s),
            speed,
            target_lane_index=lane_index,
        )
        self._attach(v, actor, lane_index)
        if not self.map.lanes[lane_index].junction:
            # Start at the driver's lane-keeping offset.
            v.position = lane.position(s, v.keep_offset(lane_index))
        return v

    def _attach(self, v: SceneVehicle, actor: Actor, lane_index: LaneIndex) -> None:
        v.router = self.router
        v.actor_id = actor.actor_id
        v.actor_class = actor.cls
        v.height = actor.height
        v.is_ego = actor.kind == "ego"
        v.set_size(actor.length, actor.width)
        v.lane_index = lane_index
        v.lane = self.map.network.get_lane(lane_index)
        driver = sample_driver(actor.cls, self.config.speed_factor, self.rng)
        v.set_driver(driver, self.rng)
        limit = self.map.section.speed_limit
        v.target_speed = (
            self.ego_speed
            if v.is_ego
            else limit * driver.speed_factor * ACTOR_SPECS[actor.cls].speed_factor
        )
        v.set_target(lane_index)
        self.vehicles[actor.actor_id] = v
        self.road.vehicles.append(v)

    @staticmethod
    def _box_of(v: SceneVehicle) -> np.ndarray:
        return np.array(
            [v.position[0], v.position[1], v.LENGTH, v.WIDTH, wrap_angle_float(v.heading)]
        )

    def _parked_box(self, aid: int) -> np.ndarray:
        box = self.actors[aid].parked_box
        assert box is not None
        return box

    def _clear(self, box: np.ndarray, margin_long: float, margin_lat: float) -> bool:
        """No actor box (moving or parked) overlaps ``box`` grown by the margins."""
        grown = _grown(box, margin_long, margin_lat)
        others = [self._box_of(v) for v in self.road.vehicles]
        others += [self._parked_box(i) for i in self.parked_ids]
        if not others:
            return True
        others_a = np.array(others)
        return not bool(boxes_overlap(grown[None], others_a).any())

    def populate(self) -> None:
        """Place the ego, the initial traffic, the parked vehicles and schedule pull-outs."""
        rng = self.rng
        cfg = self.config
        m = self.map
        # The ego starts near the beginning of the map, on its main chain.
        start = m.start_lanes[int(rng.integers(len(m.start_lanes)))]
        ego = self._new_actor(sample_class({"car": 0.7, "suv": 0.3}, rng), "ego")
        self._make_vehicle(ego, start, 12.0 + ego.length / 2, self.ego_speed * 0.8)
        # Parked vehicles.
        for spot in m.parking_spots:
            if rng.random() >= cfg.parked_fraction:
                continue
            cls = sample_class({"car": 0.75, "suv": 0.25}, rng)
            size = sample_size(cls, rng)
            if size[0] > spot.length - 0.6 or size[1] > spot.width - 0.3:
                continue
            heading = (
                spot.heading
                if spot.kind == "strip"
                else spot.heading + math.pi * int(rng.integers(2))
            )
            jitter = float(rng.uniform(-0.25, 0.25))
            box = np.array(
                [
                    spot.x + jitter * math.cos(spot.heading),
                    spot.y + jitter * math.sin(spot.heading),
                    size[0],
                    size[1],
                    wrap_angle_float(heading),
                ]
            )
            if not self._clear(box, 0.3, 0.1):
                continue
            actor = self._new_actor(cls, "parked", size)
            actor.parked_box = box
            actor.spot = spot
            self.parked_ids.append(actor.actor_id)
        # Initial moving traffic on ordinary lanes.
        spacing = 100.0 / cfg.density if cfg.density > 0 else math.inf
        for idx, info in m.lanes.items():
            if info.ending or info.length < 8 or not math.isfinite(spacing):
                continue
            if info.junction and info.movement in ("left", "right", "uturn"):
                # Some vehicles start in the middle of a turn; the approach has the rest.
                if rng.random() > 0.8 or not info.successors:
                    continue
                s = float(rng.uniform(0.0, 0.2 * info.length))
                self._try_place(idx, info, s)
                continue
            if info.junction:
                continue
            s = float(rng.uniform(0.0, spacing))
            while s < info.length - 6.0:
                self._try_place(idx, info, s)
                s += spacing * float(rng.uniform(0.6, 1.4))
        self.pullouts.schedule(rng, self.n_frames * self.dt, cfg.pullouts)
        self.pullouts.schedule_lots(rng, self.n_frames * self.dt, cfg.lot_pullouts)
        self.pullouts.schedule_backouts(rng, self.n_frames * self.dt, cfg.backouts)
        self.parkins.schedule(rng, m.parking_spots, cfg.parkins, self.pullouts.plans)
        self.parkins.schedule_lots(rng, m.parking_spots, cfg.lot_parkins, m.lanes)
        self.users.populate(self)
        self.road.refresh()

    def _try_place(self, idx: LaneIndex, info: LaneInfo, s: float) -> None:
        """Place a vehicle at station ``s`` of lane ``idx`` if it is clear of everything."""
        rng = self.rng
        cls = sample_class(self.config.class_mix, rng)
        if (not info.long_ok or info.junction) and cls in ("truck", "bus"):
            cls = "car"
        size = sample_size(cls, rng)
        if s <= size[0] / 2 + 1.0 and not info.junction:
            return
        lane = info.lane
        speed = lane.speed_limit * float(rng.uniform(0.5, 0.8))
        p = lane.position(s, 0.0)
        box = np.array([p[0], p[1], size[0], size[1], wrap_angle_float(lane.heading_at(s))])
        if self._clear(box, *placement_margins(speed)):
            actor = self._new_actor(cls, "vehicle", size)
            self._make_vehicle(actor, idx, s, speed)

    def _spawn(self) -> None:
        cfg = self.config
        rate = cfg.spawn_rate / 60.0
        if rate <= 0:
            return
        for idx in self.map.entries:
            if self.rng.random() >= rate * self.dt:
                continue
            cls = sample_class(cfg.class_mix, self.rng)
            if not self.map.lanes[idx].long_ok and cls in ("truck", "bus"):
                cls = "car"
            size = sample_size(cls, self.rng)
            lane = self.map.network.get_lane(idx)
            s = size[0] / 2 + 0.5
            speed = lane.speed_limit * float(self.rng.uniform(0.6, 0.8))
            p = lane.position(s, 0.0)
            box = np.array([p[0], p[1], size[0], size[1], wrap_angle_float(lane.heading_at(s))])
            # Room ahead for the vehicle to brake behind whatever is there.
            probe = box.copy()
            ahead = 4.0 + speed * 1.2
            probe[:2] += (ahead / 2) * np.array([math.cos(box[4]), math.sin(box[4])])
            probe[2] += ahead
            if not self._clear(probe, 2.0, 1.5):  # lane changers beside the entry too
                continue
            actor = self._new_actor(cls, "vehicle", size)
            self._make_vehicle(actor, idx, s, speed)

    def _attach_existing(self, v: SceneVehicle, actor: Actor, lane_index: LaneIndex) -> None:
        v.router = self.router
        v.actor_id = actor.actor_id
        v.actor_class = actor.cls
        v.height = actor.height
        v.set_size(actor.length, actor.width)
        driver = sample_driver(actor.cls, self.config.speed_factor, self.rng)
        v.set_driver(driver, self.rng)
        v.target_speed = self.map.section.speed_limit * driver.speed_factor
        v.set_target(lane_index)
        self.vehicles[actor.actor_id] = v

    def _remove(self, v: SceneVehicle) -> None:
        self.road.vehicles.remove(v)
        del self.vehicles[v.actor_id]
        self.conflicts.forget(v.actor_id)

    def _removals(self) -> None:
        for v in list(self.road.vehicles):
            if isinstance(v, PullOutVehicle):
                continue
            info = self.map.lanes[v.target_lane_index]
            s, _ = info.lane.local_coordinates(v.position)
            if info.exit and s + v.LENGTH / 2 > info.length - 0.3 and not v.is_ego:
                self._remove(v)
                continue
            if (info.ending or (not info.successors and not info.exit)) and v.speed < 0.2:
                v.stuck_time += self.dt
                if v.stuck_time > 8.0 and not v.is_ego:  # a dead end: give up
                    self._remove(v)
            else:
                v.stuck_time = 0.0

    def _log(self) -> None:
        f = self.frame
        for aid, v in self.vehicles.items():
            a = self.actors[aid]
            a.boxes[f] = self._box_of(v)
            a.speeds[f] = float(v.speed)
            if isinstance(v, PullOutVehicle):
                a.maneuver.add(f)
        for aid in self.parked_ids:
            a = self.actors[aid]
            a.boxes[f] = self._parked_box(aid)
            a.speeds[f] = 0.0
        self.users.log(self)

    def _check(self) -> None:
        ids = list(self.vehicles) + self.parked_ids + self.users.pedestrian_ids
        boxes = np.array([self.actors[i].boxes[self.frame] for i in ids])
        pairs = overlapping_pairs(boxes)
        if len(pairs) == 0:
            return
        # In the warm-up (frames < 0, never logged) an overlap of the placed traffic is always
        # repaired: the vehicle leaves before the log starts, so no redraw and no visible repair.
        warmup = self.frame < 0
        if not (self.repair or warmup):
            a, b = ids[pairs[0][0]], ids[pairs[0][1]]
            raise CollisionError(f"actors {a} and {b} overlap at frame {self.frame}")
        for p, q in pairs:
            a, b = ids[p], ids[q]
            peds = [x for x in (a, b) if x in self.users.pedestrian_ids]
            if peds:  # a pedestrian gives way (is removed) first
                del self.actors[peds[0]].boxes[self.frame]
                self.users.remove_pedestrian(peds[0])
                self.repairs += 0 if warmup else 1
                continue
            cand = [x for x in (a, b) if x in self.vehicles and not self.vehicles[x].is_ego]
            if not cand:
                continue
            va = [self.vehicles[x] for x in cand]
            victim = min(va, key=self.conflicts.right_of_way)
            if victim.actor_id in self.vehicles:
                del self.actors[victim.actor_id].boxes[self.frame]
                self._remove(victim)
                self.repairs += 0 if warmup else 1

    def tick(self) -> None:
        """Advance one time step and log the new frame."""
        self._spawn()
        self.users.spawn(self)
        self.pullouts.start(self.frame * self.dt)
        if self.frame >= 0:  # no park-in starts in the warm-up: it would end unseen
            self.parkins.update()
        self.road.refresh()
        self.users.before_resolve(self.frame * self.dt)
        self.conflicts.resolve(self.road.vehicles)
        self.users.after_resolve(self.road.vehicles)
        self.road.act()
        self.road.step(self.dt)
        self.pullouts.finish(self._attach_existing)
        self.parkins.finish()
        self._removals()
        self.users.after_step(self)
        self.road.refresh()
        self.frame += 1
        self._log()
        self._check()

    def run(self) -> TrafficLog:
        """Populate, warm up (``config.warmup_s``), simulate ``n_frames`` frames and return
        the log."""
        self.populate()
        warmup = int(round(self.config.warmup_s / self.dt))
        ego = None
        if warmup > 0:
            ego = self._lift_ego()
        self.frame = -warmup
        self._log()
        self._check()
        for _ in range(warmup):
            self.tick()
        if ego is not None:
            self._place_ego(*ego)
            self._log()
            self._check()
        for _ in range(self.n_frames - 1):
            self.tick()
        self.users.finish()
        return self.to_log()

    def _lift_ego(self) -> tuple[Actor, LaneIndex, float, float]:
        """Take the ego off the road for the warm-up; returns what :meth:`_place_ego` needs."""
        v = next(v for v in self.road.vehicles if v.is_ego)
        actor = self.actors[v.actor_id]
        lane = self.map.network.get_lane(v.lane_index)
        s, _ = lane.local_coordinates(v.position)
        self._remove(v)
        return actor, v.lane_index, float(s), float(v.speed)

    def _place_ego(self, actor: Actor, lane_index: LaneIndex, s: float, speed: float) -> None:
        """Put the ego back at its start at the end of the warm-up (frame 0). Vehicles in its
        way (their boxes within the placement margins of the ego's, or behind it on its start
        lane) leave the scene: they have no frame from 0 on."""
        lane = self.map.network.get_lane(lane_index)
        p = lane.position(s, 0.0)
        box = np.array([p[0], p[1], actor.length, actor.width, float(lane.heading_at(s))])
        grown = _grown(box, *placement_margins(speed))
        for v in list(self.road.vehicles):
            behind = v.lane_index == lane_index and (
                lane.local_coordinates(v.position)[0] < s + actor.length / 2
            )
            if behind or bool(boxes_overlap(grown[None], self._box_of(v)[None])[0]):
                self.actors[v.actor_id].boxes.pop(self.frame, None)
                self.actors[v.actor_id].speeds.pop(self.frame, None)
                self._remove(v)
        self._make_vehicle(actor, lane_index, s, speed)

    def to_log(self) -> TrafficLog:
        """The log of the ``n_frames`` frames simulated so far (columns in actor id order)."""
        f = self.n_frames
        # The warm-up's frames (< 0) are not logged, nor actors that left during it.
        ids = sorted(i for i, act in self.actors.items() if any(fr >= 0 for fr in act.boxes))
        a = len(ids)
        boxes = np.full((f, a, 5), np.nan)
        speeds = np.full((f, a), np.nan)
        maneuver = np.zeros((f, a), dtype=bool)
        for col, aid in enumerate(ids):
            act = self.actors[aid]
            logged = [fr for fr in act.boxes if 0 <= fr < f]
            for fr in logged:
                boxes[fr, col] = act.boxes[fr]
                speeds[fr, col] = act.speeds[fr]
            for fr in act.maneuver:
                if 0 <= fr < f:
                    maneuver[fr, col] = True
            if act.kind == "pullout" and act.maneuver:
                # Standing in its slot before leaving: still part of the parking manoeuvre.
                last = max(act.maneuver)
                for fr in logged:
                    if fr <= last:
                        maneuver[fr, col] = True
            if act.kind == "parkin" and act.maneuver:
                # Standing in its slot after parking: still part of the parking manoeuvre.
                first = min(act.maneuver)
                for fr in logged:
                    if fr >= first:
                        maneuver[fr, col] = True
        valid = np.isfinite(boxes).all(-1)
        light_boxes, light_box_arms = self.users.light_boxes()
        return TrafficLog(
            boxes=boxes,
            valid=valid,
            speeds=speeds,
            parked=np.array([self.actors[i].kind == "parked" for i in ids], dtype=bool),
            classes=np.array(
                [ACTOR_CLASSES.index(self.actors[i].cls) for i in ids], dtype=np.int64
            ),
            heights=np.array([self.actors[i].height for i in ids], dtype=np.float64),
            actor_ids=np.array(ids, dtype=np.int64),
            maneuver=maneuver,
            kinds=[self.actors[i].kind for i in ids],
            repairs=self.repairs,
            lights=self.users.signals.states_log(f, self.dt),
            light_arms=self.users.signals.arms,
            light_boxes=light_boxes,
            light_box_arms=light_box_arms,
        )


def offroad_frames(log: TrafficLog, drivable: shapely.Geometry) -> np.ndarray:
    """bool ``[F, A]``: a moving, valid, non-maneuvering actor other than a pedestrian (they
    walk on the sidewalks) has a corner off ``drivable``."""
    moving = log.valid & ~log.parked[None, :] & ~log.maneuver
    moving &= (log.classes != ACTOR_CLASSES.index("pedestrian"))[None, :]
    out = np.zeros_like(moving)
    f_idx, a_idx = np.nonzero(moving)
    if len(f_idx) == 0:
        return out
    corners = box_corners(log.boxes[f_idx, a_idx])  # [N, 4, 2]
    inside = shapely.contains_xy(drivable, corners[..., 0], corners[..., 1])
    bad = ~inside.all(-1)
    out[f_idx[bad], a_idx[bad]] = True
    return out
