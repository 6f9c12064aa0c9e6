"""City grid networks: a graph of junctions and streets turned into highway-env lanes.

The plan (:func:`draw_grid`) is a sheared, jittered lattice of ``nx x ny`` junctions joined by
streets; some inner streets are left out (merging two city blocks into one and making
T-junctions), some street lines are one-way, some streets are curved (a circular arc between
its two junctions), and the boundary junctions get streets that leave the map (entries and
exits, where traffic spawns and despawns). Every junction keeps 3 or 4 arms with neighbouring
arms ``junction_angle_deg`` apart, and every junction can be reached from an entry and reaches
an exit. :func:`build_grid` then builds each street with ``MapBuilder.road_segment`` between
the mouths of its two junctions and each junction with ``connect_junction``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from scenegym.maps.blocks import BlockParams
from scenegym.maps.builder import SHOULDER, ArcPath, CrossSection, MapBuilder, Socket, StraightPath
from scenegym.maps.junctions import Arm, arm_gaps, connect_junction, mouth_distances
from scenegym.maps.lanes import LaneIndex

if TYPE_CHECKING:
    from scenegym.scenario import MapConfig

__all__ = ["GridPlan", "Street", "draw_grid", "build_grid"]

#: Attempts at a plan whose junction angles and street lengths are valid (then no jitter).
MAX_DRAWS = 12

#: Streets shorter than this between their junction mouths are redrawn [m].
MIN_STREET = 24.0


@dataclasses.dataclass
class Street:
    """A street of the plan.

    Attributes:
        a: the junction it starts at.
        b: the junction it ends at, or -1 for a street leaving the map at ``outer``.
        one_way: 0 two-way, +1 traffic only from ``a`` to ``b``, -1 only from ``b`` to ``a``.
        bulge: heading of the street at ``a`` minus the chord heading [rad] (0: straight).
        outer: float64 ``[2]`` the end of a street leaving the map [m].
        major: the street belongs to the major direction (its movements go first).
    """

    a: int
    b: int
    one_way: int = 0
    bulge: float = 0.0
    outer: np.ndarray | None = None
    major: bool = False


@dataclasses.dataclass
class GridPlan:
    """Junction positions ``nodes [K, 2]`` [m], the streets and the grid shape ``(nx, ny)``."""

    nodes: np.ndarray
    streets: list[Street]
    shape: tuple[int, int]

    def heading_at(self, st: Street, node: int) -> float:
        """Outward heading of street ``st`` at junction ``node`` [rad]."""
        if st.b < 0:
            d = np.asarray(st.outer) - self.nodes[st.a]
            return math.atan2(d[1], d[0])
        d = self.nodes[st.b] - self.nodes[st.a]
        chord = math.atan2(d[1], d[0])
        if node == st.a:
            return chord + st.bulge
        return chord + math.pi - st.bulge

    def arms(self, node: int) -> list[int]:
        """Indices of the streets meeting at ``node``."""
        return [k for k, st in enumerate(self.streets) if node in (st.a, st.b)]


def _connected(plan: GridPlan) -> bool:
    """Every junction is reached from outside the map and reaches it (one-way streets count)."""
    k = len(plan.nodes)
    out = k  # the outside of the map
    fwd: dict[int, set[int]] = {i: set() for i in range(k + 1)}
    for st in plan.streets:
        a, b = st.a, (st.b if st.b >= 0 else out)
        if st.one_way >= 0:
            fwd[a].add(b)
        if st.one_way <= 0:
            fwd[b].add(a)
    bwd: dict[int, set[int]] = {i: set() for i in range(k + 1)}
    for a, succ in fwd.items():
        for b in succ:
            bwd[b].add(a)
    for graph in (fwd, bwd):
        seen, stack = {out}, [out]
        while stack:
            for m in graph[stack.pop()]:
                if m not in seen:
                    seen.add(m)
                    stack.append(m)
        if len(seen) != k + 1:
            return False
    return True


def draw_grid(config: MapConfig, rng: np.random.Generator, scale: float = 1.0) -> GridPlan:
    """Draw a grid plan; ``scale`` in [0, 1] scales the jitter, shear and bulges."""
    nx = int(rng.integers(config.grid_size[0], config.grid_size[1] + 1))
    ny = int(rng.integers(config.grid_size[0], config.grid_size[1] + 1))
    l1 = float(rng.uniform(*config.block_size))
    l2 = float(rng.uniform(*config.block_size))
    lo, hi = config.junction_angle_deg
    shear = math.radians(float(rng.uniform(-1.0, 1.0)) * min(20.0, (hi - lo) / 3)) * scale
    e1 = np.array([l1, 0.0])
    e2 = l2 * np.array([-math.sin(shear), math.cos(shear)])
    jit = 0.12 * min(l1, l2) * scale
    nodes = np.array(
        [i * e1 + j * e2 + rng.uniform(-jit, jit, 2) for i in range(nx) for j in range(ny)]
    )

    def node(i: int, j: int) -> int:
        return i * ny + j

    streets: list[Street] = []
    lines: dict[tuple[str, int], list[int]] = {}
    for i in range(nx):
        for j in range(ny):
            if i + 1 < nx:
                lines.setdefault(("row", j), []).append(len(streets))
                streets.append(Street(node(i, j), node(i + 1, j), major=True))
            if j + 1 < ny:
                lines.setdefault(("col", i), []).append(len(streets))
                streets.append(Street(node(i, j), node(i, j + 1)))
    # Streets leaving the map: every boundary junction may continue its grid lines outward.
    for i in range(nx):
        for j in range(ny):
            sides = []
            if i == 0:
                sides.append((-e1, ("row", j), True))
            if i == nx - 1:
                sides.append((e1, ("row", j), True))
            if j == 0:
                sides.append((-e2, ("col", i), False))
            if j == ny - 1:
                sides.append((e2, ("col", i), False))
            if not sides:
                continue
            keep = [rng.random() < 0.65 for _ in sides]
            if len(sides) == 2 and not any(keep):
                keep[int(rng.integers(2))] = True
            for (d, line, major), wanted in zip(sides, keep):
                if not wanted:
                    continue
                h = math.atan2(d[1], d[0]) + math.radians(float(rng.uniform(-8, 8))) * scale
                length = float(rng.uniform(45.0, 70.0))
                p = nodes[node(i, j)]
                outer = p + length * np.array([math.cos(h), math.sin(h)])
                lines.setdefault(line, []).append(len(streets))
                streets.append(Street(node(i, j), -1, outer=outer, major=major))
    # Leave out some inner streets: each end keeps 3 arms, the network stays connected.
    degree = np.zeros(len(nodes), dtype=np.int64)
    for st in streets:
        degree[st.a] += 1
        if st.b >= 0:
            degree[st.b] += 1
    inner = [
        k
        for k, st in enumerate(streets)
        if st.b >= 0
        and not (
            (st.major and nodes_on_ring(st.a, st.b, nx, ny, "row"))
            or (not st.major and nodes_on_ring(st.a, st.b, nx, ny, "col"))
        )
    ]
    dropped: set[int] = set()
    for k in inner:
        if rng.random() >= config.drop_prob:
            continue
        st = streets[k]
        if degree[st.a] <= 3 or degree[st.b] <= 3:
            continue
        dropped.add(k)
        degree[st.a] -= 1
        degree[st.b] -= 1
    # One-way street lines.
    directions = {line: int(rng.choice([-1, 1])) for line in sorted(lines)}
    one_way = [line for line in sorted(lines) if rng.random() < config.one_way_prob]
    # Curved streets.
    for st in streets:
        if st.b >= 0 and rng.random() < config.curve_prob:
            sign = 1.0 if rng.random() < 0.5 else -1.0
            st.bulge = sign * math.radians(float(rng.uniform(8.0, 16.0))) * scale
    plan = GridPlan(nodes, [st for k, st in enumerate(streets) if k not in dropped], (nx, ny))
    for line in one_way:
        members = [streets[k] for k in lines[line] if k not in dropped]
        for st in members:
            st.one_way = _line_direction(plan, st, directions[line], e1 if line[0] == "row" else e2)
        if not _connected(plan):
            for st in members:
                st.one_way = 0
    return plan


def nodes_on_ring(a: int, b: int, nx: int, ny: int, kind: str) -> bool:
    """Both junctions of a street lie on the outer ring of the grid, along that ring."""
    ia, ja, ib, jb = a // ny, a % ny, b // ny, b % ny
    if kind == "row":
        return ja == jb and ja in (0, ny - 1)
    return ia == ib and ia in (0, nx - 1)


def _line_direction(plan: GridPlan, st: Street, sign: int, axis: np.ndarray) -> int:
    """One-way direction of a street of a one-way line running ``sign * axis``."""
    a = plan.nodes[st.a]
    b = np.asarray(st.outer) if st.b < 0 else plan.nodes[st.b]
    return sign if float((b - a) @ axis) > 0 else -sign


def _plan_ok(plan: GridPlan, lo: float, hi: float) -> bool:
    """Neighbouring arms of every junction ``[lo, hi]`` rad apart (a T's open side wider)."""
    for node in range(len(plan.nodes)):
        arms = plan.arms(node)
        if len(arms) < 3:
            return False
        gaps = arm_gaps([plan.heading_at(plan.streets[k], node) for k in arms])
        if gaps.min() < lo - 1e-9:
            return False
        if len(arms) == 4 and gaps.max() > hi + 1e-9:
            return False
    return _connected(plan)


def _departs(st: Street, node: int) -> bool:
    """Traffic may leave junction ``node`` along street ``st``."""
    return st.one_way == 0 or (st.one_way > 0) == (node == st.a)


def _left_departs(plan: GridPlan, node: int, k: int) -> bool:
    """Junction ``node`` is a 4-way one and its leftmost arm, seen from street ``k``, can be
    turned into (a left-turn pocket on ``k`` is of use)."""
    arms = plan.arms(node)
    if len(arms) != 4:
        return False
    h_in = plan.heading_at(plan.streets[k], node) + math.pi
    others = [j for j in arms if j != k]
    left = max(
        others,
        key=lambda j: math.remainder(plan.heading_at(plan.streets[j], node) - h_in, 2 * math.pi),
    )
    return _departs(plan.streets[left], node)


def _edges(sec: CrossSection, n: int, one_way: int, outward_is_travel: bool) -> tuple[float, float]:
    """Paved edge offsets ``(lo, hi)`` of a street at a junction mouth, in the outward frame."""
    full = sec.median / 2 + n * sec.lane_width + SHOULDER
    if one_way == 0:
        return -full, full
    inner = sec.median / 2 + SHOULDER
    return (-full, inner) if outward_is_travel else (-inner, full)


def _pieces(
    pa: np.ndarray, ha: float, pb: np.ndarray, hb: float
) -> list[StraightPath | ArcPath] | None:
    """Road axis from ``pa`` (heading ``ha``) to ``pb`` (arriving with heading ``hb``): a
    straight line, or straight - arc - straight; None when the ends do not allow one."""
    turn = math.remainder(hb - ha, 2 * math.pi)
    d = pb - pa
    if abs(turn) < 1e-9:
        length = float(np.hypot(*d))
        return [StraightPath(pa, ha, length)] if length > 1.0 else None
    u1 = np.array([math.cos(ha), math.sin(ha)])
    u2 = np.array([math.cos(hb), math.sin(hb)])
    a, b = np.linalg.solve(np.stack([u1, u2], axis=1), d)
    if a < 2.0 or b < 2.0:
        return None
    t = min(a, b)
    r = t / math.tan(abs(turn) / 2)
    out: list[StraightPath | ArcPath] = []
    start = pa
    if a - t > 0.5:
        out.append(StraightPath(pa, ha, a - t))
        start = pa + (a - t) * u1
    out.append(ArcPath(start, ha, r, abs(turn), 1 if turn > 0 else -1))
    if b - t > 0.5:
        out.append(StraightPath(out[-1].end, hb, b - t))
    return out


def build_grid(
    config: MapConfig,
    rng: np.random.Generator,
    section: CrossSection,
    params: BlockParams,
    n: int,
) -> tuple[MapBuilder, list[str], tuple[LaneIndex, ...]]:
    """Build a city grid network.

    Args:
        config: the scenario's map configuration (``grid_size``, ``block_size``,
            ``one_way_prob``, ``curve_prob``, ``drop_prob``, ``junction_angle_deg``, ...).
        rng: the map's generator.
        section: the cross-section (lane width, median, sidewalk, speed limit).
        params: block knobs (``parking_prob``, ``left_turn_lanes``).
        n: lanes per direction (one-way streets have ``n`` lanes too).

    Returns:
        ``(builder, names, start_lanes)``: the builder holding lanes and surfaces, a short
        description of the network (``grid_NXxNY`` then counts of its junctions and streets)
        and the entry lanes the ego starts on.
    """
    lo, hi = (math.radians(a) for a in config.junction_angle_deg)
    w = section.lane_width
    pockets_ok = params.left_turn_lanes and section.median >= w - 1e-6
    for draw in range(MAX_DRAWS + 1):
        scale = 1.0 if draw < MAX_DRAWS else 0.0
        plan = draw_grid(config, rng, scale)
        if not _plan_ok(plan, lo, hi):
            continue
        b = MapBuilder.for_config(section, rng, config)
        try:
            start_lanes = _build(b, plan, n, params, pockets_ok)
        except _Short:
            continue
        break
    else:  # pragma: no cover - the unjittered grid always builds
        raise RuntimeError("no valid grid network")
    deg = [len(plan.arms(k)) for k in range(len(plan.nodes))]
    names = [
        f"grid_{plan.shape[0]}x{plan.shape[1]}",
        f"junction4:{deg.count(4)}",
        f"junction3:{deg.count(3)}",
        f"one_way:{sum(1 for st in plan.streets if st.one_way)}",
        f"curved:{sum(1 for st in plan.streets if st.bulge)}",
        f"exits:{sum(1 for st in plan.streets if st.b < 0)}",
    ]
    return b, names, start_lanes


class _Short(Exception):
    """A street of the plan is too short between its junctions' mouths."""


def _build(
    b: MapBuilder, plan: GridPlan, n: int, params: BlockParams, pockets_ok: bool
) -> tuple[LaneIndex, ...]:
    """Lanes and surfaces of a plan; returns the ego's start lanes."""
    sec = b.section
    rng = b.rng
    k_nodes = len(plan.nodes)
    arms_of = [plan.arms(k) for k in range(k_nodes)]
    # Mouth distances per (node, street).
    mouth: dict[tuple[int, int], float] = {}
    edges: dict[tuple[int, int], tuple[float, float]] = {}
    for node in range(k_nodes):
        rc = float(rng.uniform(4.0, 7.0))
        hs, los, his = [], [], []
        for k in arms_of[node]:
            st = plan.streets[k]
            travel_out = (st.one_way > 0) == (node == st.a)
            e = _edges(sec, n, st.one_way, travel_out)
            edges[(node, k)] = e
            hs.append(plan.heading_at(st, node))
            los.append(e[0])
            his.append(e[1])
        for k, d in zip(arms_of[node], mouth_distances(hs, los, his, rc)):
            mouth[(node, k)] = float(d)
    arms: dict[tuple[int, int], Arm] = {}
    starts: list[tuple[LaneIndex, ...]] = []
    for k, st in enumerate(plan.streets):
        ha = plan.heading_at(st, st.a)
        pa = plan.nodes[st.a] + mouth[(st.a, k)] * np.array([math.cos(ha), math.sin(ha)])
        if st.b >= 0:
            hb_out = plan.heading_at(st, st.b)
            pb = plan.nodes[st.b] + mouth[(st.b, k)] * np.array(
                [math.cos(hb_out), math.sin(hb_out)]
            )
            hb = hb_out + math.pi
        else:
            pb, hb = np.asarray(st.outer, dtype=np.float64), ha
            if float((pb - pa) @ np.array([math.cos(ha), math.sin(ha)])) < MIN_STREET:
                raise _Short
        # Build in the direction of travel (one-way) or from a to b.
        reverse = st.one_way < 0
        if reverse:
            p0, h0, p1, h1 = pb, hb + math.pi, pa, ha + math.pi
        else:
            p0, h0, p1, h1 = pa, ha, pb, hb
        pieces = _pieces(p0, h0, p1, h1)
        if pieces is None or sum(p.length for p in pieces) < MIN_STREET:
            raise _Short
        nb = 0 if st.one_way else n
        node0 = st.b if reverse else st.a  # the junction at the start of the pieces (or -1)
        node1 = st.a if reverse else st.b
        pocket0 = nb > 0 and node0 >= 0 and pockets_ok and _left_departs(plan, node0, k)
        pocket1 = nb > 0 and node1 >= 0 and pockets_ok and _left_departs(plan, node1, k)
        path = pieces[0]
        if len(pieces) == 1 and isinstance(path, StraightPath) and path.length >= 60.0:
            end = min(30.0, path.length / 4)
            u = path.u
            pieces = [
                StraightPath(path.start, path.heading, end),
                StraightPath(path.start + end * u, path.heading, path.length - 2 * end),
                StraightPath(path.start + (path.length - end) * u, path.heading, end),
            ]
        else:
            pocket0 = pocket1 = False
        sock = Socket(p0, h0, n, nb, b.node("g"), b.node("g"))
        segs: list[Socket] = []
        for i, path in enumerate(pieces):
            middle = len(pieces) == 3 and i == 1 and isinstance(path, StraightPath)
            parking = (
                middle and bool(rng.random() < params.parking_prob),
                middle and nb > 0 and bool(rng.random() < params.parking_prob),
            )
            sock = b.road_segment(
                sock,
                path,
                n_fwd=n,
                n_bwd=nb,
                pocket_fwd=pocket1 and i == len(pieces) - 1,
                pocket_bwd=pocket0 and i == 0,
                parking=parking,
                main=False,
                priority=1,
            )
            segs.append(sock)
        first, last = segs[0], segs[-1]
        for node, seg_end, at_start, pocket in (
            (node0, first, True, pocket0),
            (node1, last, False, pocket1),
        ):
            if node < 0:
                # The end of the map: lanes leaving exit, lanes arriving enter.
                leaving = seg_end.bwd_lanes if at_start else seg_end.fwd_lanes
                arriving = seg_end.fwd_lanes if at_start else seg_end.bwd_lanes
                for idx in leaving:
                    b.lanes[idx].exit = True
                    b.exits.append(idx)
                entering = [idx for idx in arriving if idx[2] < n]  # not a pocket
                for idx in entering:
                    b.lanes[idx].entry = True
                    b.entries.append(idx)
                if entering:
                    starts.append(tuple(entering))
                continue
            h_out = h0 if at_start else h1 + math.pi
            m_pos = p0 if at_start else p1
            approach = seg_end.bwd_lanes if at_start else seg_end.fwd_lanes
            depart = seg_end.fwd_lanes if at_start else seg_end.bwd_lanes
            e = edges[(node, k)]
            arms[(node, k)] = Arm(
                h_out, m_pos, e[0], e[1], list(approach), list(depart), pocket, st.major
            )
    for node in range(k_nodes):
        connect_junction(b, [arms[(node, k)] for k in arms_of[node]], sec.speed_limit)
    return starts[int(rng.integers(len(starts)))] if starts else ()
