"""Pedestrians: walking on the sidewalks, waiting at and using crosswalks, now and then crossing
mid-block, standing in groups at bus stops.

:class:`WalkNetwork` is the pedestrians' map: the sidewalk centre lines clipped off the drivable
surface (:class:`WalkLine`), which line ends join, where each crosswalk end lies on a line, and
where a mid-block crossing may go. A :class:`Pedestrian` follows a polyline route at its own
speed (1.0-1.6 m/s), keeping ``KEEP_RIGHT`` to the right of the lines, so that people walking
the other way pass. Its legs: *walk* along a line to a crosswalk it takes, a mid-block crossing
point or the line's end (then on along a joining line, or back); *wait* at the kerb until the
crossing is open (the walk signal with enough of it left at a signalised junction; at a
zebra crossing, no vehicle that could not stop comfortably; mid-block, a gap in the traffic);
*cross* to the far sidewalk. :class:`PedestrianCrowd` places them, steps them (a pedestrian
stands still for a tick rather than step into another actor) and tells which zones pedestrians
occupy, for the vehicles to stop before.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import shapely

from scenegym.geometry import box_corners, wrap_angle, wrap_angle_float
from scenegym.maps.generate import RoadMap
from scenegym.maps.lanes import LaneIndex
from scenegym.traffic.actors import sample_size
from scenegym.traffic.conflicts import boxes_overlap
from scenegym.traffic.drivers import truncated_normal
from scenegym.traffic.signals import SignalController
from scenegym.traffic.stops import StopZones, required_deceleration
from scenegym.traffic.vehicles import PullOutVehicle, SceneVehicle

__all__ = [
    "WALK_SPEED",
    "KEEP_RIGHT",
    "WalkLine",
    "WalkNetwork",
    "Pedestrian",
    "PedestrianCrowd",
]

WALK_SPEED = (1.0, 1.6)  # [m/s] range of the per-person walking speed
KEEP_RIGHT = 0.55  # [m] pedestrians keep this far right of the line they walk along
HEADING_RATE = 4.0  # [rad/s] how fast a pedestrian turns
TAKE_CROSSWALK = 0.6  # probability of taking a crosswalk passed on the way
NEAR_CROSSWALK = 0.35  # share of the walkers placed on their way to a crosswalk nearby
MIN_LINE = 4.0  # [m] shorter walkable pieces are dropped
JOIN_GAP = 3.0  # [m] line ends this close join
CURB_CLEARANCE = 0.35  # [m] walkable lines keep this far from the drivable surface
MIDBLOCK_REACH = (5.0, 35.0)  # [m] mid-block crossings span this range
CORRIDOR_WIDTH = 1.6  # [m] zone of a mid-block crossing
YIELD_DECEL = 2.0  # [m/s^2] vehicles that would need to brake harder keep a crossing closed
GAP_TIME = 2.5  # [s] mid-block crossers want this much time beyond their crossing
MAX_WAIT_MIDBLOCK = 25.0  # [s] then they walk on
MAX_BLOCKED = 4.0  # [s] a walker held up this long by someone in the way turns back


@dataclasses.dataclass(eq=False)
class WalkLine:
    """A walkable polyline (a sidewalk's centre line off the drivable surface).

    Attributes:
        points: float64 ``[N, 2]`` [m].
        cum: float64 ``[N]`` station of each point [m].
        normals: float64 ``[N - 1, 2]`` unit left normals of the segments.
        road_side: the road lies to the left (+1) or right (-1) of the line's direction.
    """

    points: np.ndarray
    cum: np.ndarray
    normals: np.ndarray
    road_side: int

    @staticmethod
    def of(points: np.ndarray, road_side: int) -> WalkLine:
        seg = np.diff(points, axis=0)
        ln = np.linalg.norm(seg, axis=1)
        cum = np.concatenate([[0.0], np.cumsum(ln)])
        nrm = np.stack([-seg[:, 1], seg[:, 0]], axis=1) / np.maximum(ln, 1e-9)[:, None]
        return WalkLine(points, cum, nrm, road_side)

    @property
    def length(self) -> float:
        return float(self.cum[-1])

    def _seg(self, s: float) -> int:
        return min(max(int(np.searchsorted(self.cum, s, "right")) - 1, 0), len(self.normals) - 1)

    def at(self, s: float, offset: float = 0.0) -> np.ndarray:
        """The point ``offset`` [m] left of station ``s`` [m], float64 ``[2]``."""
        s = min(max(float(s), 0.0), self.length)
        i = self._seg(s)
        t = (s - self.cum[i]) / max(self.cum[i + 1] - self.cum[i], 1e-9)
        return self.points[i] + t * (self.points[i + 1] - self.points[i]) + offset * self.normals[i]

    def span(self, s0: float, s1: float, offset: float) -> np.ndarray:
        """The polyline from station ``s0`` to ``s1`` (either way), shifted ``offset`` [m] to
        the left of the line's direction: float64 ``[K, 2]``."""
        lo, hi = sorted((s0, s1))
        inner = [i for i in range(1, len(self.points) - 1) if lo < self.cum[i] < hi]
        pts = [self.at(lo, offset)]
        for i in inner:
            n = self.normals[i - 1] + self.normals[i]
            n = n / max(float(np.linalg.norm(n)), 1e-9)
            pts.append(self.points[i] + offset * n)
        pts.append(self.at(hi, offset))
        out = np.array(pts)
        return out if s1 >= s0 else out[::-1]

    def project(self, p: np.ndarray) -> float:
        """Station [m] of the point of the line nearest ``p``."""
        return float(shapely.LineString(self.points).project(shapely.Point(p)))


@dataclasses.dataclass(frozen=True)
class Crossing:
    """A way across the road: a crosswalk or a mid-block corridor.

    Attributes:
        key: ``("cw", index)`` or ``("mid", pedestrian id)``.
        box: float64 ``[5]`` the zone vehicles keep out of while it is in use.
        start, end: float64 ``[2]`` kerb-side points (sidewalk centre lines) [m].
        line: the line at ``end`` and its station there.
        junction, arm: of a crosswalk (-1 mid-block).
        entries: lane -> station where vehicles on it reach the zone.
    """

    key: tuple[str, int]
    box: np.ndarray
    start: np.ndarray
    end: np.ndarray
    line: tuple[int, float]
    junction: int
    arm: int
    entries: dict[LaneIndex, float]

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.end - self.start))


class WalkNetwork:
    """The pedestrians' map (see the module docstring).

    Args:
        road_map: the map (sidewalk lines, crosswalks, layers).
        zones: the lane stations of zones (for the crosswalks' entries).
    """

    def __init__(self, road_map: RoadMap, zones: StopZones) -> None:
        self.map = road_map
        drivable = road_map.layers.drivable
        keep_out = drivable.buffer(CURB_CLEARANCE)
        shapely.prepare(keep_out)
        self.lines: list[WalkLine] = []
        for sl in road_map.sidewalk_lines:
            pts = sl.points
            seg_len = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            total = float(seg_len.sum())
            if total < MIN_LINE:
                continue
            cum = np.concatenate([[0.0], np.cumsum(seg_len)])
            s = np.linspace(0.0, total, max(2, int(math.ceil(total / 1.0)) + 1))
            xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=1)
            ok = ~shapely.contains_xy(keep_out, xy[:, 0], xy[:, 1])
            # Maximal runs of walkable samples.
            edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
            for a, b in zip(edges[::2], edges[1::2]):
                if b - a >= 2 and s[b - 1] - s[a] >= MIN_LINE:
                    self.lines.append(WalkLine.of(xy[a:b], sl.road_side))
        self.geoms = [shapely.LineString(w.points) for w in self.lines]
        self.tree = shapely.STRtree(self.geoms) if self.geoms else None
        # Line ends that join.
        self.joins: dict[tuple[int, int], list[tuple[int, int]]] = {}
        ends = np.array([[w.points[0], w.points[-1]] for w in self.lines]).reshape(-1, 2)
        for i in range(len(self.lines)):
            for e in (0, 1):
                p = ends[2 * i + e]
                d = np.linalg.norm(ends - p, axis=1)
                near = [(int(k) // 2, int(k) % 2) for k in np.flatnonzero(d < JOIN_GAP)]
                self.joins[(i, e)] = [(j, f) for j, f in near if j != i]
        # Crosswalk ends on the lines.
        self.crosswalks: dict[int, tuple[tuple[int, float], tuple[int, float]]] = {}
        self.on_line: dict[int, list[tuple[float, int, int]]] = {
            i: [] for i in range(len(self.lines))
        }
        self.crosswalk_entries: dict[int, dict[LaneIndex, float]] = {}
        for cw in road_map.crosswalks:
            a, b = (self.nearest(p, 2.0) for p in cw.ends)
            if a is None or b is None:
                continue
            self.crosswalks[cw.index] = (a, b)
            self.on_line[a[0]].append((a[1], cw.index, 0))
            self.on_line[b[0]].append((b[1], cw.index, 1))
            self.crosswalk_entries[cw.index] = zones.entries(cw.box)
        for v in self.on_line.values():
            v.sort()
        # Where mid-block crossings may not go.
        blocked = [road_map.layers.layers["junctions"]]
        spots = [s for s in road_map.parking_spots if s.kind == "strip"]
        if spots:
            boxes = np.array([[s.x, s.y, s.length + 2.0, s.width, s.heading] for s in spots])
            blocked.append(shapely.union_all(shapely.polygons(box_corners(boxes))))
        if road_map.crosswalks:
            boxes = np.stack([c.box for c in road_map.crosswalks]) + np.array([0, 0, 0, 4.0, 0])
            blocked.append(shapely.union_all(shapely.polygons(box_corners(boxes))))
        st = road_map.layers.structures
        if len(st):
            blocked.append(shapely.union_all(shapely.polygons(box_corners(st.boxes))))
        self.no_crossing = shapely.union_all(blocked)
        shapely.prepare(self.no_crossing)
        self.zones = zones

    @property
    def total_length(self) -> float:
        return float(sum(w.length for w in self.lines))

    def nearest(self, p: np.ndarray, within: float) -> tuple[int, float] | None:
        """``(line, station)`` of the line nearest ``p`` if within ``within`` [m]."""
        if self.tree is None:
            return None
        pt = shapely.Point(p)
        i = self.tree.query_nearest(pt, max_distance=within)
        if len(i) == 0:
            return None
        k = int(np.min(i))
        return k, float(self.geoms[k].project(pt))

    def corridor(self, line: int, s: float, key: int) -> Crossing | None:
        """A mid-block crossing from station ``s`` of ``line`` straight across the road to the
        sidewalk on the other side, or None where there is none or it would pass a junction, a
        parking slot, a crosswalk or a structure."""
        w = self.lines[line]
        if self.tree is None:
            return None
        p = w.at(s)
        i = w._seg(s)
        n = w.road_side * w.normals[i]
        q_far = p + MIDBLOCK_REACH[1] * n
        ray = shapely.LineString([p + 0.5 * n, q_far])
        best = None
        for k in self.tree.query(ray, predicate="intersects").tolist():
            if k == line:
                continue
            hit = ray.intersection(self.geoms[k])
            for c in np.asarray(shapely.get_coordinates(hit)):
                d = float(np.linalg.norm(c - p))
                if MIDBLOCK_REACH[0] <= d and (best is None or d < best[0]):
                    best = (d, k, c)
        if best is None:
            return None
        d, k, q = best
        box = np.array(
            [(p[0] + q[0]) / 2, (p[1] + q[1]) / 2, d, CORRIDOR_WIDTH, math.atan2(n[1], n[0])]
        )
        poly = shapely.Polygon(box_corners(box))
        if self.no_crossing.intersects(poly):
            return None
        entries = self.zones.entries(box)
        return Crossing(
            ("mid", key), box, p, q, (k, self.geoms[k].project(shapely.Point(q))), -1, -1, entries
        )

    def crosswalk(self, index: int, side: int) -> Crossing:
        """Crosswalk ``index`` walked from its end ``side`` (0 or 1) to the other."""
        cw = self.map.crosswalks[index]
        a, b = self.crosswalks[index]
        start_line, end_line = (a, b) if side == 0 else (b, a)
        start = self.lines[start_line[0]].at(start_line[1])
        end = self.lines[end_line[0]].at(end_line[1])
        return Crossing(
            ("cw", index),
            cw.box,
            start,
            end,
            end_line,
            cw.junction,
            cw.arm,
            self.crosswalk_entries[index],
        )


@dataclasses.dataclass(eq=False)
class Pedestrian:
    """One pedestrian's state.

    Attributes:
        actor_id: the actor id.
        length, width: box size [m].
        speed: preferred walking speed [m/s].
        pos: float64 ``[2]`` [m]; heading [rad]; moving: it moved this tick.
        mode: ``"walk"``, ``"wait"``, ``"cross"`` or ``"stand"``.
        route: float64 ``[K, 2]`` the polyline being followed; ``cum`` its stations; ``u`` the
            distance along it [m].
        line, station, direction: the walk leg's line, its end station and the walking direction.
        event: what happens at the end of the walk leg.
        crossing: the crossing waited at or walked.
        waited: time spent waiting [s].
    """

    actor_id: int
    length: float
    width: float
    speed: float
    rng: np.random.Generator
    pos: np.ndarray
    heading: float
    mode: str = "walk"
    route: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((1, 2)))
    cum: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(1))
    u: float = 0.0
    line: int = -1
    station: float = 0.0
    direction: int = 1
    event: tuple = ()
    crossing: Crossing | None = None
    waited: float = 0.0
    moving: bool = False
    speed_now: float = 0.0
    blocked: float = 0.0

    def box(self, pos: np.ndarray | None = None, heading: float | None = None) -> np.ndarray:
        p = self.pos if pos is None else pos
        h = self.heading if heading is None else heading
        return np.array([p[0], p[1], self.length, self.width, h])

    def set_route(self, pts: np.ndarray) -> None:
        pts = np.concatenate([self.pos[None], np.asarray(pts, dtype=np.float64)])
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-6])
        pts = pts[keep]
        self.route = pts
        self.cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        self.u = 0.0

    @property
    def route_left(self) -> float:
        return float(self.cum[-1] - self.u)

    def point_at(self, u: float) -> tuple[np.ndarray, float]:
        """Position ``[2]`` and direction [rad] at distance ``u`` [m] along the route."""
        cum, pts = self.cum, self.route
        if len(pts) < 2:
            return pts[0].copy(), self.heading
        u = min(max(u, 0.0), float(cum[-1]))
        i = min(max(int(np.searchsorted(cum, u, "right")) - 1, 0), len(pts) - 2)
        d = pts[i + 1] - pts[i]
        t = (u - cum[i]) / max(cum[i + 1] - cum[i], 1e-9)
        return pts[i] + t * d, math.atan2(d[1], d[0])


class PedestrianCrowd:
    """The pedestrians of one simulation.

    Args:
        network: the walk network.
        signals: the traffic lights (walk signals).
        rng: the generator of every draw (per pedestrian generators are spawned from it).
        midblock: probability that a walk leg ends in a mid-block crossing.
        dt: time step [s].
    """

    def __init__(
        self,
        network: WalkNetwork,
        signals: SignalController,
        rng: np.random.Generator,
        midblock: float,
        dt: float,
    ) -> None:
        self.net = network
        self.signals = signals
        self.rng = rng
        self.midblock = float(midblock)
        self.dt = float(dt)
        self.peds: dict[int, Pedestrian] = {}

    # -- placement ------------------------------------------------------------------------

    def _new(self, actor_id: int, size: tuple[float, float, float], pos: np.ndarray, h: float):
        rng = np.random.default_rng(int(self.rng.integers(2**63)))
        speed = truncated_normal(rng, 1.3, 0.15, *WALK_SPEED)
        return Pedestrian(actor_id, size[0], size[1], speed, rng, np.array(pos, float), float(h))

    def _free(self, box: np.ndarray, others: np.ndarray, margin: float = 0.3) -> bool:
        if len(others) == 0:
            return True
        grown = box + np.array([0.0, 0.0, 2 * margin, 2 * margin, 0.0])
        near = np.linalg.norm(others[:, :2] - box[:2], axis=1) < 3.0
        return not bool(near.any() and boxes_overlap(grown[None], others[near]).any())

    def populate(
        self,
        n_walkers: int,
        n_standing: int,
        new_id: Any,
        obstacles: np.ndarray,
    ) -> list[int]:
        """Place ``n_walkers`` on the lines (uniformly along their length) and ``n_standing`` in
        groups at the bus stops; ``new_id(size) -> actor id`` makes each actor. Returns the ids."""
        net, rng = self.net, self.rng
        out: list[int] = []
        boxes = [b for b in np.asarray(obstacles).reshape(-1, 5)]
        lengths = np.array([w.length for w in net.lines])
        if len(lengths) and n_walkers > 0:
            ends = [(line, st) for line, items in net.on_line.items() for st, _, _ in items]
            for _ in range(n_walkers):
                i = int(rng.choice(len(lengths), p=lengths / lengths.sum()))
                w = net.lines[i]
                s = float(rng.uniform(0.5, w.length - 0.5))
                d = 1 if rng.random() < 0.5 else -1
                near = bool(ends) and rng.random() < NEAR_CROSSWALK
                if near:
                    # Someone on the way to a crosswalk close by.
                    i, st = ends[int(rng.integers(len(ends)))]
                    w = net.lines[i]
                    d = 1 if rng.random() < 0.5 else -1
                    s = float(np.clip(st - d * rng.uniform(1.5, 15.0), 0.2, w.length - 0.2))
                    d = 1 if st >= s else -1
                size = sample_size("pedestrian", rng)
                pos = w.at(s, -d * KEEP_RIGHT)
                seg = w._seg(s)
                dv = w.points[seg + 1] - w.points[seg]
                h = math.atan2(dv[1], dv[0]) + (0.0 if d > 0 else math.pi)
                box = np.array([pos[0], pos[1], size[0], size[1], wrap_angle(h)])
                if not self._free(box, np.array(boxes) if boxes else np.zeros((0, 5))):
                    continue
                aid = new_id(size)
                p = self._new(aid, size, pos, wrap_angle_float(h))
                p.line, p.direction = i, d
                self._walk_leg(p, i, s, d, take=1.0 if near else TAKE_CROSSWALK)
                self.peds[aid] = p
                boxes.append(box)
                out.append(aid)
        stops = list(net.map.bus_stops)
        placed = 0
        for k in rng.permutation(len(stops)).tolist() if stops else []:
            if placed >= n_standing:
                break
            stop = stops[k]
            u = np.array([math.cos(stop.heading), math.sin(stop.heading)])
            n = np.array([-u[1], u[0]])
            group = int(rng.integers(1, 5))
            for g in range(group):
                if placed >= n_standing:
                    break
                size = sample_size("pedestrian", rng)
                along = (g - (group - 1) / 2) * 1.3 + float(rng.uniform(-0.15, 0.15))
                pos = stop.centre + along * u + float(rng.uniform(-0.25, 0.25)) * n
                # Facing the road (the curb lane's right-hand side is toward the platform).
                h = wrap_angle_float(stop.heading + math.pi / 2 + rng.uniform(-0.6, 0.6))
                box = np.array([pos[0], pos[1], size[0], size[1], h])
                if not self._free(box, np.array(boxes) if boxes else np.zeros((0, 5)), 0.1):
                    continue
                aid = new_id(size)
                p = self._new(aid, size, pos, h)
                p.mode = "stand"
                p.set_route(np.zeros((0, 2)))
                self.peds[aid] = p
                boxes.append(box)
                out.append(aid)
                placed += 1
        return out

    # -- legs -----------------------------------------------------------------------------

    def _walk_leg(
        self, p: Pedestrian, line: int, s: float, d: int, take: float = TAKE_CROSSWALK
    ) -> None:
        """Plan a walk along ``line`` from station ``s`` in direction ``d``, taking each
        crosswalk on the way with probability ``take``."""
        net, rng = self.net, p.rng
        w = net.lines[line]
        goal = w.length if d > 0 else 0.0
        event: tuple = ("end", line, 1 if d > 0 else 0)
        ahead = [c for c in net.on_line[line] if (c[0] - s) * d > 1.5]
        ahead.sort(key=lambda c: (c[0] - s) * d)
        for st, idx, side in ahead:
            if rng.random() < take:
                goal, event = st, ("cw", idx, side)
                break
        if self.midblock > 0 and rng.random() < self.midblock and abs(goal - s) > 8.0:
            s_m = s + d * float(rng.uniform(0.3, 0.9)) * abs(goal - s)
            corridor = net.corridor(line, s_m, p.actor_id)
            if corridor is not None:
                goal, event = s_m, ("mid", corridor)
        p.mode = "walk"
        p.line, p.station, p.direction, p.event = line, goal, d, event
        p.set_route(w.span(s, goal, -d * KEEP_RIGHT))

    def _after_walk(self, p: Pedestrian) -> None:
        kind = p.event[0]
        if kind == "cw":
            p.crossing = self.net.crosswalk(p.event[1], p.event[2])
            p.mode, p.waited = "wait", 0.0
        elif kind == "mid":
            p.crossing = p.event[1]
            p.mode, p.waited = "wait", 0.0
        else:
            _, line, end = p.event
            joins = self.net.joins.get((line, end), [])
            if joins:
                j, f = joins[int(p.rng.integers(len(joins)))]
                wj = self.net.lines[j]
                self._walk_leg(p, j, 0.0 if f == 0 else wj.length, 1 if f == 0 else -1)
            else:
                w = self.net.lines[line]
                self._walk_leg(p, line, w.length if end == 1 else 0.0, -1 if end == 1 else 1)

    def _start_crossing(self, p: Pedestrian) -> None:
        c = p.crossing
        assert c is not None
        e = c.end - c.start
        e = e / max(float(np.linalg.norm(e)), 1e-9)
        right = np.array([e[1], -e[0]])
        j, s_j = c.line
        wj = self.net.lines[j]
        d = 1 if (wj.length - s_j) >= s_j else -1
        if p.rng.random() < 0.3:
            d = -d
        land = wj.at(s_j + d * 1.0, -d * KEEP_RIGHT)
        p.set_route(np.stack([c.start + KEEP_RIGHT * right, c.end + KEEP_RIGHT * right, land]))
        p.mode = "cross"
        p.line, p.station, p.direction = j, s_j + d * 1.0, d

    def _after_cross(self, p: Pedestrian) -> None:
        w = self.net.lines[p.line]
        s = min(max(p.station, 0.0), w.length)
        p.crossing = None
        self._walk_leg(p, p.line, s, p.direction)

    # -- gates ----------------------------------------------------------------------------

    def crossing_open(
        self, p: Pedestrian, vehicles: list[SceneVehicle], vboxes: np.ndarray
    ) -> bool:
        """Whether ``p`` may step onto its crossing now."""
        c = p.crossing
        assert c is not None
        t_cross = c.length / p.speed
        if c.junction >= 0:
            left = self.signals.walk_time(c.junction, c.arm)
            # The walk interval, then the clearance (yellow and all red) to finish in.
            if left is not None and left < min(0.5 * t_cross, 6.0):
                return False
        zone = c.box + np.array([0.0, 0.0, 0.4, 0.4, 0.0])
        if len(vboxes):
            near = np.linalg.norm(vboxes[:, :2] - zone[:2], axis=1) < 0.5 * zone[2] + 12.0
            if near.any() and boxes_overlap(zone[None], vboxes[near]).any():
                return False
        zones = self.net.zones
        mid = c.junction < 0
        for v in vehicles:
            if isinstance(v, PullOutVehicle):
                if np.linalg.norm(v.position - c.box[:2]) < 0.5 * c.box[2] + 10.0:
                    return False
                continue
            d = zones.distance(zones.chain(v), c.entries)
            if d is None or d < 0:
                continue
            speed = max(float(v.speed), 0.0)
            if mid:
                if d < speed * (t_cross + GAP_TIME) + 5.0:
                    return False
            elif required_deceleration(speed, d) > YIELD_DECEL:
                return False
        return True

    def occupied(self) -> list[Crossing]:
        """The crossings vehicles must keep clear now: those walked, and zebra crossings (no
        lights) a pedestrian waits at."""
        out: dict[tuple[str, int], Crossing] = {}
        for p in self.peds.values():
            c = p.crossing
            if c is None:
                continue
            if p.mode == "cross":
                out[c.key] = c
            elif p.mode == "wait" and c.junction >= 0 and c.junction not in self.signals.plans:
                out[c.key] = c
        return list(out.values())

    # -- stepping -------------------------------------------------------------------------

    def step(self, vehicles: list[SceneVehicle], vboxes: np.ndarray) -> None:
        """Advance every pedestrian by one time step; ``vboxes [V, 5]`` are the other actors'
        boxes (after the vehicles' step). A pedestrian whose next box would overlap another
        pedestrian's present or next box, or come within 0.3 m of a vehicle, stands still for
        this tick (so the order of the updates does not matter)."""
        dt = self.dt
        ids = list(self.peds)
        if not ids:
            return
        peds = [self.peds[i] for i in ids]
        for p in peds:
            p.moving = False
            p.speed_now = 0.0
            if p.mode == "wait":
                p.waited += dt
                if self.crossing_open(p, vehicles, vboxes):
                    self._start_crossing(p)
                elif (
                    p.crossing is not None
                    and p.crossing.key[0] == "mid"
                    and (p.waited > MAX_WAIT_MIDBLOCK)
                ):
                    p.crossing = None
                    w = self.net.lines[p.line]
                    self._walk_leg(p, p.line, w.project(p.pos), p.direction)
        cur = np.array([p.box() for p in peds])
        prop = cur.copy()
        u_new = np.zeros(len(peds))
        mover = np.zeros(len(peds), dtype=bool)
        for k, p in enumerate(peds):
            if p.mode in ("stand", "wait"):
                continue
            u_new[k] = min(p.u + p.speed * dt, float(p.cum[-1]))
            pos, direction = p.point_at(u_new[k])
            dh = wrap_angle_float(direction - p.heading)
            h = wrap_angle_float(p.heading + max(-HEADING_RATE * dt, min(HEADING_RATE * dt, dh)))
            prop[k] = p.box(pos, h)
            mover[k] = True
        blocked = np.zeros(len(peds), dtype=bool)
        mi = np.flatnonzero(mover)
        if len(mi):
            # Against the other pedestrians' present and next boxes.
            d = np.linalg.norm(prop[mi, None, :2] - cur[None, :, :2], axis=-1)
            a, b = np.nonzero(d < 2.5)
            keep = mi[a] != b
            a, b = mi[a[keep]], b[keep]
            if len(a):
                grown = prop[a] + np.array([0.0, 0.0, 0.1, 0.1, 0.0])
                hit = boxes_overlap(grown, cur[b]) | boxes_overlap(grown, prop[b])
                blocked[a[hit]] = True
            if len(vboxes):
                grown_v = vboxes + np.array([0.0, 0.0, 0.6, 0.6, 0.0])
                d = np.linalg.norm(prop[mi, None, :2] - vboxes[None, :, :2], axis=-1)
                a, b = np.nonzero(d < 0.5 * np.hypot(vboxes[:, 2], vboxes[:, 3])[None, :] + 1.5)
                if len(a):
                    hit = boxes_overlap(prop[mi[a]], grown_v[b])
                    blocked[mi[a[hit]]] = True
        for k in mi.tolist():
            p = peds[k]
            if not blocked[k]:
                p.speed_now = float(np.linalg.norm(prop[k, :2] - p.pos)) / dt
                p.pos, p.heading, p.u = prop[k, :2].copy(), float(prop[k, 4]), float(u_new[k])
                p.moving = True
                p.blocked = 0.0
            else:
                p.blocked += dt
                if p.mode == "walk" and p.blocked > MAX_BLOCKED:
                    # Someone stands in the way: turn back.
                    p.blocked = 0.0
                    w = self.net.lines[p.line]
                    self._walk_leg(p, p.line, w.project(p.pos), -p.direction)
                    continue
            if p.route_left <= 1e-6:
                if p.mode == "walk":
                    self._after_walk(p)
                elif p.mode == "cross":
                    self._after_cross(p)
