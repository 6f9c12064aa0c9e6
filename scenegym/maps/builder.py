"""The map builder: road cross-sections, sockets between blocks, and the finished ``RoadMap``.

A chain map is a sequence of blocks (in the spirit of MetaDrive's procedural blocks); a grid map
builds each street between two junctions the same way (``scenegym.maps.network``). Each block starts at
a :class:`Socket` (a point on the road axis, a heading and the lane counts of both directions)
and returns the socket where the next block attaches. Blocks add highway-env lanes to one
``RoadNetwork`` and register the surfaces, markings, parking places and roadside lines that
:mod:`scenegym.maps.layers` turns into shapely layers.

Cross-section of a two-way road (offsets along the left normal of the socket heading, right-hand
traffic): forward lanes on the right, backward lanes on the left, a painted median of width
``median`` between them. Lane id 0 is the curb (outermost) lane of its direction, so that a
left-turn pocket or an acceleration lane is the adjacent id of the lane it is entered from.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, LineType, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from scenegym.geometry import wrap_angle_float
from scenegym.maps.lanes import LaneIndex, LaneInfo, lane_polygon_ring

__all__ = [
    "CrossSection",
    "Socket",
    "StraightPath",
    "ArcPath",
    "ParkingSpot",
    "RoadsideLine",
    "SidewalkLine",
    "BusStop",
    "MapBuilder",
    "l_connector",
    "turn_connector",
]

SHOULDER = 0.5  # [m] paved strip beyond the outer lane edge, part of the drivable region
PARKING_WIDTH = 2.5  # [m] curbside parking strip (part of the drivable region)
PARKING_SLOT = 6.5  # [m] length of a parallel-parking slot
JOIN_OVERLAP = 0.05  # [m] surfaces of adjacent pieces overlap by this much
LATERAL_ACC = 2.5  # [m/s^2] comfortable lateral acceleration: caps the speed limit of curves
BUS_STOP_PROB = 0.3  # probability that an urban straight sidewalk gets a bus-stop platform
BUS_STOP_LENGTH = 8.0  # [m] platform length along the road
BUS_STOP_DEPTH = 2.0  # [m] platform depth behind the sidewalk
# Off-street parking lots behind the sidewalk (``MapConfig.lot_prob``): an entrance across the
# sidewalk at the lot's upstream end (in the curb lane's direction), an aisle along the road and
# one row of bays perpendicular to it on the far side.
LOT_ENTRANCE = 6.0  # [m] entrance width along the road
LOT_AISLE = 6.5  # [m] aisle depth (across the road)
LOT_BAY_LENGTH = 5.8  # [m] bay depth (cars and SUVs up to 5.2 m long fit)
LOT_BAY_WIDTH = 2.8  # [m] bay width along the road
LOT_BAYS = (6, 12)  # bays per lot, drawn per lot
LOT_TURN = 5.5  # [m] a car turns from the aisle into a bay over this distance along the aisle
LOT_MARGIN = 8.0  # [m] a lot keeps this far from the ends of its straight


def _lot_x(sidewalk: float, i: int) -> float:
    """Distance [m] of bay ``i``'s centre from a lot's upstream end: past the entrance
    (0.5 m in, ``LOT_ENTRANCE`` wide), the quarter-circle turn into the aisle (radius: the
    sidewalk and half the aisle) and ``LOT_TURN`` plus 0.5 m of straight aisle."""
    return 0.5 + LOT_ENTRANCE / 2 + sidewalk + LOT_AISLE / 2 + 0.5 + LOT_TURN + i * LOT_BAY_WIDTH


def _overlaps(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Whether the station ranges ``a`` and ``b`` (each ``(lo, hi)`` [m]) overlap."""
    return a[0] < b[1] and b[0] < a[1]


@dataclasses.dataclass(frozen=True)
class CrossSection:
    """Per-map road cross-section.

    Attributes:
        lane_width: lane width [m].
        median: width of the painted median between the two directions [m].
        sidewalk: sidewalk width [m] (0: none).
        speed_limit: speed limit of ordinary lanes [m/s].
    """

    lane_width: float
    median: float
    sidewalk: float
    speed_limit: float

    def fwd_offset(self, n: int, j: int) -> float:
        """Lateral offset of forward lane id ``j`` of ``n`` (id 0 = curb lane) [m]."""
        return -(self.median / 2 + (n - 1 - j + 0.5) * self.lane_width)

    def bwd_offset(self, n: int, j: int) -> float:
        """Lateral offset of backward lane id ``j`` of ``n``, in the forward frame [m]."""
        return self.median / 2 + (n - 1 - j + 0.5) * self.lane_width

    def right_edge(self, n_fwd: int) -> float:
        """Offset of the outer edge of the forward lanes (negative) [m]."""
        return -(self.median / 2 + n_fwd * self.lane_width)

    def left_edge(self, n_bwd: int) -> float:
        return self.median / 2 + n_bwd * self.lane_width


@dataclasses.dataclass
class Socket:
    """Where a block attaches: a point on the road axis with a heading.

    Attributes:
        pos: float64 ``[2]`` road axis point [m].
        heading: forward heading [rad].
        n_fwd: forward lanes arriving here.
        n_bwd: backward lanes leaving here.
        fwd_node: node where the next block's forward lanes start.
        bwd_node: node where the next block's backward lanes end.
        fwd_in: forward lane id -> lanes ending at ``fwd_node`` that continue on that id.
        bwd_out: backward lane id -> lanes starting at ``bwd_node`` that lane continues on.
        main_length: length of the main forward chain up to here [m].
    """

    pos: np.ndarray
    heading: float
    n_fwd: int
    n_bwd: int
    fwd_node: str
    bwd_node: str
    fwd_in: dict[int, list[LaneIndex]] = dataclasses.field(default_factory=dict)
    bwd_out: dict[int, list[LaneIndex]] = dataclasses.field(default_factory=dict)
    main_length: float = 0.0
    fwd_lanes: list[LaneIndex] = dataclasses.field(default_factory=list)
    bwd_lanes: list[LaneIndex] = dataclasses.field(default_factory=list)

    @property
    def direction(self) -> np.ndarray:
        return np.array([math.cos(self.heading), math.sin(self.heading)])

    @property
    def normal(self) -> np.ndarray:
        return np.array([-math.sin(self.heading), math.cos(self.heading)])


class StraightPath:
    """A straight road axis from ``start`` along ``heading`` for ``length`` metres."""

    def __init__(self, start: np.ndarray, heading: float, length: float) -> None:
        self.start = np.asarray(start, dtype=np.float64)
        self.heading = float(heading)
        self.length = float(length)
        self.u = np.array([math.cos(heading), math.sin(heading)])
        self.n = np.array([-math.sin(heading), math.cos(heading)])

    def points(self, s: np.ndarray, offset: float) -> np.ndarray:
        """Axis points shifted by ``offset`` along the left normal, float64 ``[N, 2]``."""
        s = np.asarray(s, dtype=np.float64)
        return self.start + s[:, None] * self.u + offset * self.n

    def stations(self, step: float = 2.0) -> np.ndarray:
        return np.array([0.0, self.length])

    def lane(self, offset: float, forward: bool, width: float, speed: float, **kw) -> AbstractLane:
        a = self.start + offset * self.n
        b = a + self.length * self.u
        return StraightLane(
            a if forward else b, b if forward else a, width=width, speed_limit=speed, **kw
        )

    @property
    def end(self) -> np.ndarray:
        return self.start + self.length * self.u

    @property
    def end_heading(self) -> float:
        return self.heading


class ArcPath:
    """A circular road axis of radius ``radius`` turning ``angle`` rad left (+1) or right (-1)."""

    def __init__(
        self, start: np.ndarray, heading: float, radius: float, angle: float, side: int
    ) -> None:
        self.start = np.asarray(start, dtype=np.float64)
        self.heading = float(heading)
        self.radius = float(radius)
        self.angle = float(angle)
        self.side = 1 if side > 0 else -1
        n = np.array([-math.sin(heading), math.cos(heading)])
        self.center = self.start + self.side * self.radius * n
        self.phase0 = heading - self.side * math.pi / 2
        self.length = self.radius * self.angle

    def _phase(self, s: np.ndarray) -> np.ndarray:
        return self.phase0 + self.side * np.asarray(s, dtype=np.float64) / self.radius

    def points(self, s: np.ndarray, offset: float) -> np.ndarray:
        phi = self._phase(s)
        rad = self.radius - self.side * offset
        return self.center + rad * np.stack([np.cos(phi), np.sin(phi)], axis=-1)

    def stations(self, step: float = 2.0) -> np.ndarray:
        n = max(4, int(math.ceil(self.length / step)) + 1)
        return np.linspace(0.0, self.length, n)

    def lane(self, offset: float, forward: bool, width: float, speed: float, **kw) -> AbstractLane:
        rad = self.radius - self.side * offset
        p0, p1 = self.phase0, self.phase0 + self.side * self.angle
        ccw = self.side > 0
        if forward:
            return CircularLane(
                self.center, rad, p0, p1, clockwise=ccw, width=width, speed_limit=speed, **kw
            )
        return CircularLane(
            self.center, rad, p1, p0, clockwise=not ccw, width=width, speed_limit=speed, **kw
        )

    @property
    def end(self) -> np.ndarray:
        return self.points(np.array([self.length]), 0.0)[0]

    @property
    def end_heading(self) -> float:
        return self.heading + self.side * self.angle


def l_connector(
    p: np.ndarray, heading: float, q: np.ndarray, turn: int, width: float, speed: float
) -> list[AbstractLane]:
    """Lanes of a 90-degree turn from ``p`` (heading ``heading``) to ``q`` (heading + turn*pi/2).

    In the frame of ``p`` the target lies at ``(qx, turn*qy)`` with ``qx, qy > 0``. The turn is a
    quarter circle of radius ``min(qx, qy)``, preceded or followed by a straight piece for the rest.

    Returns:
        1 to 2 highway-env lanes, in driving order.
    """
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-math.sin(heading), math.cos(heading)])
    d = np.asarray(q, dtype=np.float64) - p
    qx, qy = float(d @ u), float(d @ n) * turn
    if qx <= 0.5 or qy <= 0.5:
        raise ValueError(f"l_connector: target not ahead and to the side (qx={qx}, qy={qy})")
    r = min(qx, qy)
    lanes: list[AbstractLane] = []
    a = qx - r  # straight before the arc
    b = qy - r  # straight after the arc
    start = p
    if a > 1e-6:
        lanes.append(StraightLane(p, p + a * u, width=width, speed_limit=speed))
        start = p + a * u
    center = start + turn * r * n
    phase0 = heading - turn * math.pi / 2
    lanes.append(
        CircularLane(
            center,
            r,
            phase0,
            phase0 + turn * math.pi / 2,
            clockwise=turn > 0,
            width=width,
            speed_limit=speed,
        )
    )
    if b > 1e-6:
        h2 = heading + turn * math.pi / 2
        u2 = np.array([math.cos(h2), math.sin(h2)])
        e = center + r * np.array(
            [math.cos(phase0 + turn * math.pi / 2), math.sin(phase0 + turn * math.pi / 2)]
        )
        lanes.append(StraightLane(e, e + b * u2, width=width, speed_limit=speed))
    return lanes


#: Largest turn [deg] of a connector between nearly parallel, sideways offset ends that is
#: drawn as an S-shaped shift (``turn_connector``) when no fillet fits.
SHIFT_TURN_DEG = 5.0


def shift_connector(
    p: np.ndarray, heading: float, q: np.ndarray, width: float, speed: float
) -> AbstractLane:
    """A straight (or S-shaped SineLane) connector from ``p`` to ``q`` keeping ``heading``."""
    u = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-math.sin(heading), math.cos(heading)])
    d = np.asarray(q, dtype=np.float64) - p
    length, shift = float(d @ u), float(d @ n)
    if abs(shift) < 1e-6:
        return StraightLane(p, q, width=width, speed_limit=speed)
    # lateral(s) = shift/2 * sin(pi s / L - pi/2) + shift/2 goes from 0 to shift smoothly.
    base = p + shift / 2 * n
    return SineLane(
        base,
        base + length * u,
        amplitude=shift / 2,
        pulsation=math.pi / length,
        phase=-math.pi / 2,
        width=width,
        speed_limit=speed,
    )


def turn_connector(
    p: np.ndarray, h_in: float, q: np.ndarray, h_out: float, width: float, speed: float
) -> list[AbstractLane]:
    """Lanes from ``p`` (heading ``h_in``) to ``q`` (heading ``h_out``) turning by any angle.

    The two tangent lines (forward from ``p``, backward from ``q``) meet at a corner; the turn is
    the largest circular fillet of that corner, with a straight piece before or after it for the
    difference of the two tangent lengths (``l_connector`` is the 90-degree case). Nearly equal
    headings (under 0.5 degree apart), or headings under ``SHIFT_TURN_DEG`` apart whose tangent
    lines do not meet between the ends with ``q`` ahead of ``p``, give a ``shift_connector``.

    Returns:
        1 to 3 highway-env lanes, in driving order.

    Raises:
        ValueError: the corner is not ahead of ``p`` and behind ``q``.
    """
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    turn = math.remainder(h_out - h_in, 2 * math.pi)
    u1 = np.array([math.cos(h_in), math.sin(h_in)])
    u2 = np.array([math.cos(h_out), math.sin(h_out)])
    if abs(turn) < math.radians(0.5):
        return [shift_connector(p, h_in, q, width, speed)]
    # p + a * u1 = q - b * u2
    mat = np.stack([u1, u2], axis=1)
    a, b = np.linalg.solve(mat, q - p)
    ahead = float((q - p) @ u1)
    if (a <= 0.3 or b <= 0.3) and abs(turn) < math.radians(SHIFT_TURN_DEG) and ahead > 1.0:
        # Nearly parallel ends offset sideways (a junction's through movement between two
        # arms a degree or two apart): no fillet fits; an S-shaped shift does, with a kink of
        # the small turn where it meets the departure lane.
        return [shift_connector(p, h_in, q, width, speed)]
    if a <= 0.3 or b <= 0.3:
        raise ValueError(f"turn_connector: corner not between the ends (a={a:.2f}, b={b:.2f})")
    t = min(a, b)
    r = t / math.tan(abs(turn) / 2)
    side = 1 if turn > 0 else -1
    lanes: list[AbstractLane] = []
    start = p
    if a - t > 1e-6:
        start = p + (a - t) * u1
        lanes.append(StraightLane(p, start, width=width, speed_limit=speed))
    n1 = np.array([-u1[1], u1[0]])
    center = start + side * r * n1
    phase0 = h_in - side * math.pi / 2
    lanes.append(
        CircularLane(
            center,
            r,
            phase0,
            phase0 + turn,
            clockwise=side > 0,
            width=width,
            speed_limit=speed,
        )
    )
    if b - t > 1e-6:
        e = q - (b - t) * u2
        lanes.append(StraightLane(e, q, width=width, speed_limit=speed))
    return lanes


@dataclasses.dataclass(frozen=True)
class ParkingSpot:
    """A place to park: pose, size, and the lane a pull-out joins.

    Attributes:
        x, y, heading: centre pose [m, rad].
        length, width: the slot [m].
        lane: index of the adjacent curb lane (the lane pull-outs join and park-ins leave; a
            driveway's is the curb lane of its side of the road), or None.
        s: station of the slot centre (projected) on that lane [m].
        kind: ``"strip"`` (parallel parking beside the road), ``"driveway"`` or ``"lot"`` (a
            bay of an off-street parking lot).
        lot: the lot's id (``"lot"`` bays; -1 otherwise).
        via: a lot bay's way in from the curb lane, poses ``(x, y, heading)`` [m, m, rad]:
            the entrance at the road's edge (heading into the lot), the aisle at the entrance
            and the aisle in front of the bay (both heading along the aisle, away from the
            entrance); the bay itself (``x, y, heading``) follows. Empty for the other kinds.
            The way out is the same poses backwards.
    """

    x: float
    y: float
    heading: float
    length: float
    width: float
    lane: LaneIndex | None
    s: float
    kind: str
    lot: int = -1
    via: tuple[tuple[float, float, float], ...] = ()


@dataclasses.dataclass(frozen=True, eq=False)
class SidewalkLine:
    """The centre line of one sidewalk strip, in the direction of its road's path.

    Attributes:
        points: float64 ``[N, 2]`` world positions [m].
        road_side: the road lies to the left (+1) or right (-1) of the line's direction.
        width: sidewalk width [m].
    """

    points: np.ndarray
    road_side: int
    width: float


@dataclasses.dataclass(frozen=True, eq=False)
class BusStop:
    """A bus-stop platform behind a sidewalk: centre ``[2]`` [m], the heading of the curb lane
    it serves [rad] and its size along and across the road [m]."""

    centre: np.ndarray
    heading: float
    length: float
    depth: float


@dataclasses.dataclass(frozen=True)
class RoadsideLine:
    """A line beside a road where structures may stand: ``points`` [N, 2] and outward normals."""

    points: np.ndarray
    normals: np.ndarray
    urban: bool


class MapBuilder:
    """Accumulates lanes, surfaces and roadside features while blocks are composed."""

    def __init__(
        self,
        section: CrossSection,
        rng: np.random.Generator,
        urban: bool,
        lot_prob: float = 0.0,
        driveway_spacing: tuple[float, float] = (28.0, 45.0),
    ) -> None:
        self.section = section
        self.rng = rng
        self.urban = urban
        self.lot_prob = float(lot_prob)
        self.driveway_spacing = (float(driveway_spacing[0]), float(driveway_spacing[1]))
        self.network = RoadNetwork()
        self.lanes: dict[LaneIndex, LaneInfo] = {}
        self.road_surfaces: list[np.ndarray] = []  # rings [N, 2] (drivable)
        self.junction_surfaces: list[np.ndarray] = []  # rings [N, 2] (drivable, junctions)
        self.junction_polygons: list = []  # shapely polygons (drivable, junctions)
        self.parking_surfaces: list[np.ndarray] = []  # rings [N, 2]: driveways and lots
        self.sidewalk_surfaces: list[np.ndarray] = []
        self.markings: list[np.ndarray] = []  # polylines [N, 2]
        self.parking_spots: list[ParkingSpot] = []
        self.roadside: list[RoadsideLine] = []
        # Pedestrian features: sidewalk centre lines, bus-stop platforms, junction arms.
        self.sidewalk_lines: list[SidewalkLine] = []
        self.bus_stops: list[BusStop] = []
        self.junctions: list[list[Any]] = []  # the ``Arm``s of each junction
        # Their own draws, so that adding them leaves the map's other draws as they were.
        seq = rng.bit_generator.seed_seq
        self.vru_rng = np.random.default_rng(
            np.random.SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, 0x767275))  # type: ignore[attr-defined]
        )
        self.lot_rng = np.random.default_rng(
            np.random.SeedSequence(seq.entropy, spawn_key=(*seq.spawn_key, 0x6C6F74))  # type: ignore[attr-defined]
        )
        # Off-street lots: (lot id, its surface rings [lot, entrance]); see ``drop_lots``.
        self.lots: list[tuple[int, list[np.ndarray]]] = []
        self.main_lanes: set[LaneIndex] = set()  # forward main chain, for the ego's route
        self.entries: list[LaneIndex] = []
        self.exits: list[LaneIndex] = []
        self._nodes = 0

    @classmethod
    def for_config(cls, section: CrossSection, rng: np.random.Generator, config: Any) -> MapBuilder:
        """A builder with a scenario's map knobs (``scenegym.scenario.MapConfig``: ``urban``,
        ``lot_prob``, ``driveway_spacing``)."""
        return cls(
            section,
            rng,
            urban=bool(config.urban),
            lot_prob=float(config.lot_prob),
            driveway_spacing=config.driveway_spacing,
        )

    def node(self, tag: str = "n") -> str:
        self._nodes += 1
        return f"{tag}{self._nodes}"

    def add_lane(
        self,
        frm: str,
        to: str,
        lane: AbstractLane,
        *,
        movement: str = "road",
        junction: bool = False,
        priority: int = 1,
        main: bool = False,
    ) -> LaneIndex:
        if lane.line_types is None:
            lane.line_types = [LineType.NONE, LineType.NONE]
        if isinstance(lane, CircularLane):
            lane.speed_limit = min(lane.speed_limit, math.sqrt(LATERAL_ACC * lane.radius))
        self.network.add_lane(frm, to, lane)
        idx = (frm, to, len(self.network.graph[frm][to]) - 1)
        lane.priority = priority
        self.lanes[idx] = LaneInfo(idx, lane, movement, junction, priority)
        if main:
            self.main_lanes.add(idx)
        return idx

    def link(self, a: LaneIndex, b: LaneIndex) -> None:
        succ = self.lanes[a].successors
        if b not in succ:
            succ.append(b)

    def add_chain(
        self,
        frm: str,
        to: str,
        lanes: list[AbstractLane],
        *,
        movement: str,
        priority: int,
        junction: bool = True,
        main: bool = False,
    ) -> tuple[LaneIndex, LaneIndex]:
        """Add consecutive lanes from node ``frm`` to ``to``; returns (first, last) index."""
        nodes = [frm] + [self.node("k") for _ in lanes[:-1]] + [to]
        idx = [
            self.add_lane(
                a, b, lane, movement=movement, junction=junction, priority=priority, main=main
            )
            for a, b, lane in zip(nodes[:-1], nodes[1:], lanes)
        ]
        for a, b in zip(idx[:-1], idx[1:]):
            self.link(a, b)
        return idx[0], idx[-1]

    def add_strip(self, target: list, path, lo: float, hi: float) -> None:
        """Register the surface between offsets ``lo < hi`` of a path in ``target``."""
        s = path.stations()
        # Overlap the neighbouring pieces by a few centimetres so that their union is seamless.
        s = np.concatenate([[s[0] - JOIN_OVERLAP], s[1:-1], [s[-1] + JOIN_OVERLAP]])
        left = path.points(s, hi)
        right = path.points(s, lo)
        target.append(np.concatenate([left, right[::-1]], axis=0))

    def add_line(self, path, offset: float) -> None:
        self.markings.append(path.points(path.stations(), offset))

    def lane_ring(self, lane: AbstractLane, extra: float = 0.0) -> np.ndarray:
        return lane_polygon_ring(lane, float(lane.width_at(0.0)) + 2 * extra, extend=JOIN_OVERLAP)

    def road_segment(
        self,
        sock: Socket,
        path,
        *,
        n_fwd: int | None = None,
        n_bwd: int | None = None,
        fwd_map: dict[int, int] | None = None,
        bwd_map: dict[int, int] | None = None,
        ending_fwd: tuple[int, ...] = (),
        pocket_fwd: bool = False,
        pocket_bwd: bool = False,
        parking: tuple[bool, bool] = (False, False),
        sidewalks: tuple[bool, bool] = (True, True),
        main: bool = True,
        priority: int = 1,
    ) -> Socket:
        """A two-way road along ``path`` starting at ``sock``; returns the socket at its end.

        Args:
            sock: the start.
            path: a StraightPath or ArcPath starting at ``sock.pos``.
            n_fwd, n_bwd: lane counts of this segment (default: the socket's).
            fwd_map: socket forward id -> this segment's forward id (default: same id, clamped).
            bwd_map: this segment's backward id -> socket backward id (default: same id, clamped).
            ending_fwd: forward ids that end at this segment's end (merges / lane drops).
            parking: roadside parking strips on the (right, left) side.
            sidewalks: sidewalks on the (right, left) side.
            pocket_fwd, pocket_bwd: add a left-turn pocket (the last id) in the median, for
                the forward or backward direction (needs ``median >= lane_width``).
            main: the forward lanes belong to the ego's main chain.
        """
        sec = self.section
        w = sec.lane_width
        nf = sock.n_fwd if n_fwd is None else n_fwd
        nb = sock.n_bwd if n_bwd is None else n_bwd
        new_f, new_b = self.node("f"), self.node("b")
        fwd_ids, bwd_ids = [], []
        for j in range(nf):
            lane = path.lane(sec.fwd_offset(nf, j), True, w, sec.speed_limit)
            fwd_ids.append(self.add_lane(sock.fwd_node, new_f, lane, priority=priority, main=main))
        if pocket_fwd:
            lane = path.lane(-sec.median / 2 + w / 2, True, w, sec.speed_limit)
            fwd_ids.append(self.add_lane(sock.fwd_node, new_f, lane, priority=priority))
        for j in range(nb):
            lane = path.lane(sec.bwd_offset(nb, j), False, w, sec.speed_limit)
            bwd_ids.append(self.add_lane(new_b, sock.bwd_node, lane, priority=priority))
        if pocket_bwd:
            lane = path.lane(sec.median / 2 - w / 2, False, w, sec.speed_limit)
            bwd_ids.append(self.add_lane(new_b, sock.bwd_node, lane, priority=priority))
        # Links with the previous block.
        for j, preds in sock.fwd_in.items():
            k: int | None = fwd_map[j] if fwd_map is not None else min(j, nf - 1)
            if k is None:
                continue
            for p in preds:
                self.link(p, fwd_ids[k])
        for j in range(nb):
            k = bwd_map.get(j) if bwd_map is not None else min(j, sock.n_bwd - 1)
            if k is None:
                continue
            for succ in sock.bwd_out.get(k, []):
                self.link(bwd_ids[j], succ)
        for j in ending_fwd:
            self.lanes[fwd_ids[j]].ending = True
        # Surfaces and lines.
        r_edge, l_edge = sec.right_edge(nf), sec.left_edge(nb)
        self.add_strip(self.road_surfaces, path, r_edge - SHOULDER, l_edge + SHOULDER)
        self.add_line(path, r_edge)
        self.add_line(path, l_edge)
        if pocket_fwd:
            self.add_line(path, -sec.median / 2)
            self.add_line(path, -sec.median / 2 + w)
        elif pocket_bwd:
            self.add_line(path, sec.median / 2)
            self.add_line(path, sec.median / 2 - w)
        elif nb == 0 or nf == 0:
            pass  # one-way: the edge lines are the only longitudinal lines beside the lanes
        elif sec.median > 0.6:
            self.add_line(path, -sec.median / 2)
            self.add_line(path, sec.median / 2)
        else:
            self.add_line(path, 0.0)
        for j in range(1, nf):
            self.add_line(path, sec.fwd_offset(nf, j) + w / 2)
        for j in range(1, nb):
            self.add_line(path, sec.bwd_offset(nb, j) - w / 2)
        right_curb = fwd_ids[0] if fwd_ids else None
        left_curb = bwd_ids[0] if bwd_ids else None
        self._roadside(
            path, r_edge - SHOULDER, -1, parking[0] and nf > 0, sidewalks[0], right_curb, True
        )
        self._roadside(
            path, l_edge + SHOULDER, +1, parking[1] and nb > 0, sidewalks[1], left_curb, False
        )
        out = Socket(
            pos=path.end,
            heading=path.end_heading,
            n_fwd=nf,
            n_bwd=nb,
            fwd_node=new_f,
            bwd_node=new_b,
            fwd_in={j: [fwd_ids[j]] for j in range(nf) if j not in ending_fwd},
            bwd_out={j: [bwd_ids[j]] for j in range(nb)},
            main_length=sock.main_length + path.length,
            fwd_lanes=fwd_ids,
            bwd_lanes=bwd_ids,
        )
        return out

    def _roadside(
        self,
        path,
        edge: float,
        side: int,
        parking: bool,
        sidewalk: bool,
        curb_lane: LaneIndex | None,
        forward: bool,
    ) -> None:
        """Parking strip, driveways, sidewalk and the structure line on one side of a road.

        A curbside parking strip is paved road (part of the drivable surface, as in nuScenes and
        Argoverse 2); the driveways to the plots behind the sidewalk are their own layer.
        """
        off = edge
        lot = self._draw_lot(path, sidewalk, curb_lane)
        # Stations [lo, hi] the lot and its entrance take along the road (no strip slot in front
        # of the entrance, no driveway into the lot).
        lot_span = entrance_span = None
        if lot is not None:
            s_lo, length, _ = lot
            lot_span = (s_lo, s_lo + length)
            e0 = s_lo + 0.5 if forward else s_lo + length - 0.5 - LOT_ENTRANCE
            entrance_span = (e0, e0 + LOT_ENTRANCE)
        if (
            parking
            and curb_lane is not None
            and isinstance(path, StraightPath)
            and path.length > 2 * PARKING_SLOT
        ):
            # Overlap the shoulder a little so that the union with the road is seamless.
            lo, hi = sorted((off - side * JOIN_OVERLAP, off + side * PARKING_WIDTH))
            self.add_strip(self.road_surfaces, path, lo, hi)
            lane = self.lanes[curb_lane].lane
            n_slots = int(path.length // PARKING_SLOT)
            margin = (path.length - n_slots * PARKING_SLOT) / 2
            heading = path.heading if forward else path.heading + math.pi
            for k in range(n_slots):
                s = margin + (k + 0.5) * PARKING_SLOT
                if entrance_span is not None and _overlaps(
                    (s - PARKING_SLOT / 2, s + PARKING_SLOT / 2), entrance_span
                ):
                    continue
                c = path.points(np.array([s]), off + side * PARKING_WIDTH / 2)[0]
                s_lane, _ = lane.local_coordinates(c)
                self.parking_spots.append(
                    ParkingSpot(
                        float(c[0]),
                        float(c[1]),
                        float(heading),
                        PARKING_SLOT,
                        PARKING_WIDTH,
                        curb_lane,
                        float(s_lane),
                        "strip",
                    )
                )
            off += side * PARKING_WIDTH
        if sidewalk and self.section.sidewalk > 0:
            lo, hi = sorted((off, off + side * self.section.sidewalk))
            self.add_strip(self.sidewalk_surfaces, path, lo, hi)
            # Driveways cross the sidewalk to the plots behind it.
            if self.urban and isinstance(path, StraightPath) and path.length > 30:
                heading = path.heading + side * math.pi / 2
                curb = None if curb_lane is None else self.lanes[curb_lane].lane
                for s in np.arange(
                    12.0, path.length - 8.0, float(self.rng.uniform(*self.driveway_spacing))
                ):
                    if lot_span is not None and _overlaps((s - 4.0, s + 4.0), lot_span):
                        continue
                    c = path.points(np.array([s]), off + side * (self.section.sidewalk + 3.0))[0]
                    u = np.array([math.cos(heading), math.sin(heading)])
                    n = np.array([-u[1], u[0]])
                    a = c - u * (3.0 + self.section.sidewalk)
                    b = c + u * 3.0
                    ring = np.array([a + 1.6 * n, b + 1.6 * n, b - 1.6 * n, a - 1.6 * n])
                    self.parking_surfaces.append(ring)
                    self.parking_spots.append(
                        ParkingSpot(
                            float(c[0]),
                            float(c[1]),
                            float(heading),
                            6.0,
                            3.2,
                            curb_lane,
                            0.0 if curb is None else float(curb.local_coordinates(c)[0]),
                            "driveway",
                        )
                    )
            if lot is not None and curb_lane is not None:
                self._add_lot(path, lot, off, side, forward, curb_lane)
            self._sidewalk_features(path, lo, hi, side, forward, lot_span)
            off += side * self.section.sidewalk
        stations = np.asarray(path.stations(4.0))
        if isinstance(path, StraightPath):
            stations = np.linspace(0.0, path.length, max(2, int(path.length // 4) + 1))
        pts = path.points(stations, off)
        nrm = path.points(stations, off + side) - pts
        self.roadside.append(RoadsideLine(pts, nrm, self.urban))

    def _draw_lot(
        self, path, sidewalk: bool, curb_lane: LaneIndex | None
    ) -> tuple[float, float, int] | None:
        """Whether this side of ``path`` gets an off-street lot (drawn from ``lot_rng`` only
        where one can go: an urban straight with a sidewalk and a curb lane, long enough);
        ``(first station, length [m], bays)`` or None."""
        if (
            self.lot_prob <= 0.0
            or not (self.urban and sidewalk and self.section.sidewalk > 0)
            or curb_lane is None
            or not isinstance(path, StraightPath)
        ):
            return None
        fixed = _lot_x(self.section.sidewalk, 0) - LOT_BAY_WIDTH / 2 + 1.0
        room = path.length - 2 * LOT_MARGIN - fixed
        if room < 3 * LOT_BAY_WIDTH:
            return None
        rng = self.lot_rng
        if rng.random() >= self.lot_prob:
            return None
        bays = min(int(rng.integers(LOT_BAYS[0], LOT_BAYS[1] + 1)), int(room // LOT_BAY_WIDTH))
        length = fixed + bays * LOT_BAY_WIDTH
        s_lo = float(rng.uniform(LOT_MARGIN, path.length - LOT_MARGIN - length))
        return s_lo, length, bays

    def _add_lot(
        self,
        path: StraightPath,
        lot: tuple[float, float, int],
        inner: float,
        side: int,
        forward: bool,
        curb_lane: LaneIndex,
    ) -> None:
        """An off-street lot behind the sidewalk that starts at offset ``inner`` (the road's
        edge) on ``side`` of ``path``: its surface and entrance (the parking layer) and its
        bays (``ParkingSpot`` of kind ``"lot"`` with their way in, ``via``)."""
        s_lo, length, bays = lot
        outer = inner + side * self.section.sidewalk  # the sidewalk's far edge
        dirn = 1.0 if forward else -1.0
        s_up = s_lo if forward else s_lo + length  # the upstream end, in the curb lane's sense

        def station(x: float) -> float:
            return s_up + dirn * x

        rings: list[np.ndarray] = []
        seg = StraightPath(path.points(np.array([s_lo]), 0.0)[0], path.heading, length)
        a, b = sorted((outer - side * JOIN_OVERLAP, outer + side * (LOT_AISLE + LOT_BAY_LENGTH)))
        self.add_strip(rings, seg, a, b)
        e_lo = min(station(0.5), station(0.5 + LOT_ENTRANCE))
        seg = StraightPath(path.points(np.array([e_lo]), 0.0)[0], path.heading, LOT_ENTRANCE)
        a, b = sorted((inner - side * JOIN_OVERLAP, outer + side * 0.5))
        self.add_strip(rings, seg, a, b)
        self.parking_surfaces.extend(rings)
        lot_id = len(self.lots)
        self.lots.append((lot_id, rings))

        def at(x: float, offset: float) -> np.ndarray:
            return path.points(np.array([station(x)]), offset)[0]

        into = wrap_angle_float(path.heading + side * math.pi / 2)  # away from the road
        along = wrap_angle_float(path.heading if forward else path.heading + math.pi)
        aisle = outer + side * LOT_AISLE / 2
        x_e = 0.5 + LOT_ENTRANCE / 2
        # The turn from the entrance into the aisle: a quarter circle from the road's edge.
        radius = self.section.sidewalk + LOT_AISLE / 2
        edge_p, aisle_p = at(x_e, inner), at(x_e + radius, aisle)
        curb = self.lanes[curb_lane].lane
        s_edge = float(curb.local_coordinates(edge_p)[0])
        for i in range(bays):
            x_i = _lot_x(self.section.sidewalk, i)
            c = at(x_i, outer + side * (LOT_AISLE + LOT_BAY_LENGTH / 2))
            pre = at(x_i - LOT_TURN, aisle)
            via = (
                (float(edge_p[0]), float(edge_p[1]), into),
                (float(aisle_p[0]), float(aisle_p[1]), along),
                (float(pre[0]), float(pre[1]), along),
            )
            self.parking_spots.append(
                ParkingSpot(
                    float(c[0]),
                    float(c[1]),
                    into,
                    LOT_BAY_LENGTH,
                    LOT_BAY_WIDTH,
                    curb_lane,
                    s_edge,
                    "lot",
                    lot_id,
                    via,
                )
            )

    def _sidewalk_features(
        self,
        path,
        lo: float,
        hi: float,
        side: int,
        forward: bool,
        lot_span: tuple[float, float] | None = None,
    ) -> None:
        """The centre line of a sidewalk strip between offsets ``lo`` and ``hi`` (on ``side``
        of ``path``) and, now and then on urban straights, a bus-stop platform behind it (not
        where a lot is, stations ``lot_span``)."""
        stations = np.asarray(path.stations(2.0), dtype=np.float64)
        mid = 0.5 * (lo + hi)
        self.sidewalk_lines.append(
            SidewalkLine(path.points(stations, mid), -side, self.section.sidewalk)
        )
        if not (self.urban and isinstance(path, StraightPath) and path.length > 40.0):
            return
        if self.vru_rng.random() >= BUS_STOP_PROB:
            return
        s = float(self.vru_rng.uniform(15.0, path.length - 15.0))
        if lot_span is not None and _overlaps(
            (s - BUS_STOP_LENGTH / 2 - 1.0, s + BUS_STOP_LENGTH / 2 + 1.0), lot_span
        ):
            return
        outer = hi if side > 0 else lo
        a, b = sorted((outer - side * JOIN_OVERLAP, outer + side * BUS_STOP_DEPTH))
        seg = StraightPath(
            path.points(np.array([s - BUS_STOP_LENGTH / 2]), 0.0)[0], path.heading, BUS_STOP_LENGTH
        )
        self.add_strip(self.sidewalk_surfaces, seg, a, b)
        centre = seg.points(np.array([BUS_STOP_LENGTH / 2]), 0.5 * (a + b))[0]
        heading = path.heading if forward else path.heading + math.pi
        self.bus_stops.append(BusStop(centre, float(heading), BUS_STOP_LENGTH, BUS_STOP_DEPTH))

    def terminate(self, sock: Socket) -> None:
        """Close the map at ``sock``: forward lanes arriving there exit, backward lanes enter."""
        for preds in sock.fwd_in.values():
            for p in preds:
                self.lanes[p].exit = True
                self.exits.append(p)
        for j in range(sock.n_bwd):
            for succ in sock.bwd_out.get(j, []):
                if not self.lanes[succ].entry:
                    self.lanes[succ].entry = True
                    self.entries.append(succ)
