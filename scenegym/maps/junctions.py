"""Junctions of any arm angles: where the arms' mouths go, the turning lanes and the paved area.

A junction is a centre point and 3 or 4 arms, each a road leaving the centre along its outward
heading. The roads stop at their *mouths*, far enough from the centre that neighbouring roads
(and their curb corners of radius ``rc``) do not overlap (:func:`mouth_distances`); inside, the
connector lanes join every approach lane to the arms it may turn into (:func:`connect_junction`):
right from the curb lane, straight lane by lane, left from the left-turn pocket or the inner lane.
The paved junction is the convex hull of the mouths and the connectors (with an apron beside the
turns, where the corners of long vehicles sweep).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import shapely
from highway_env.road.lane import CircularLane

from scenegym.maps.builder import SHOULDER, MapBuilder, turn_connector
from scenegym.maps.lanes import LaneIndex

__all__ = [
    "APRON",
    "UTURN_MIN_RADIUS",
    "Arm",
    "arm_gaps",
    "connect_junction",
    "mouth_distances",
    "uturn_connector",
]

#: Paved apron beside tight turns (junction turns, roundabout entries and exits, turnarounds)
#: where the corners of long vehicles sweep beyond the lane [m].
APRON = 1.6

#: Arms whose headings relative to the approach are within this of straight on [rad] are the
#: straight movement of a 3-way junction.
STRAIGHT_TOLERANCE = math.radians(35.0)

#: U-turns at junctions (the paper's "U-turn in an intersection"): a half circle from the
#: approach's left lane into the same arm's curb depart lane (swinging wide, as drivers do), where
#: its radius is at least ``UTURN_MIN_RADIUS`` [m] (a car's centre on full lock at walking pace:
#: from a left-turn pocket over two 3.4 m lanes; narrower roads have none; long vehicles keep
#: straight) and it lies on the junction's paved surface as built without it, so it never paves
#: more.
UTURN_MIN_RADIUS = 3.4
#: Area of the half circle's surface that may lie off the junction's paving [m^2] (its joins).
UTURN_OFF_PAVED = 0.1


@dataclasses.dataclass
class Arm:
    """One arm of a junction.

    Attributes:
        heading: outward heading of the road at its mouth [rad].
        mouth: float64 ``[2]`` the road axis point where the road meets the junction [m].
        lo, hi: lateral offsets of the paved road edges at the mouth, along the left normal of
            ``heading`` (``lo < 0 < hi`` for a two-way road) [m].
        approach: lanes ending at the mouth (toward the centre), id order: curb lane first,
            then the inner lanes, then the left-turn pocket when ``pocket``.
        depart: lanes starting at the mouth (away from the centre), curb lane first.
        pocket: the last approach lane is a left-turn pocket.
        major: the arm belongs to the major road (its movements go first).
        main: the arm belongs to the ego's main chain.
    """

    heading: float
    mouth: np.ndarray
    lo: float
    hi: float
    approach: list[LaneIndex] = dataclasses.field(default_factory=list)
    depart: list[LaneIndex] = dataclasses.field(default_factory=list)
    pocket: bool = False
    major: bool = False
    main: bool = False


def arm_gaps(headings: list[float]) -> np.ndarray:
    """Counter-clockwise angles from each arm to the next one [rad], float64 ``[K]`` (sum 2 pi),
    in the order of ``headings`` sorted counter-clockwise."""
    h = np.sort(np.mod(np.asarray(headings, dtype=np.float64), 2 * math.pi))
    return np.diff(np.concatenate([h, h[:1] + 2 * math.pi]))


def mouth_distances(
    headings: list[float], lo: list[float], hi: list[float], rc: float
) -> np.ndarray:
    """Distance of each arm's mouth from the junction centre [m], float64 ``[K]``.

    Two neighbouring arms ``i`` and ``j = i + delta`` counter-clockwise: the left road edge of
    ``i`` (offset ``a = hi_i``) and the right road edge of ``j`` (offset ``c = -lo_j``) meet at
    ``t = (c + a cos delta) / sin delta`` along ``i``; the mouth of ``i`` lies beyond it by the
    tangent length of a curb of radius ``rc`` (``rc cot(delta / 2)``). Neighbours more than 150
    degrees apart (the missing side of a T) set no bound. Every mouth is at least
    ``max(-lo, hi) + rc`` out.
    """
    k = len(headings)
    h = np.asarray(headings, dtype=np.float64)
    out = np.array([max(-lo[i], hi[i]) + rc for i in range(k)])
    for i in range(k):
        for j in range(k):
            if i == j:
                continue
            delta = (h[j] - h[i]) % (2 * math.pi)  # j counter-clockwise of i
            for d, a, c in ((delta, hi[i], -lo[j]), (2 * math.pi - delta, -lo[i], hi[j])):
                if d > math.radians(150.0) or d < 1e-3:
                    continue
                t = (c + a * math.cos(d)) / math.sin(d) + rc / math.tan(d / 2)
                out[i] = max(out[i], t)
    return out


def _movements(arms: list[Arm], a: int) -> dict[int, str]:
    """Movement (``right``, ``straight``, ``left``) from arm ``a`` into each arm with lanes."""
    h_in = arms[a].heading + math.pi
    rel = {
        b: math.remainder(arm.heading - h_in, 2 * math.pi)
        for b, arm in enumerate(arms)
        if b != a and arm.depart
    }
    order = sorted(rel, key=lambda b: rel[b])
    if len(order) >= 3:
        kinds = {order[0]: "right", order[-1]: "left"}
        for b in order[1:-1]:
            kinds[b] = "straight"
        return kinds
    kinds = {}
    for b in order:
        if abs(rel[b]) < STRAIGHT_TOLERANCE:
            kinds[b] = "straight"
        else:
            kinds[b] = "left" if rel[b] > 0 else "right"
    if len(order) == 2 and kinds[order[0]] == kinds[order[1]]:
        near = min(order, key=lambda b: abs(rel[b]))
        kinds[near] = "straight"
    return kinds


def uturn_connector(
    pa: np.ndarray, h_in: float, pd: np.ndarray, width: float, speed: float
) -> list[CircularLane] | None:
    """The U-turn from ``pa`` (heading ``h_in``) to ``pd`` (heading ``h_in + pi``): a half
    circle of radius half their distance, centred between them; None unless ``pd`` lies level
    with ``pa`` (within 5 cm along ``h_in``) to its left, at least ``2 UTURN_MIN_RADIUS`` away.
    """
    u = np.array([math.cos(h_in), math.sin(h_in)])
    nrm = np.array([-u[1], u[0]])
    pa = np.asarray(pa, dtype=np.float64)
    rel = np.asarray(pd, dtype=np.float64) - pa
    lat, lon = float(rel @ nrm), float(rel @ u)
    radius = lat / 2
    if radius < UTURN_MIN_RADIUS or abs(lon) > 0.05:
        return None
    centre = pa + radius * nrm + 0.5 * lon * u
    half = CircularLane(
        centre, radius, h_in - math.pi / 2, h_in + math.pi / 2,
        clockwise=True, width=width, speed_limit=speed,
    )  # fmt: skip
    return [half]


def connect_junction(b: MapBuilder, arms: list[Arm], speed: float) -> None:
    """Add the connector lanes between the arms of a junction and its paved surface.

    Args:
        b: the builder (lanes and surfaces are added to it).
        arms: the arms, their approach and depart lanes already built.
        speed: speed limit of straight connectors [m/s]; turns get 0.6 of it (and curves are
            capped by ``LATERAL_ACC``).
    """
    b.junctions.append(list(arms))
    points: list[np.ndarray] = []
    for arm in arms:
        nrm = np.array([-math.sin(arm.heading), math.cos(arm.heading)])
        points.append(arm.mouth + arm.lo * nrm)
        points.append(arm.mouth + arm.hi * nrm)
    for a, arm_a in enumerate(arms):
        app = arm_a.approach
        n_app = len(app) - (1 if arm_a.pocket else 0)
        if n_app <= 0:
            continue
        h_in = arm_a.heading + math.pi
        kinds = _movements(arms, a)
        pairs: list[tuple[LaneIndex, LaneIndex, str, int]] = []
        for bi, kind in kinds.items():
            dep = arms[bi].depart
            if kind == "straight":
                pairs += [(app[j], dep[j], kind, bi) for j in range(min(n_app, len(dep)))]
            elif kind == "right":
                pairs.append((app[0], dep[0], kind, bi))
            else:
                src = app[-1] if arm_a.pocket else app[n_app - 1]
                pairs.append((src, dep[-1], kind, bi))
        # Every through lane leads somewhere: one without a movement joins the nearest one.
        used = {p[0] for p in pairs}
        for j in range(n_app):
            if app[j] in used:
                continue
            for want in ("straight", "right", "left"):
                targets = [bi for bi, k in kinds.items() if k == want]
                if targets:
                    dep = arms[targets[0]].depart
                    pairs.append((app[j], dep[min(j, len(dep) - 1)], want, targets[0]))
                    break
        for a_idx, d_idx, kind, bi in pairs:
            la, ld = b.lanes[a_idx].lane, b.lanes[d_idx].lane
            pa = la.position(la.length, 0.0)
            pd = ld.position(0.0, 0.0)
            h_out = arms[bi].heading
            w = b.lanes[a_idx].width
            lanes = turn_connector(
                pa, h_in, pd, h_out, w, speed if kind == "straight" else speed * 0.6
            )
            prio = (2 if arm_a.major else 0) + (1 if kind != "left" else 0)
            first, last = b.add_chain(
                a_idx[1],
                d_idx[0],
                lanes,
                movement=kind,
                priority=prio,
                main=arm_a.main and arms[bi].main,
            )
            b.link(a_idx, first)
            b.link(last, d_idx)
            extra = SHOULDER + (APRON if kind != "straight" else 0.0)
            for lane in lanes:
                points.append(b.lane_ring(lane, extra))
    hull = shapely.MultiPoint(np.concatenate([np.atleast_2d(p) for p in points])).convex_hull
    b.junction_polygons.append(hull)
    _connect_uturns(b, arms, speed, hull)


def _connect_uturns(b: MapBuilder, arms: list[Arm], speed: float, paved: shapely.Geometry) -> None:
    """A U-turn (:func:`uturn_connector`) from each arm's left approach lane into its curb
    depart lane where it fits and lies, with its shoulder, on ``paved``; it yields like a left
    turn."""
    for arm in arms:
        app = arm.approach
        n_app = len(app) - (1 if arm.pocket else 0)
        if n_app <= 0 or not arm.depart:
            continue
        src = app[-1] if arm.pocket else app[n_app - 1]
        dst = arm.depart[0]
        la, ld = b.lanes[src].lane, b.lanes[dst].lane
        lanes = uturn_connector(
            la.position(la.length, 0.0), arm.heading + math.pi, ld.position(0.0, 0.0),
            b.lanes[src].width, speed * 0.6,
        )  # fmt: skip
        if lanes is None:
            continue
        # (the ring overlaps the lanes it joins by a few centimetres, beyond the mouth)
        ring = shapely.union_all([shapely.Polygon(b.lane_ring(lane, SHOULDER)) for lane in lanes])
        if ring.difference(paved).area > UTURN_OFF_PAVED:
            continue
        first, last = b.add_chain(
            src[1], dst[0], lanes, movement="uturn", priority=2 if arm.major else 0
        )
        b.link(src, first)
        b.link(last, dst)
