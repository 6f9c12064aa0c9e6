"""Procedural road blocks.

Each block is a function ``block(builder, socket, params) -> socket``: it starts at the socket
left by the previous block and returns the one the next block attaches to. ``BLOCKS`` maps block
names to them (unknown names are rejected when a scenario is loaded).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import shapely
from highway_env.road.lane import CircularLane, StraightLane

from scenegym.maps.builder import (
    SHOULDER,
    ArcPath,
    MapBuilder,
    Socket,
    StraightPath,
    shift_connector,
)
from scenegym.maps.junctions import APRON, Arm, connect_junction, mouth_distances
from scenegym.maps.lanes import LaneIndex

__all__ = ["BlockParams", "BLOCKS", "TERMINAL_BLOCKS", "BLOCK_NAMES", "JUNCTION_BLOCKS"]


@dataclasses.dataclass(frozen=True)
class BlockParams:
    """Map-wide knobs the blocks read.

    Attributes:
        straight_length: range of straight block lengths [m].
        curve_radius: range of curve radii of the road axis [m].
        curve_angle_deg: range of curve angles [deg].
        parking_prob: probability that a straight side has a parking strip.
        left_turn_lanes: 4-way intersections get left-turn pockets.
        ramp_offset: lateral distance of an on-ramp from the main road [m].
        junction_angle_deg: range of the angles between neighbouring junction arms [deg].
    """

    straight_length: tuple[float, float] = (60.0, 120.0)
    curve_radius: tuple[float, float] = (30.0, 80.0)
    curve_angle_deg: tuple[float, float] = (30.0, 90.0)
    parking_prob: float = 0.0
    left_turn_lanes: bool = True
    ramp_offset: float = 14.0
    junction_angle_deg: tuple[float, float] = (60.0, 120.0)


Block = Callable[[MapBuilder, Socket, BlockParams], Socket]


def _u(h: float) -> np.ndarray:
    return np.array([math.cos(h), math.sin(h)])


def straight(b: MapBuilder, s: Socket, p: BlockParams) -> Socket:
    """A straight two-way road, optionally with roadside parking strips and driveways."""
    length = float(b.rng.uniform(*p.straight_length))
    parking = (bool(b.rng.random() < p.parking_prob), bool(b.rng.random() < p.parking_prob))
    return b.road_segment(s, StraightPath(s.pos, s.heading, length), parking=parking)


def parking_street(b: MapBuilder, s: Socket, p: BlockParams) -> Socket:
    """A straight two-way road with parking strips and driveways on both sides."""
    length = float(b.rng.uniform(*p.straight_length))
    return b.road_segment(s, StraightPath(s.pos, s.heading, length), parking=(True, True))


def curve(b: MapBuilder, s: Socket, p: BlockParams) -> Socket:
    """A circular curve to the left or right."""
    side = 1 if b.rng.random() < 0.5 else -1
    radius = float(b.rng.uniform(*p.curve_radius))
    half = b.section.median / 2 + max(s.n_fwd, s.n_bwd) * b.section.lane_width + 4.0
    radius = max(radius, half + 8.0)
    angle = math.radians(float(b.rng.uniform(*p.curve_angle_deg)))
    return b.road_segment(s, ArcPath(s.pos, s.heading, radius, angle, side))


def _stub(b: MapBuilder, sock: Socket, long_ok: bool = True) -> None:
    """A short road leading off the map: its outgoing lanes exit, its incoming lanes enter.

    ``long_ok=False`` keeps trucks and buses off it (every way on from it is a tight turn).
    """
    length = float(b.rng.uniform(35.0, 60.0))
    end = b.road_segment(sock, StraightPath(sock.pos, sock.heading, length), main=False)
    b.terminate(end)
    if not long_ok:
        for idx in end.bwd_lanes + sock.bwd_lanes:
            b.lanes[idx].long_ok = False


def _junction(b: MapBuilder, s: Socket, p: BlockParams, arms: tuple[bool, bool, bool]) -> Socket:
    """A junction with the incoming arm and the (left, straight, right) arms flagged in ``arms``.

    The arm angles are drawn per map: the straight arm within 15 degrees of straight on, the
    side arms so that neighbouring arms are ``p.junction_angle_deg`` apart. Approaches get
    left-turn pockets when the map has them (4-way only). Movements: right from the curb lane,
    straight from the through lanes, left from the pocket (or the inner lane).
    """
    sec = b.section
    w = sec.lane_width
    n = min(s.n_fwd, s.n_bwd)
    pockets = p.left_turn_lanes and all(arms) and sec.median >= w - 1e-6
    rc = float(b.rng.uniform(4.0, 7.0))
    half = sec.median / 2 + n * w + SHOULDER
    lo, hi = (math.radians(a) for a in p.junction_angle_deg)
    dev = float(b.rng.uniform(-1.0, 1.0)) * min(math.radians(15.0), max(0.0, (hi - lo) / 2))
    a_lo, a_hi = max(lo, dev + lo, math.pi - hi), min(hi + dev, math.pi - lo)
    b_lo, b_hi = max(lo - dev, math.pi - hi, lo), min(hi - dev, math.pi - lo)
    alpha = float(b.rng.uniform(a_lo, max(a_lo, a_hi)))
    beta = float(b.rng.uniform(b_lo, max(b_lo, b_hi)))
    rel = (alpha, dev, -beta)
    near = float(b.rng.uniform(30.0, 45.0))
    present = [k for k in range(3) if arms[k]]
    headings = [s.heading + math.pi] + [s.heading + rel[k] for k in present]
    mouths = mouth_distances(headings, [-half] * len(headings), [half] * len(headings), rc)
    # Incoming approach: forward lanes approach, backward lanes depart.
    inc = b.road_segment(
        s,
        StraightPath(s.pos, s.heading, near),
        n_fwd=n,
        n_bwd=n,
        pocket_fwd=pockets,
        parking=(False, False),
    )
    center = inc.pos + mouths[0] * _u(s.heading)
    arm_list = [
        Arm(
            s.heading + math.pi,
            inc.pos,
            -half,
            half,
            inc.fwd_lanes,
            inc.bwd_lanes,
            pocket=pockets,
            major=True,
            main=True,
        )
    ]
    out_socket: Socket | None = None
    stubs: list[Socket] = []
    for i, k in enumerate(present, start=1):
        h = headings[i]
        edge = center + mouths[i] * _u(h)
        sock = Socket(edge, h, n, n, b.node("jo"), b.node("ji"))
        is_main = k == 1
        seg = b.road_segment(
            sock,
            StraightPath(edge, h, near if is_main else near * 0.6),
            n_fwd=n,
            n_bwd=n,
            pocket_bwd=pockets,
            main=is_main,
        )
        arm_list.append(
            Arm(h, edge, -half, half, seg.bwd_lanes, seg.fwd_lanes, pockets, is_main, is_main)
        )
        if is_main:
            out_socket = seg
        else:
            stubs.append(seg)
    connect_junction(b, arm_list, sec.speed_limit)
    for stub in stubs:
        _stub(b, stub, long_ok=all(arms))
    assert out_socket is not None
    main_mouth = mouths[present.index(1) + 1]
    out_socket.main_length = inc.main_length + mouths[0] + main_mouth + out_socket.main_length
    return out_socket


def intersection(b: MapBuilder, s: Socket, p: BlockParams) -> Socket:
    """A 4-way intersection with left-turn pockets."""
    return _junction(b, s, p, (True, True, True))


def t_junction(b: MapBuilder, s: Socket, p: BlockParams) -> Socket:
    """A T-junction: the road continues straight, a side road leaves to the left or right."""
    left = b.rng.random() < 0.5
    return _junction(b, s, p, (left, True, not left))


def _lane_count_segment(b: MapBuilder, s: Socket, n_new: int, length: float) -> Socket:
    """Reduce the lane count to ``n_new`` per direction: the outer forward lanes end (their
    vehicles merge inward), the outer backward lanes begin here."""
    nf, nb = s.n_fwd, s.n_bwd
    if nf <= n_new and nb <= n_new:
        return s
    drop_f, drop_b = nf - n_new, nb - n_new
    seg = b.road_segment(s, StraightPath(s.pos, s.heading, length), ending_fwd=tuple(range(drop_f)))
    return b.road_segment(
        seg,
        StraightPath(seg.pos, seg.heading, 10.0),
        n_fwd=n_new,
        n_bwd=n_new,
        fwd_map={j: j - drop_f for j in range(drop_f, nf)},
        bwd_map={j: j + drop_b for j in range(n_new)},
    )


def roundabout(b: MapBuilder, s: Socket, p: BlockParams) -> Socket:
    """A single-lane roundabout (counter-clockwise ring, right-hand traffic) with the incoming
    arm, the way on and one or two side arms, the arm angles drawn per map."""
    return _roundabout(b, s, p, two_lane=False)


def roundabout2(b: MapBuilder, s: Socket, p: BlockParams) -> Socket:
    """A two-lane roundabout: :func:`roundabout` with an inner ring lane beside the outer one,
    turbo-style (no lane changes on the ring). From each arm's approach lane a second entry
    crosses the outer lane onto the inner one (taken for the third exit and beyond: left turns
    and U-turns), and from the inner lane an exit crosses the outer lane to each arm's way out,
    giving way to the outer lane's traffic."""
    return _roundabout(b, s, p, two_lane=True)


def _entry_arc(
    center: np.ndarray, a: float, t: float, o: float, r_e: float, w: float, speed: float
) -> CircularLane:
    """A roundabout entry: the arc of radius ``r_e`` from the arm's inbound lane (offset ``o``
    left of the arm's axis at outward angle ``a``, ``t`` from the centre along it) turning
    right onto the ring it is tangent to."""
    ua, na = _u(a), _u(a + math.pi / 2)
    e_c = center + t * ua + (o + r_e) * na
    ph_start = a - math.pi / 2
    ph_end_raw = math.atan2(*(center - e_c)[::-1])
    d = (ph_start - ph_end_raw) % (2 * math.pi)
    return CircularLane(
        e_c, r_e, ph_start, ph_start - d, clockwise=False, width=w, speed_limit=speed
    )


def _exit_arc(
    center: np.ndarray, a: float, t: float, o: float, r_e: float, w: float, speed: float
) -> CircularLane:
    """A roundabout exit: :func:`_entry_arc`'s mirror image, from the ring onto the arm's
    outbound lane (offset ``o`` right of its axis), ending ``t`` from the centre."""
    ua, na = _u(a), _u(a + math.pi / 2)
    x_c = center + t * ua - (o + r_e) * na
    ph2_end = a + math.pi / 2
    ph2_start_raw = math.atan2(*(center - x_c)[::-1])
    d2 = (ph2_start_raw - ph2_end) % (2 * math.pi)
    return CircularLane(
        x_c, r_e, ph2_end + d2, ph2_end, clockwise=False, width=w, speed_limit=speed
    )


def _ring_segments(
    b: MapBuilder,
    center: np.ndarray,
    radius: float,
    width: float,
    speed: float,
    ring_pts: list[tuple[float, str, int, str]],
    alphas: list[float],
    delta: float,
    out_rel: float,
    main: bool,
) -> dict[str, LaneIndex]:
    """The ring lanes (radius ``radius``) between consecutive points of ``ring_pts`` (angle,
    node, arm, "exit"/"entry"; sorted in driving order), linked into a ring; ``main``: those
    of the ego's chain (from the incoming arm's entry to the way on's exit) are main lanes."""
    ring_lanes: dict[str, LaneIndex] = {}
    m = len(ring_pts)
    for i in range(m):
        a1, n1, _, _ = ring_pts[i]
        a2, n2, _, _ = ring_pts[(i + 1) % m]
        span = (a2 - a1) % (2 * math.pi)
        lane = CircularLane(
            center, radius, a1, a1 + span, clockwise=True, width=width, speed_limit=speed
        )
        start_rel = (a1 - alphas[0]) % (2 * math.pi)
        on_main = main and start_rel >= delta - 1e-6 and start_rel + span <= out_rel - delta + 1e-6
        ring_lanes[n1] = b.add_lane(
            n1, n2, lane, movement="ring", junction=True, priority=3, main=on_main
        )
    for i in range(m):
        n1 = ring_pts[i][1]
        n2 = ring_pts[(i + 1) % m][1]
        b.link(ring_lanes[n1], ring_lanes[n2])
    return ring_lanes


def _ring_points(
    b: MapBuilder, arm_ids: list[int], alphas: list[float], delta: float
) -> list[tuple[float, str, int, str]]:
    """Exit and entry points (angle, node, arm, kind) of the arms on a ring, in driving order
    from the incoming arm's exit."""
    pts: list[tuple[float, str, int, str]] = []
    for k, a in zip(arm_ids, alphas):
        pts.append((a - delta, b.node("rx"), k, "exit"))
        pts.append((a + delta, b.node("re"), k, "entry"))
    a0 = pts[0][0]
    pts.sort(key=lambda t: (t[0] - a0) % (2 * math.pi))
    return pts


def _roundabout(b: MapBuilder, s: Socket, p: BlockParams, two_lane: bool) -> Socket:
    sec = b.section
    w = sec.lane_width
    s = _lane_count_segment(b, s, 1, 70.0)
    # (Two lanes: the outer lane's centre line; each ring lane as wide as the single lane, so
    # that a bus's swept path stays on it.)
    radius = float(b.rng.uniform(20.0, 26.0) if two_lane else b.rng.uniform(14.0, 20.0))
    w_ring = w + 1.0
    r_e = float(b.rng.uniform(9.0, 12.0))
    o = sec.median / 2 + w / 2
    t_e = math.sqrt((radius + r_e) ** 2 - (o + r_e) ** 2)
    delta = math.atan2(o + r_e, t_e)
    # The inner lane's entries and exits: arcs of the same radius tangent to its centre line,
    # reached from the arm's lane end by a straight across the outer lane.
    r_in = radius - w_ring
    t_i = math.sqrt((r_in + r_e) ** 2 - (o + r_e) ** 2) if two_lane else t_e
    delta_i = math.atan2(o + r_e, t_i) if two_lane else delta
    center = s.pos + t_e * _u(s.heading)
    speed = min(sec.speed_limit, 9.0)
    # Arms at outward angles; arm 0 is the incoming one, arm 2 the way on. The side arms are
    # drawn per map (a side arm may be missing), keeping the entry and exit of neighbouring arms
    # apart on the ring.
    jitter = [0.0] + [float(b.rng.uniform(-1.0, 1.0)) for _ in range(3)]
    keep = [True, b.rng.random() > 0.2, True, b.rng.random() > 0.2]
    if not (keep[1] or keep[3]):
        keep[1 + int(b.rng.integers(2))] = True
    base = [math.pi, -math.pi / 2, 0.0, math.pi / 2]
    spread = [0.0, math.radians(25.0), math.radians(15.0), math.radians(25.0)]
    for scale in (1.0, 0.5, 0.0):
        rel = [base[k] + scale * spread[k] * jitter[k] for k in range(4)]
        angles = sorted(rel[k] % (2 * math.pi) for k in range(4) if keep[k])
        gaps = np.diff(angles + [angles[0] + 2 * math.pi])
        if gaps.min() >= 2 * delta_i + math.radians(20.0):
            break
    alphas = [s.heading + rel[k] for k in range(4) if keep[k]]
    arm_ids = [k for k in range(4) if keep[k]]
    out_rel = (alphas[arm_ids.index(2)] - alphas[0]) % (2 * math.pi)
    ring_pts = _ring_points(b, arm_ids, alphas, delta)
    ring_lanes = _ring_segments(
        b, center, radius, w_ring, speed, ring_pts, alphas, delta, out_rel, main=True
    )
    inner_pts = _ring_points(b, arm_ids, alphas, delta_i) if two_lane else []
    inner_lanes = (
        _ring_segments(
            b, center, r_in, w_ring, speed, inner_pts, alphas, delta_i, out_rel, main=False
        )
        if two_lane
        else {}
    )
    # Arms.
    out_socket: Socket | None = None
    arm_sockets: list[tuple[int, Socket]] = []
    for k, a in zip(arm_ids, alphas):
        edge = center + t_e * _u(a)
        if k == 0:
            app_lanes, dep_lanes, seg = s.fwd_in.get(0, []), None, None
            in_node, out_node = s.fwd_node, s.bwd_node
        else:
            sock = Socket(edge, a, 1, 1, b.node("ro"), b.node("ri"))
            seg = b.road_segment(
                sock, StraightPath(edge, a, 25.0 if k != 2 else 30.0), n_fwd=1, n_bwd=1, main=k == 2
            )
            in_node, out_node = sock.bwd_node, sock.fwd_node
            app_lanes, dep_lanes = seg.bwd_lanes, seg.fwd_lanes
            arm_sockets.append((k, seg))
        entry = _entry_arc(center, a, t_e, o, r_e, w, speed)  # turning right onto the ring
        entry_node = next(t[1] for t in ring_pts if t[2] == k and t[3] == "entry")
        exit_node = next(t[1] for t in ring_pts if t[2] == k and t[3] == "exit")
        e_idx = b.add_lane(
            in_node, entry_node, entry, movement="entry", junction=True, priority=0, main=k == 0
        )
        b.link(e_idx, ring_lanes[entry_node])
        ext = _exit_arc(center, a, t_e, o, r_e, w, speed)
        x_idx = b.add_lane(
            exit_node, out_node, ext, movement="exit", junction=True, priority=3, main=k == 2
        )
        # The ring lane ending at the exit node continues on the exit arc.
        for idx in ring_lanes.values():
            if idx[1] == exit_node:
                b.link(idx, x_idx)
        ways_in, ways_out = [e_idx], [x_idx]
        if two_lane:
            ways_in_inner, x_inner = _inner_arm(
                b, center, a, t_e, t_i, o, r_e, w, speed, in_node, out_node, inner_pts, k
            )
            b.link(ways_in_inner[-1], inner_lanes[ways_in_inner[-1][1]])
            for idx in inner_lanes.values():
                if idx[1] == x_inner[0][0]:
                    b.link(idx, x_inner[0])
            ways_in.append(ways_in_inner[0])
            ways_out.append(x_inner[-1])
        if k == 0:
            for pre in s.fwd_in.get(0, []):
                for way in ways_in:
                    b.link(pre, way)
            for succ in s.bwd_out.get(0, []):
                for way in ways_out:
                    b.link(way, succ)
        else:
            assert seg is not None and dep_lanes is not None
            for way in ways_out:
                b.link(way, dep_lanes[0])
            for way in ways_in:
                b.link(app_lanes[0], way)
            if k == 2:
                out_socket = seg
        for lane in (entry, ext):
            b.junction_surfaces.append(b.lane_ring(lane, SHOULDER + APRON))
    ring_outer = shapely.Point(*center).buffer(radius + w_ring / 2 + SHOULDER, quad_segs=16)
    r_island = (r_in if two_lane else radius) - w_ring / 2 - 1.0
    ring_inner = shapely.Point(*center).buffer(r_island, quad_segs=16)
    b.junction_polygons.append(ring_outer.difference(ring_inner))
    for k, seg in arm_sockets:
        if k != 2:
            _stub(b, seg, long_ok=False)
    assert out_socket is not None
    out_socket.main_length = s.main_length + 2 * t_e + out_socket.main_length
    return out_socket


def _inner_arm(
    b: MapBuilder,
    center: np.ndarray,
    a: float,
    t_e: float,
    t_i: float,
    o: float,
    r_e: float,
    w: float,
    speed: float,
    in_node: str,
    out_node: str,
    inner_pts: list[tuple[float, str, int, str]],
    k: int,
) -> tuple[list[LaneIndex], list[LaneIndex]]:
    """The inner lane's way in and way out at arm ``k`` (outward angle ``a``): a straight from
    the arm's lane end (at ``t_e`` along the arm) across the outer lane to ``t_i``, then an arc
    of radius ``r_e`` onto the inner ring (priority 0, as the outer entry); and the mirror
    image out (priority 2: it gives way to the outer ring's 3). Returns their lanes in driving
    order."""
    ua, na = _u(a), _u(a + math.pi / 2)
    entry_node = next(t[1] for t in inner_pts if t[2] == k and t[3] == "entry")
    exit_node = next(t[1] for t in inner_pts if t[2] == k and t[3] == "exit")
    mid_in, mid_out = b.node("rq"), b.node("rp")
    p_in, q_in = center + t_e * ua + o * na, center + t_i * ua + o * na
    straight_in = StraightLane(p_in, q_in, width=w, speed_limit=speed)
    arc_in = _entry_arc(center, a, t_i, o, r_e, w, speed)
    s_idx = b.add_lane(in_node, mid_in, straight_in, movement="entry", junction=True, priority=0)
    a_idx = b.add_lane(mid_in, entry_node, arc_in, movement="entry", junction=True, priority=0)
    b.link(s_idx, a_idx)
    arc_out = _exit_arc(center, a, t_i, o, r_e, w, speed)
    q_out, p_out = center + t_i * ua - o * na, center + t_e * ua - o * na
    straight_out = StraightLane(q_out, p_out, width=w, speed_limit=speed)
    x_idx = b.add_lane(exit_node, mid_out, arc_out, movement="exit", junction=True, priority=2)
    y_idx = b.add_lane(mid_out, out_node, straight_out, movement="exit", junction=True, priority=2)
    b.link(x_idx, y_idx)
    for lane in (straight_in, arc_in, arc_out, straight_out):
        b.junction_surfaces.append(b.lane_ring(lane, SHOULDER + APRON))
    return [s_idx, a_idx], [x_idx, y_idx]


def on_ramp(b: MapBuilder, s: Socket, p: BlockParams) -> Socket:
    """An on-ramp joining from the right through an acceleration lane that ends."""
    sec = b.section
    w = sec.lane_width
    n = s.n_fwd
    l_sine = float(b.rng.uniform(60.0, 90.0))
    l_ramp = float(b.rng.uniform(50.0, 80.0))
    l_acc = float(b.rng.uniform(80.0, 140.0))
    seg_a = b.road_segment(
        s, StraightPath(s.pos, s.heading, l_ramp + l_sine), sidewalks=(False, True)
    )
    seg_b = b.road_segment(
        seg_a,
        StraightPath(seg_a.pos, seg_a.heading, l_acc),
        n_fwd=n + 1,
        fwd_map={j: j + 1 for j in range(n)},
        ending_fwd=(0,),
        sidewalks=(False, True),
    )
    acc_lane = seg_b.fwd_lanes[0]
    b.lanes[acc_lane].priority = 0
    seg_c = b.road_segment(
        seg_b,
        StraightPath(seg_b.pos, seg_b.heading, float(b.rng.uniform(40.0, 70.0))),
        n_fwd=n,
        fwd_map={j: j - 1 for j in range(1, n + 1)},
    )
    # The ramp: a straight lane parallel to the road, then an S-curve into the acceleration lane.
    u, nrm = _u(s.heading), _u(s.heading + math.pi / 2)
    y_acc = sec.fwd_offset(n + 1, 0)
    start = s.pos + (y_acc - p.ramp_offset) * nrm
    mid = start + l_ramp * u
    acc = b.lanes[acc_lane].lane
    end = acc.position(0.0, 0.0)
    ramp_speed = min(sec.speed_limit, 16.0)
    r0 = StraightLane(start, mid, width=w, speed_limit=ramp_speed)
    r1 = shift_connector(mid, s.heading, end, w, ramp_speed)
    first, last = b.add_chain(
        b.node("ramp"), seg_b.fwd_lanes[0][0], [r0, r1], movement="road", priority=0, junction=False
    )
    b.link(last, acc_lane)
    b.lanes[first].entry = True
    b.entries.append(first)
    for lane in (r0, r1):
        b.road_surfaces.append(b.lane_ring(lane, SHOULDER))
    return seg_c


def u_turn(b: MapBuilder, s: Socket, p: BlockParams) -> Socket:
    """The end of the road: a teardrop turnaround from the inner forward lane to the inner
    backward lane; the other forward lanes end before it."""
    sec = b.section
    w = sec.lane_width
    n = s.n_fwd
    length = 50.0 + 40.0 * (n - 1)
    seg = b.road_segment(s, StraightPath(s.pos, s.heading, length), ending_fwd=tuple(range(n - 1)))
    o = sec.median / 2 + w / 2
    r1 = float(b.rng.uniform(7.0, 10.0))
    radius = float(b.rng.uniform(9.0, 13.0))
    alpha = math.acos((o + r1) / (r1 + radius))
    h = seg.heading
    u, nrm = _u(h), _u(h + math.pi / 2)
    p0 = seg.pos

    def world(x: float, y: float) -> np.ndarray:
        return p0 + x * u + y * nrm

    speed = min(sec.speed_limit, 8.0)
    c1 = world(0.0, -o - r1)
    arc1 = CircularLane(
        c1,
        r1,
        h + math.pi / 2,
        h + math.pi / 2 - alpha,
        clockwise=False,
        width=w,
        speed_limit=speed,
    )
    c2 = world((r1 + radius) * math.sin(alpha), 0.0)
    arc2 = CircularLane(
        c2,
        radius,
        h - math.pi / 2 - alpha,
        h + math.pi / 2 + alpha,
        clockwise=True,
        width=w,
        speed_limit=speed,
    )
    c3 = world(0.0, o + r1)
    arc3 = CircularLane(
        c3,
        r1,
        h + alpha - math.pi / 2,
        h - math.pi / 2,
        clockwise=False,
        width=w,
        speed_limit=speed,
    )
    inner_f = seg.fwd_lanes[n - 1]
    inner_b = seg.bwd_lanes[n - 1]
    first, last = b.add_chain(
        inner_f[1], inner_b[0], [arc1, arc2, arc3], movement="uturn", priority=1, main=True
    )
    b.link(inner_f, first)
    b.link(last, inner_b)
    for lane in (arc1, arc2, arc3):
        b.junction_surfaces.append(b.lane_ring(lane, SHOULDER + APRON))
    # Pave the neck between the teardrop's mouths, up to its island.
    x_far = (r1 + radius) * math.sin(alpha) - radius + w / 2
    y = o + w / 2
    b.junction_polygons.append(
        shapely.Polygon([world(0, -y), world(x_far, -y), world(x_far, y), world(0, y)])
    )
    seg.fwd_in = {}
    seg.n_fwd = 0
    return seg


BLOCKS: dict[str, Block] = {
    "straight": straight,
    "parking_street": parking_street,
    "curve": curve,
    "intersection": intersection,
    "t_junction": t_junction,
    "roundabout": roundabout,
    "roundabout2": roundabout2,
    "on_ramp": on_ramp,
    "u_turn": u_turn,
}

#: Blocks after which the road ends (they must come last).
TERMINAL_BLOCKS: frozenset[str] = frozenset({"u_turn"})

BLOCK_NAMES: tuple[str, ...] = tuple(BLOCKS)

#: Blocks with a junction (drawn sequences keep two of the same kind apart where they can).
JUNCTION_BLOCKS: frozenset[str] = frozenset(
    {"intersection", "t_junction", "roundabout", "roundabout2"}
)
