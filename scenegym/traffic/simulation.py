"""The traffic simulation of one scene: highway-env vehicles on a generated map, logged at 10 Hz.

One tick: spawn at entries, start pull-outs, resolve conflicts (who yields to whom), let every
vehicle act (IDM/MOBIL) and step, hand finished pull-outs over to IDM, remove vehicles at exits,
check that no two boxes overlap, and log every actor's box.

Collisions are prevented rather than simulated: paths of nearby vehicles are predicted 3 s
ahead along their lanes and the vehicle that should give way brakes to stop before the conflict.
If two boxes still overlap, :class:`CollisionError` is raised and the caller re-draws the traffic
with the next attempt seed (deterministically); ``repair=True`` (the last attempt) removes the
vehicle that should have yielded instead.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import shapely

from scenegym.geometry import box_corners, wrap_angle
from scenegym.maps.generate import RoadMap
from scenegym.maps.lanes import LaneIndex, lane_headings, sample_lane
from scenegym.scenario import TrafficConfig
from scenegym.traffic.actors import ACTOR_SPECS, sample_class, sample_size
from scenegym.traffic.conflicts import boxes_overlap, corners_overlap, overlapping_pairs
from scenegym.traffic.vehicles import PullOutVehicle, SceneRoad, SceneVehicle, idm_stop_acceleration

__all__ = ["TrafficSimulation", "TrafficLog", "CollisionError", "OffroadError"]

HORIZON = np.arange(0.0, 4.01, 0.5)  # [s] prediction times of the conflict check
CROSS_MIN_SPEED = 3.0  # [m/s] speed floor of predicted paths (a stopped car looks ahead too)
LONG_VEHICLE = 7.0  # [m] longer vehicles avoid tight turns where they can
SYNC_LAG = 2  # predicted boxes within this many samples (1 s) of each other count as meeting


class CollisionError(RuntimeError):
    """Two actor boxes overlap."""


class OffroadError(RuntimeError):
    """A moving actor left the drivable region."""


@dataclasses.dataclass
class Actor:
    """One actor's static attributes and its log."""

    actor_id: int
    cls: str
    length: float
    width: float
    height: float
    parked: bool
    kind: str  # "ego", "vehicle", "parked", "pullout"
    boxes: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)
    speeds: dict[int, float] = dataclasses.field(default_factory=dict)
    maneuver: set[int] = dataclasses.field(default_factory=set)
    parked_box: np.ndarray | None = None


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
        maneuver: bool ``[F, A]``: entering or leaving parking (allowed off the drivable region).
        kinds: actor kind per column.
        repairs: vehicles removed by the last-resort repair.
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


class TrafficSimulation:
    """Traffic on a ``RoadMap``; deterministic in ``(road_map, config, seed)``.

    Args:
        road_map: the map.
        config: the scenario's traffic configuration.
        seed: traffic seed.
        dt: time step [s].
        n_frames: frames to log (the horizon of pull-out scheduling).
        repair: remove a vehicle instead of raising on a collision or an off-road box.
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
        self.actors: dict[int, Actor] = {}
        self.vehicles: dict[int, SceneVehicle] = {}
        self.parked_ids: list[int] = []
        self.pullouts: list[dict] = []
        self.frame = 0
        self.repairs = 0
        self._next_id = 0
        speed = road_map.section.speed_limit
        self.ego_speed = speed * config.ego_speed_factor
        self._drivable = road_map.layers.drivable
        shapely.prepare(self._drivable)

    # -- creation -----------------------------------------------------------------------------
    def _new_actor(self, cls: str, kind: str, size=None) -> Actor:
        length, width, height = size if size is not None else sample_size(cls, self.rng)
        actor = Actor(self._next_id, cls, length, width, height, kind == "parked", kind)
        self.actors[actor.actor_id] = actor
        self._next_id += 1
        return actor

    def _make_vehicle(
        self, actor: Actor, lane_index: LaneIndex, s: float, speed: float, cls_factor: float = 1.0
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
        return v

    def _attach(self, v: SceneVehicle, actor: Actor, lane_index: LaneIndex) -> None:
        v.sim = self
        v.actor_id = actor.actor_id
        v.actor_class = actor.cls
        v.height = actor.height
        v.is_ego = actor.kind == "ego"
        v.set_size(actor.length, actor.width)
        v.lane_index = lane_index
        v.lane = self.map.network.get_lane(lane_index)
        lo, hi = self.config.speed_factor
        factor = 1.0 if v.is_ego else float(self.rng.uniform(lo, hi))
        limit = self.map.section.speed_limit
        v.target_speed = (
            self.ego_speed if v.is_ego else limit * factor * ACTOR_SPECS[actor.cls].speed_factor
        )
        v.DELTA = float(self.rng.uniform(3.5, 4.5))
        v.set_target(lane_index)
        self.vehicles[actor.actor_id] = v
        self.road.vehicles.append(v)

    def _box_of(self, v) -> np.ndarray:
        return np.array(
            [v.position[0], v.position[1], v.LENGTH, v.WIDTH, float(wrap_angle(v.heading))]
        )

    def _clear(self, box: np.ndarray, margin_long: float, margin_lat: float) -> bool:
        """No actor box (moving or parked) overlaps ``box`` grown by the margins."""
        grown = box.copy()
        grown[2] += 2 * margin_long
        grown[3] += 2 * margin_lat
        others = [self._box_of(v) for v in self.road.vehicles]
        others += [self.actors[i].parked_box for i in self.parked_ids]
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
                    float(wrap_angle(heading)),
                ]
            )
            if not self._clear(box, 0.3, 0.1):
                continue
            actor = self._new_actor(cls, "parked", size)
            actor.parked_box = box
            actor.spot = spot  # type: ignore[attr-defined]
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
        # Pull-outs.
        candidates = [
            i
            for i in self.parked_ids
            if self.actors[i].spot.kind == "strip"  # type: ignore[attr-defined]
            and self.actors[i].spot.lane is not None  # type: ignore[attr-defined]
        ]
        order = rng.permutation(len(candidates))
        horizon = self.n_frames * self.dt
        for k in order:
            if len(self.pullouts) >= cfg.pullouts:
                break
            aid = candidates[int(k)]
            if aid not in self.parked_ids:  # cleared away for another pull-out
                continue
            plan = self._plan_pullout(aid)
            if plan is None:
                continue
            plan["t_start"] = float(rng.uniform(0.5, max(0.6, horizon - 9.0)))
            self.pullouts.append(plan)
        self.road.refresh()

    def _try_place(self, idx: LaneIndex, info, s: float) -> None:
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
        box = np.array([p[0], p[1], size[0], size[1], float(wrap_angle(lane.heading_at(s)))])
        if self._clear(box, 2.0 + 0.6 * speed, 0.2):
            actor = self._new_actor(cls, "vehicle", size)
            self._make_vehicle(actor, idx, s, speed)

    def _plan_pullout(self, aid: int) -> dict | None:
        """A path from the parking slot of actor ``aid`` into its curb lane, clear of the other
        parked vehicles; None if there is none."""
        actor = self.actors[aid]
        spot = actor.spot  # type: ignore[attr-defined]
        lane_index = spot.lane
        lane = self.map.network.get_lane(lane_index)
        s_join = spot.s + 14.0
        if s_join > lane.length - 5.0 or spot.s < 5.0:
            return None
        box0 = actor.parked_box
        p0, h0 = box0[:2], float(box0[4])
        p3 = lane.position(s_join, 0.0)
        h3 = lane.heading_at(s_join)
        v = PullOutVehicle.__new__(PullOutVehicle)
        PullOutVehicle.setup_path(v, p0, h0, p3, h3, 4.0)
        s = np.arange(0.0, v.path_len, 0.5)
        pos, hh = v.pose_at(s)
        boxes = np.column_stack(
            [pos, np.full(len(s), actor.length), np.full(len(s), actor.width), wrap_angle(hh)]
        )
        # Parked vehicles in the way (the slot ahead) leave the scene before it starts.
        others = [i for i in self.parked_ids if i != aid]
        if others:
            ob = np.array([self.actors[i].parked_box for i in others])
            hit = boxes_overlap(boxes[:, None, :], ob[None, :, :]).any(0)
            blockers = [others[k] for k in np.flatnonzero(hit)]
            planned = {p["actor"] for p in self.pullouts}
            if len(blockers) > 2 or planned.intersection(blockers):
                return None
            for i in blockers:
                self.parked_ids.remove(i)
                del self.actors[i]
        return {
            "actor": aid,
            "lane": lane_index,
            "p0": p0,
            "h0": h0,
            "p3": p3,
            "h3": h3,
            "started": False,
        }

    # -- routing ------------------------------------------------------------------------------
    def choose_next(self, v: SceneVehicle, idx: LaneIndex) -> LaneIndex | None:
        """The lane ``v`` takes after lane ``idx`` (None at exits and ending lanes)."""
        info = self.map.lanes[idx]
        succ = info.successors
        if info.junction and info.movement in ("left", "right", "straight", "uturn", "entry"):
            v.movement = None
        if not succ:
            return None
        if len(succ) == 1:
            return succ[0]
        lanes = self.map.lanes
        if v.is_ego:
            dist = self.map.exit_distance
            best = max(succ, key=lambda k: (dist[k], k in self.map.main_lanes))
            v.movement = lanes[best].movement
            return best
        moves = [lanes[k].movement for k in succ]
        if "ring" in moves:  # roundabout: leave at an exit or go on circling
            want = "exit" if self.rng.random() < 0.45 else "ring"
            return succ[moves.index(want)] if want in moves else succ[0]
        if v.LENGTH > LONG_VEHICLE and "straight" in moves:
            v.movement = "straight"  # trucks and buses keep to the main roads
            return succ[moves.index("straight")]
        if v.movement is None or v.movement not in self._road_movements(idx):
            available = self._road_movements(idx)
            w = np.array([self.config.turns.get(mv, 0.0) for mv in available])
            if w.sum() <= 0:
                w = np.ones(len(available))
            v.movement = available[int(self.rng.choice(len(available), p=w / w.sum()))]
        if v.movement in moves:
            return succ[moves.index(v.movement)]
        return succ[moves.index("straight")] if "straight" in moves else succ[0]

    def _road_movements(self, idx: LaneIndex) -> list[str]:
        """Movements offered by any lane of the road of ``idx`` (sorted for determinism)."""
        out: list[str] = []
        for side in self.map.network.all_side_lanes(idx):
            for k in self.map.lanes[side].successors:
                mv = self.map.lanes[k].movement
                if mv not in out:
                    out.append(mv)
        return out

    def wanted_lanes(self, v: SceneVehicle) -> list[int] | None:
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

    def keeps_route(self, v: SceneVehicle, side: LaneIndex) -> bool:
        """A discretionary lane change to ``side`` keeps v's planned movement possible."""
        info = self.map.lanes[side]
        if info.ending:
            return False
        if v.movement is None:
            return True
        return any(self.map.lanes[k].movement == v.movement for k in info.successors)

    def lane_end_acceleration(self, v: SceneVehicle) -> float:
        """Braking for the end of an ending lane and for slower lanes ahead (turns) [m/s^2]."""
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
            nxt = ninfo.successors[0] if len(ninfo.successors) == 1 else None
        return acc

    # -- conflicts ----------------------------------------------------------------------------
    def _predict(self, v: SceneVehicle, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted centres ``[K, 2]`` and headings ``[K]`` at ``HORIZON`` at constant speed."""
        d = speed * HORIZON
        if isinstance(v, PullOutVehicle):
            pos, h = v.pose_at(v.path_pos + d)
            return pos, h
        net = self.map.network
        idx = v.target_lane_index
        lane = net.get_lane(idx)
        s0, lat0 = lane.local_coordinates(v.position)
        s0 = max(float(s0), 0.0)
        chain = [idx]
        if v.next_lane is not None:
            chain.append(v.next_lane)
            succ = self.map.lanes[v.next_lane].successors
            if succ:
                chain.append(succ[0])
        k_n = len(d)
        pos = np.empty((k_n, 2))
        hdg = np.empty(k_n)
        lat = float(lat0) * np.maximum(1.0 - d / 10.0, 0.0)
        s_rel = s0 + d  # increasing
        start = 0
        for k, li in enumerate(chain):
            ln = net.get_lane(li)
            end = k_n if k == len(chain) - 1 else int(np.searchsorted(s_rel, ln.length, "right"))
            if end > start:
                ss = s_rel[start:end]
                pos[start:end] = sample_lane(ln, ss, lat[start:end])
                hdg[start:end] = lane_headings(ln, ss)
            start = end
            if start >= k_n:
                break
            s_rel = s_rel - ln.length
        pos[0] = v.position
        hdg[0] = v.heading
        return pos, hdg

    def _chain_key(self, v: SceneVehicle) -> frozenset | None:
        """The ordinary lanes v will drive on in the horizon, or None when v changes lanes,
        crosses a junction, merges or pulls out (then its path is checked against all)."""
        if isinstance(v, PullOutVehicle) or v.lane_index != v.target_lane_index:
            return None
        out = [v.target_lane_index]
        if v.next_lane is not None:
            out.append(v.next_lane)
            succ = self.map.lanes[v.next_lane].successors
            if succ:
                out.append(succ[0])
        for idx in out:
            info = self.map.lanes[idx]
            if info.junction or info.ending or info.priority == 0:
                return None
        return frozenset(out)

    def _key(self, v: SceneVehicle) -> tuple:
        info = self.map.lanes.get(v.target_lane_index)
        if isinstance(v, PullOutVehicle):
            return (-1, 0, 0.0, -v.actor_id)
        on_junction = 1 if info is not None and info.junction else 0
        prio = info.priority if info is not None else 0
        if not on_junction and v.next_lane is not None:
            nxt = self.map.lanes[v.next_lane]
            if nxt.junction:
                prio = nxt.priority
        lane = self.map.network.get_lane(v.target_lane_index)
        s, _ = lane.local_coordinates(v.position)
        eta = (lane.length - s) / max(v.speed, 1.0)
        return (prio, on_junction, -eta, -v.actor_id)

    def resolve_conflicts(self) -> None:
        """Set ``yield_acc`` of every vehicle that must give way this tick.

        Pairs whose swept predicted boxes can meet are tested at once: followers (same
        direction, one behind the other) brake to hold a gap; for crossing or merging pairs the
        vehicle whose path runs into the other's current box gives way, else the one with the
        lower right-of-way key (junction occupancy, lane priority, arrival order, id).
        """
        vs = self.road.vehicles
        for v in vs:
            v.yield_acc = None
        n = len(vs)
        if n < 2:
            return
        pos = np.array([v.position for v in vs])
        speed = np.array([max(v.speed, 0.0) for v in vs])
        length = np.array([v.LENGTH for v in vs])
        width = np.array([v.WIDTH for v in vs])
        heading = np.array([v.heading for v in vs])
        k_n = len(HORIZON)
        paths = np.empty((n, k_n, 5))
        for i, v in enumerate(vs):
            p, h = self._predict(v, max(speed[i], CROSS_MIN_SPEED))
            paths[i, :, :2] = p
            paths[i, :, 4] = h
        paths[:, :, 2] = length[:, None] + 1.5
        paths[:, :, 3] = width[:, None] + 0.4
        # Broad phase: bounding boxes of the swept predicted boxes.
        rad = 0.5 * np.hypot(paths[:, 0, 2], paths[:, 0, 3])
        lo = paths[:, :, :2].min(1) - rad[:, None]
        hi = paths[:, :, :2].max(1) + rad[:, None]
        near = (
            (lo[:, None, 0] <= hi[None, :, 0])
            & (lo[None, :, 0] <= hi[:, None, 0])
            & (lo[:, None, 1] <= hi[None, :, 1])
            & (lo[None, :, 1] <= hi[:, None, 1])
        )
        ii, jj = np.nonzero(np.triu(near, 1))
        if len(ii) == 0:
            return
        dirs = np.stack([np.cos(heading), np.sin(heading)], -1)
        dpos = pos[jj] - pos[ii]
        lon = (dpos * dirs[ii]).sum(-1)
        lat = dpos[:, 1] * dirs[ii, 0] - dpos[:, 0] * dirs[ii, 1]
        dh = np.abs(wrap_angle(heading[jj] - heading[ii]))
        following = (dh < 0.6) & (np.abs(lat) < (width[ii] + width[jj]) / 2 + 0.3)
        # Followers: hold a gap to the leader.
        for p_ in np.flatnonzero(following):
            i, j = int(ii[p_]), int(jj[p_])
            f, l = (i, j) if lon[p_] > 0 else (j, i)
            gap = abs(float(lon[p_])) - (length[f] + length[l]) / 2
            v_l = max(float(speed[l] * math.cos(dh[p_])), 0.0)
            closing = float(speed[f]) - v_l
            if gap < 0.5 or (closing > 0 and gap - closing * 1.5 < 1.0):
                acc = -min(
                    vs[f].MAX_BRAKE, max(closing, 0.0) ** 2 / (2 * max(gap - 0.5, 0.2)) + 1.0
                )
                self._set_yield(vs[f], acc)
        # Vehicles keeping to different ordinary lanes have parallel paths: nothing to check.
        chains = [self._chain_key(v) for v in vs]
        cross = np.array(
            [
                p_
                for p_ in np.flatnonzero(~following)
                if chains[ii[p_]] is None
                or chains[jj[p_]] is None
                or not chains[ii[p_]].isdisjoint(chains[jj[p_]])
            ],
            dtype=np.int64,
        )
        if len(cross) == 0:
            return
        ci, cj = ii[cross], jj[cross]
        # m[p, a, b]: i's predicted box at time a overlaps j's at time b. Bounding circles
        # select the candidates; the separating-axis test decides.
        corners = box_corners(paths)  # [n, K, 4, 2]
        gap = np.linalg.norm(paths[ci][:, :, None, :2] - paths[cj][:, None, :, :2], axis=-1)
        cand = gap < (rad[ci] + rad[cj])[:, None, None]
        m = np.zeros(cand.shape, dtype=bool)
        pi, ai, bi = np.nonzero(cand)
        if len(pi):
            m[pi, ai, bi] = corners_overlap(
                corners[ci[pi], ai], corners[cj[pi], bi], paths[ci[pi], ai, 4], paths[cj[pi], bi, 4]
            )
        lag = np.abs(np.arange(k_n)[:, None] - np.arange(k_n)[None, :]) <= SYNC_LAG
        sync = (m & lag).any((1, 2))
        # Blocking: a path runs into the other's current box (without the safety margins,
        # so that a vehicle waiting just outside a swept path does not hand its turn over).
        core = paths.copy()
        core[:, :, 2] = length[:, None]
        core[:, :, 3] = width[:, None]
        core_c = box_corners(core)
        hit_j = corners_overlap(
            core_c[ci, 1:], core_c[cj, :1], core[ci, 1:, 4], core[cj, :1, 4]
        ).any(1)  # i's path runs into j's current box
        hit_i = corners_overlap(
            core_c[cj, 1:], core_c[ci, :1], core[cj, 1:, 4], core[ci, :1, 4]
        ).any(1)
        enter_i = m.any(2)  # [P, K]: i's box at time a is on j's swept path
        enter_j = m.any(1)
        for p_ in np.flatnonzero(sync | hit_j | hit_i):
            i, j = int(ci[p_]), int(cj[p_])
            hj, hi_ = bool(hit_j[p_]), bool(hit_i[p_])
            if hj and not hi_:
                yielders = [(i, enter_i[p_])]
            elif hi_ and not hj:
                yielders = [(j, enter_j[p_])]
            elif hj and hi_:
                yielders = [(i, enter_i[p_]), (j, enter_j[p_])]
            elif self._key(vs[i]) < self._key(vs[j]):
                yielders = [(i, enter_i[p_])]
            else:
                yielders = [(j, enter_j[p_])]
            for y, enters in yielders:
                # Stop before entering the other's swept path.
                k0 = int(np.argmax(enters))
                vy = vs[y]
                d_stop = max(vy.speed, CROSS_MIN_SPEED) * HORIZON[k0] - 1.0
                acc = -(vy.speed**2) / (2 * max(d_stop, 0.3))
                if d_stop <= 0.3:
                    acc = -vy.speed / self.dt
                self._set_yield(vy, acc)

    @staticmethod
    def _set_yield(v: SceneVehicle, acc: float) -> None:
        acc = float(max(acc, -v.MAX_BRAKE)) if acc > -v.speed / 0.1 else float(acc)
        v.yield_acc = acc if v.yield_acc is None else min(v.yield_acc, acc)

    # -- the tick -----------------------------------------------------------------------------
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
            box = np.array([p[0], p[1], size[0], size[1], float(wrap_angle(lane.heading_at(s)))])
            # Room ahead for the vehicle to brake behind whatever is there.
            probe = box.copy()
            ahead = 4.0 + speed * 1.2
            probe[:2] += (ahead / 2) * np.array([math.cos(box[4]), math.sin(box[4])])
            probe[2] += ahead
            if not self._clear(probe, 2.0, 1.5):  # lane changers beside the entry too
                continue
            actor = self._new_actor(cls, "vehicle", size)
            self._make_vehicle(actor, idx, s, speed)

    def _start_pullouts(self) -> None:
        t = self.frame * self.dt
        for plan in self.pullouts:
            if plan["started"] or t < plan["t_start"]:
                continue
            actor = self.actors[plan["actor"]]
            # Wait until no vehicle on the curb lane (or beside it) is near or closing in.
            lane = self.map.network.get_lane(plan["lane"])
            s_slot = lane.local_coordinates(plan["p0"])[0]
            p0 = plan["p0"]
            blocked = False
            for v in self.road.vehicles:
                lon, lat = lane.local_coordinates(v.position)
                if (
                    abs(lat) > 1.6 * lane.width
                    or abs(math.remainder(v.heading - lane.heading_at(lon), 2 * math.pi)) > 1.0
                ):
                    continue
                if s_slot - 12.0 - 4.0 * v.speed < lon < s_slot + 22.0:
                    blocked = True
                    break
            if blocked:
                continue
            plan["started"] = True
            self.parked_ids.remove(actor.actor_id)
            actor.parked = False
            actor.kind = "pullout"
            v = PullOutVehicle(
                self.road, p0.copy(), plan["h0"], 0.0, target_lane_index=plan["lane"]
            )
            v.setup_path(p0, plan["h0"], plan["p3"], plan["h3"], 4.0)
            v.sim = self
            v.actor_id = actor.actor_id
            v.actor_class = actor.cls
            v.height = actor.height
            v.set_size(actor.length, actor.width)
            v.next_lane = self.choose_next(v, plan["lane"])
            self.vehicles[actor.actor_id] = v
            self.road.vehicles.append(v)

    def _finish_pullouts(self) -> None:
        for aid, v in list(self.vehicles.items()):
            if isinstance(v, PullOutVehicle) and v.done:
                lane_index = v.target_lane_index
                nv = SceneVehicle(
                    self.road, v.position.copy(), v.heading, v.speed, target_lane_index=lane_index
                )
                self.road.vehicles[self.road.vehicles.index(v)] = nv
                del self.vehicles[aid]
                self._attach_existing(nv, self.actors[aid], lane_index)

    def _attach_existing(self, v: SceneVehicle, actor: Actor, lane_index: LaneIndex) -> None:
        v.sim = self
        v.actor_id = actor.actor_id
        v.actor_class = actor.cls
        v.height = actor.height
        v.set_size(actor.length, actor.width)
        lo, hi = self.config.speed_factor
        v.target_speed = self.map.section.speed_limit * float(self.rng.uniform(lo, hi))
        v.set_target(lane_index)
        self.vehicles[actor.actor_id] = v

    def _remove(self, v: SceneVehicle) -> None:
        self.road.vehicles.remove(v)
        del self.vehicles[v.actor_id]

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
            a.boxes[f] = a.parked_box
            a.speeds[f] = 0.0

    def _check(self) -> None:
        ids = list(self.vehicles) + self.parked_ids
        boxes = np.array([self.actors[i].boxes[self.frame] for i in ids])
        pairs = overlapping_pairs(boxes)
        if len(pairs) == 0:
            return
        if not self.repair:
            a, b = ids[pairs[0][0]], ids[pairs[0][1]]
            raise CollisionError(f"actors {a} and {b} overlap at frame {self.frame}")
        for p, q in pairs:
            a, b = ids[p], ids[q]
            cand = [x for x in (a, b) if x in self.vehicles and not self.vehicles[x].is_ego]
            if not cand:
                continue
            va = [self.vehicles[x] for x in cand]
            victim = min(va, key=self._key)
            if victim.actor_id in self.vehicles:
                del self.actors[victim.actor_id].boxes[self.frame]
                self._remove(victim)
                self.repairs += 1

    def tick(self) -> None:
        """Advance one time step and log the new frame."""
        self._spawn()
        self._start_pullouts()
        self.road.refresh()
        self.resolve_conflicts()
        self.road.act()
        self.road.step(self.dt)
        self._finish_pullouts()
        self._removals()
        self.road.refresh()
        self.frame += 1
        self._log()
        self._check()

    def run(self) -> TrafficLog:
        """Populate, simulate ``n_frames`` frames and return the log."""
        self.populate()
        self.frame = 0
        self._log()
        self._check()
        for _ in range(self.n_frames - 1):
            self.tick()
        return self.to_log()

    def to_log(self) -> TrafficLog:
        f = self.n_frames
        ids = sorted(self.actors)
        a = len(ids)
        boxes = np.full((f, a, 5), np.nan)
        speeds = np.full((f, a), np.nan)
        maneuver = np.zeros((f, a), dtype=bool)
        for col, aid in enumerate(ids):
            act = self.actors[aid]
            for fr, box in act.boxes.items():
                boxes[fr, col] = box
                speeds[fr, col] = act.speeds[fr]
            for fr in act.maneuver:
                maneuver[fr, col] = True
            if act.kind == "pullout" and act.maneuver:
                # Standing in its slot before leaving: still part of the parking manoeuvre.
                last = max(act.maneuver)
                for fr in act.boxes:
                    if fr <= last:
                        maneuver[fr, col] = True
        valid = np.isfinite(boxes).all(-1)
        from scenegym.scene import ACTOR_CLASSES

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
        )


def offroad_frames(log: TrafficLog, drivable) -> np.ndarray:
    """bool ``[F, A]``: a moving, valid, non-maneuvering actor has a corner off ``drivable``."""
    moving = log.valid & ~log.parked[None, :] & ~log.maneuver
    out = np.zeros_like(moving)
    f_idx, a_idx = np.nonzero(moving)
    if len(f_idx) == 0:
        return out
    corners = box_corners(log.boxes[f_idx, a_idx])  # [N, 4, 2]
    inside = shapely.contains_xy(drivable, corners[..., 0], corners[..., 1])
    bad = ~inside.all(-1)
    out[f_idx[bad], a_idx[bad]] = True
    return out
