"""Conflicts between actors: oriented-box overlap tests (separating axes in numba, with numpy
and shapely references) and :class:`ConflictResolver`, which predicts every vehicle's path a few
seconds ahead along its lanes and tells the vehicle that must give way how hard to brake."""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np
import shapely
from highway_env.road.lane import CircularLane, StraightLane

from scenegym.geometry import box_corners, wrap_angle
from scenegym.maps.generate import RoadMap
from scenegym.maps.lanes import LaneIndex, LaneInfo, lane_headings, sample_lane
from scenegym.traffic.routing import default_next, ring_next, sdv_next
from scenegym.traffic.vehicles import PullOutVehicle, SceneVehicle

__all__ = [
    "HORIZON",
    "ConflictResolver",
    "boxes_overlap",
    "boxes_overlap_numpy",
    "boxes_overlap_reference",
    "corners_overlap",
    "corners_overlap_numpy",
    "overlapping_pairs",
]

HORIZON = np.arange(0.0, 4.01, 0.5)  # [s] prediction times of the conflict check
CROSS_MIN_SPEED = 3.0  # [m/s] speed floor of predicted paths (a stopped car looks ahead too)
SYNC_LAG = 2  # predicted boxes within this many samples (1 s) of each other count as meeting
STOP_MARGIN = 1.0  # [m] a yielding vehicle stops this far before the other's swept path
SAME_LANE_OFFSET = 0.8  # [m] vehicles on one lane this close across it are in line
HIT_MARGIN = 0.3  # [m] ... or short of the last predicted box clear of the other's current box
COMMIT_BRAKE = 3.0  # [m/s^2] a vehicle that would brake harder to give way goes first instead


@numba.njit(cache=True, inline="always")
def _sat_one(ca, cb, axes, tol):  # pragma: no cover
    """Whether no axis of ``axes`` (``[4, 2]``) separates the corners ``ca`` and ``cb``
    (``[4, 2]``) by more than ``-tol``. Each projection is ``x * ax + y * ay`` and each test
    ``max <= min + tol``, as in the numpy references, so the results are the same bit for
    bit."""
    for k in range(4):
        ax = axes[k, 0]
        ay = axes[k, 1]
        a_lo = a_hi = ca[0, 0] * ax + ca[0, 1] * ay
        b_lo = b_hi = cb[0, 0] * ax + cb[0, 1] * ay
        nan = math.isnan(a_lo) or math.isnan(b_lo)
        for c in range(1, 4):
            pa = ca[c, 0] * ax + ca[c, 1] * ay
            pb = cb[c, 0] * ax + cb[c, 1] * ay
            nan = nan or math.isnan(pa) or math.isnan(pb)
            a_lo = min(a_lo, pa)
            a_hi = max(a_hi, pa)
            b_lo = min(b_lo, pb)
            b_hi = max(b_hi, pb)
        if nan:
            continue  # numpy's NaN extremes compare False: the axis does not separate
        if a_hi <= b_lo + tol or b_hi <= a_lo + tol:
            return False
    return True


@numba.njit(cache=True)
def _sat_kernel(ca, cb, axes, tol, out):  # pragma: no cover
    """Separating axes: ``out[i]`` = no axis of ``axes[i]`` (``[N, 4, 2]``) separates the
    corners ``ca[i]`` and ``cb[i]`` (``[N, 4, 2]``) by more than ``-tol`` (``_sat_one``)."""
    for i in range(ca.shape[0]):
        out[i] = _sat_one(ca[i], cb[i], axes[i], tol)


# Corner signs of ``geometry.box_corners``: front-left, rear-left, rear-right, front-right.
_SX = np.array([0.5, -0.5, -0.5, 0.5])
_SY = np.array([0.5, 0.5, -0.5, -0.5])


@numba.njit(cache=True, inline="always")
def _box_frame(box, corners, axes, k0):  # pragma: no cover
    """``box``'s corners into ``corners [4, 2]`` and its two edge directions into
    ``axes[k0], axes[k0 + 1]``, with ``box_corners``'s and ``boxes_overlap_numpy``'s
    operations in their order (the same bits)."""
    x, y, length, width, theta = box[0], box[1], box[2], box[3], box[4]
    c = math.cos(theta)
    s = math.sin(theta)
    for j in range(4):
        dx = length * _SX[j]
        dy = width * _SY[j]
        corners[j, 0] = x + c * dx - s * dy
        corners[j, 1] = y + s * dx + c * dy
    axes[k0, 0] = c
    axes[k0, 1] = s
    quarter = theta + np.pi / 2
    axes[k0 + 1, 0] = math.cos(quarter)
    axes[k0 + 1, 1] = math.sin(quarter)


@numba.njit(cache=True)
def _boxes_sat_kernel(a, b, tol, out):  # pragma: no cover
    """``out[i]``: boxes ``a[i]`` and ``b[i]`` (``[N, 5]``) overlap (``_sat_one`` on their
    corners and edge directions, computed here instead of in numpy)."""
    ca = np.empty((4, 2))
    cb = np.empty((4, 2))
    axes = np.empty((4, 2))
    for i in range(a.shape[0]):
        _box_frame(a[i], ca, axes, 0)
        _box_frame(b[i], cb, axes, 2)
        out[i] = _sat_one(ca, cb, axes, tol)


def _sat(ca: np.ndarray, cb: np.ndarray, axes: np.ndarray, tol: float) -> np.ndarray:
    """:func:`_sat_kernel` over broadcast ``ca, cb [..., 4, 2]`` and ``axes [..., 4, 2]``."""
    shape = np.broadcast_shapes(ca.shape[:-2], cb.shape[:-2], axes.shape[:-2])
    flat = [
        np.ascontiguousarray(np.broadcast_to(x, (*shape, 4, 2)), dtype=np.float64).reshape(-1, 4, 2)
        for x in (ca, cb, axes)
    ]
    out = np.empty(flat[0].shape[0], dtype=np.bool_)
    if out.size:
        _sat_kernel(flat[0], flat[1], flat[2], float(tol), out)
    return out.reshape(shape)


def boxes_overlap(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Whether boxes ``a[i]`` and ``b[i]`` overlap with positive area (a numba
    separating-axis test; :func:`boxes_overlap_numpy` and :func:`boxes_overlap_reference`,
    shapely, are the plain versions).

    Args:
        a, b: float ``[..., 5]`` boxes ``(x, y, l, w, theta)``, broadcastable.
        tol: boxes closer than touching by less than ``tol`` [m] count as separate.

    Returns:
        bool ``[...]``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    if a.shape[-1:] != (5,):
        raise ValueError(f"boxes must have shape [..., 5], got {a.shape}")
    shape = a.shape[:-1]
    out = np.empty(int(np.prod(shape)), dtype=np.bool_)
    if out.size:
        flat_a = np.ascontiguousarray(a).reshape(-1, 5)
        flat_b = np.ascontiguousarray(b).reshape(-1, 5)
        _boxes_sat_kernel(flat_a, flat_b, float(tol), out)
    return out.reshape(shape)


def boxes_overlap_numpy(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Vectorized numpy version of :func:`boxes_overlap` (same arguments, same result)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    ca = box_corners(a)  # [..., 4, 2]
    cb = box_corners(b)
    overlap = np.ones(a.shape[:-1], dtype=bool)
    for theta in (a[..., 4], b[..., 4]):
        for ang in (theta, theta + np.pi / 2):
            axis = np.stack([np.cos(ang), np.sin(ang)], axis=-1)[..., None, :]
            pa = (ca * axis).sum(-1)
            pb = (cb * axis).sum(-1)
            sep = (pa.max(-1) <= pb.min(-1) + tol) | (pb.max(-1) <= pa.min(-1) + tol)
            overlap &= ~sep
    return overlap


def corners_overlap(
    ca: np.ndarray, cb: np.ndarray, ha: np.ndarray, hb: np.ndarray, tol: float = 1e-9
) -> np.ndarray:
    """Separating-axis overlap test on precomputed corners (numba; :func:`corners_overlap_numpy`
    is the plain version).

    Args:
        ca, cb: float ``[..., 4, 2]`` corners (broadcastable).
        ha, hb: float ``[...]`` headings of the boxes [rad] (their edge directions).

    Returns:
        bool ``[...]``: positive-area overlap.
    """
    ha, hb = np.asarray(ha, dtype=np.float64), np.asarray(hb, dtype=np.float64)
    parts = []
    for theta in (ha, hb):
        c, s = np.cos(theta), np.sin(theta)
        parts += [np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)]
    shape = np.broadcast_shapes(*(p.shape for p in parts))
    axes = np.stack([np.broadcast_to(p, shape) for p in parts], axis=-2)
    return _sat(np.asarray(ca, dtype=np.float64), np.asarray(cb, dtype=np.float64), axes, tol)


def corners_overlap_numpy(
    ca: np.ndarray, cb: np.ndarray, ha: np.ndarray, hb: np.ndarray, tol: float = 1e-9
) -> np.ndarray:
    """Vectorized numpy version of :func:`corners_overlap` (same arguments, same result)."""
    overlap = None
    for theta in (ha, hb):
        c, s = np.cos(theta), np.sin(theta)
        for ax, ay in ((c, s), (-s, c)):
            pa = ca[..., 0] * ax[..., None] + ca[..., 1] * ay[..., None]
            pb = cb[..., 0] * ax[..., None] + cb[..., 1] * ay[..., None]
            sep = (pa.max(-1) <= pb.min(-1) + tol) | (pb.max(-1) <= pa.min(-1) + tol)
            overlap = ~sep if overlap is None else overlap & ~sep
    assert overlap is not None
    return overlap


def boxes_overlap_reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Plain shapely loop: the reference for :func:`boxes_overlap` (``[N, 5]`` inputs)."""
    out = []
    for ba, bb in zip(np.asarray(a), np.asarray(b)):
        pa = shapely.Polygon(box_corners(ba))
        pb = shapely.Polygon(box_corners(bb))
        out.append(pa.intersection(pb).area > 1e-9)
    return np.array(out, dtype=bool)


def overlapping_pairs(boxes: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Index pairs ``(i, j)``, ``i < j``, of overlapping boxes among ``boxes [A, 5]``.

    A bounding-circle test prunes the pairs before the exact test. Returns int64 ``[P, 2]``.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    n = boxes.shape[0]
    if valid is None:
        valid = np.isfinite(boxes).all(-1)
    idx = np.flatnonzero(valid)
    if len(idx) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    bx = boxes[idx]
    rad = 0.5 * np.hypot(bx[:, 2], bx[:, 3])
    dx = bx[:, None, 0] - bx[None, :, 0]
    dy = bx[:, None, 1] - bx[None, :, 1]
    d = np.sqrt(dx * dx + dy * dy)  # np.linalg.norm's operations, without its [A, A, 2] copy
    near = d < rad[:, None] + rad[None, :]
    ii, jj = np.nonzero(np.triu(near, 1))
    if len(ii) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    hit = boxes_overlap(bx[ii], bx[jj])
    out = np.stack([idx[ii[hit]], idx[jj[hit]]], axis=-1).astype(np.int64)
    assert out.size == 0 or out.max() < n
    return out


def _set_yield(v: SceneVehicle, acc: float) -> None:
    """Lower ``v.yield_acc`` to ``acc`` [m/s^2], capped at ``v.MAX_BRAKE`` unless it is a stop
    within one 0.1 s step."""
    acc = float(max(acc, -v.MAX_BRAKE)) if acc > -v.speed / 0.1 else float(acc)
    v.yield_acc = acc if v.yield_acc is None else min(v.yield_acc, acc)


def _free_distance(a: np.ndarray, b: np.ndarray, obstacle: np.ndarray, steps: int = 10) -> float:
    """How far [m] a box can move from ``a`` toward ``b`` (boxes ``[5]``, linearly
    interpolated in ``steps`` steps) before it overlaps ``obstacle``."""
    t = np.arange(1, steps + 1) / steps
    boxes = a + (b - a) * t[:, None]
    boxes[:, 4] = a[4] + wrap_angle(b[4] - a[4]) * t
    hit = boxes_overlap(boxes, obstacle[None])
    k = int(np.argmax(hit)) if hit.any() else steps
    return float(np.hypot(*(b[:2] - a[:2]))) * k / steps


class ConflictResolver:
    """Who gives way to whom on one ``RoadMap``.

    Collisions are prevented rather than simulated: the paths of nearby vehicles are predicted
    ``HORIZON`` seconds ahead along their lanes and the vehicle that should give way brakes to
    stop before the conflict, at the constant deceleration that stops it there. Commitment: a
    vehicle that can no longer stop before the other's path at ``COMMIT_BRAKE`` goes first when
    the other can stop more gently (instead of an emergency stop inside the other's path); a
    vehicle blocked by a box stops short of the box itself when its swept path is too close.

    Args:
        road_map: the map (lane graph and lane metadata).
        dt: time step of the simulation [s].
        priority: optional hook ``(lane, map rank) -> rank now`` that adjusts the right of way
            of a lane (the traffic lights' ``SignalController.priority``); None: the map's.
    """

    def __init__(
        self,
        road_map: RoadMap,
        dt: float,
        priority: Callable[[LaneIndex, int], int] | None = None,
    ) -> None:
        self.map = road_map
        self.dt = float(dt)
        self.priority = priority
        # The last prediction per vehicle and what it depends on: a vehicle standing still
        # (same pose, lanes and plan) gets it again without recomputing.
        self._last: dict[int, tuple[tuple, np.ndarray, np.ndarray]] = {}

    def _priority(self, idx: LaneIndex, info: LaneInfo) -> int:
        base = int(info.priority)
        return base if self.priority is None else int(self.priority(idx, base))

    def _predict(self, v: SceneVehicle, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted centres ``[K, 2]`` and headings ``[K]`` at ``HORIZON`` at constant speed
        (laterally: the vehicle's lane-change plan, else its present offset)."""
        d = speed * HORIZON
        if isinstance(v, PullOutVehicle):
            pos, h = v.pose_at(v.path_pos + d)
            return pos, h
        key = None
        if v.lane_change is None:
            x, y = v.position.tolist()
            key = (x, y, float(v.heading), speed, v.target_lane_index, v.next_lane, v.movement)
            last = self._last.get(v.actor_id)
            if last is not None and last[0] == key:
                return last[1], last[2]
        pos, hdg = self._predict_lanes(v, d)
        if key is not None:
            self._last[v.actor_id] = (key, pos, hdg)
        return pos, hdg

    def forget(self, actor_id: int) -> None:
        """Drop what is kept of a vehicle that left."""
        self._last.pop(actor_id, None)

    def _predict_lanes(self, v: SceneVehicle, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_predict` along the lanes for travel distances ``d`` ``[K]`` [m]."""
        net = self.map.network
        idx = v.target_lane_index
        lane = net.get_lane(idx)
        s0, lat0 = lane.local_coordinates(v.position)
        s0 = max(float(s0), 0.0)
        chain = self._lanes_ahead(v)
        k_n = len(d)
        pos = np.empty((k_n, 2))
        hdg = np.empty(k_n)
        planned = v.predicted_lateral(d)
        lat = np.full(len(d), float(lat0)) if planned is None else planned
        s_rel = s0 + d  # increasing
        start = 0
        for k, li in enumerate(chain):
            ln = net.get_lane(li)
            end = k_n if k == len(chain) - 1 else int(np.searchsorted(s_rel, ln.length, "right"))
            if end > start:
                ss = s_rel[start:end]
                if type(ln) is StraightLane:  # sample_lane's formulas, without its checks
                    pos[start:end] = (
                        ln.start[None, :]
                        + ss[:, None] * ln.direction
                        + lat[start:end, None] * ln.direction_lateral
                    )
                    hdg[start:end] = float(ln.heading)
                elif type(ln) is CircularLane:  # sample_lane's and lane_headings' formulas
                    phi = ln.direction * ss / ln.radius + ln.start_phase
                    rad = ln.radius - lat[start:end] * ln.direction
                    pos[start:end, 0] = ln.center[0] + rad * np.cos(phi)
                    pos[start:end, 1] = ln.center[1] + rad * np.sin(phi)
                    hdg[start:end] = phi + np.pi / 2 * ln.direction
                else:
                    pos[start:end] = sample_lane(ln, ss, lat[start:end])
                    hdg[start:end] = lane_headings(ln, ss)
            start = end
            if start >= k_n:
                break
            s_rel = s_rel - ln.length
        pos[0] = v.position
        hdg[0] = v.heading
        return pos, hdg

    def _lanes_ahead(self, v: SceneVehicle) -> list[LaneIndex]:
        """``v``'s target lane, the lane it takes next, and the one after that as the router
        will choose it where that is decided: the ego's toward the far exit
        (:func:`~scenegym.traffic.routing.sdv_next`), else the successor with the movement ``v``
        plans at the next junction, else the straight one, else the first but a U-turn
        (:func:`~scenegym.traffic.routing.default_next`); on a roundabout, toward the exit
        planned at its entry (:func:`~scenegym.traffic.routing.ring_next`)."""
        chain = [v.target_lane_index]
        if v.next_lane is None:
            return chain
        chain.append(v.next_lane)
        succ = self.map.lanes[v.next_lane].successors
        if not succ:
            return chain
        moves = [self.map.lanes[k].movement for k in succ]
        ring = ring_next(self.map, v, succ)
        if v.is_ego:  # the router's rule for the ego: toward the far exit
            chain.append(sdv_next(self.map, succ))
        elif ring is not None:  # a roundabout's planned exit
            chain.append(ring)
        elif v.movement is not None and v.movement in moves:
            chain.append(succ[moves.index(v.movement)])
        else:
            chain.append(default_next(self.map, succ))
        return chain

    def _chain_key(self, v: SceneVehicle) -> frozenset | None:
        """The ordinary lanes v will drive on in the horizon, or None when v changes lanes,
        crosses a junction, merges or pulls out (then its path is checked against all)."""
        if isinstance(v, PullOutVehicle) or v.lane_index != v.target_lane_index:
            return None
        out = self._lanes_ahead(v)
        for idx in out:
            info = self.map.lanes[idx]
            if info.junction or info.ending or info.priority == 0:
                return None
        return frozenset(out)

    def right_of_way(self, v: SceneVehicle) -> tuple[int, int, float, int]:
        """Right-of-way key of ``v``: the lower key gives way.

        ``(priority, on a junction, -time to the lane end [s], -actor id)``: lane priority
        (of the junction lane ahead when approaching one), junction occupancy, arrival order,
        then id; a pull-out always has the lowest.
        """
        info = self.map.lanes.get(v.target_lane_index)
        if isinstance(v, PullOutVehicle):
            return (-1, 0, 0.0, -v.actor_id)
        on_junction = 1 if info is not None and info.junction else 0
        prio = self._priority(v.target_lane_index, info) if info is not None else 0
        if not on_junction and v.next_lane is not None:
            nxt = self.map.lanes[v.next_lane]
            if nxt.junction:
                prio = self._priority(v.next_lane, nxt)
        lane = self.map.network.get_lane(v.target_lane_index)
        s, _ = lane.local_coordinates(v.position)
        eta = (lane.length - s) / max(v.speed, 1.0)
        return (prio, on_junction, -eta, -v.actor_id)

    def resolve(self, vs: list[SceneVehicle]) -> None:
        """Set ``yield_acc`` [m/s^2] (None: no need to yield) of every vehicle of ``vs`` that
        must give way this tick.

        Pairs whose swept predicted boxes can meet are tested at once: followers (same
        direction, one behind the other) brake to hold a gap; for crossing or merging pairs the
        vehicle whose path runs into the other's current box gives way, else the one with the
        lower right-of-way key (junction occupancy, lane priority, arrival order, id), unless it
        is committed (it cannot stop comfortably and the other can stop more gently).
        """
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
        # Two vehicles in line on one lane (both on it, keeping to it, at most
        # SAME_LANE_OFFSET apart across it) follow each other along it, however much it
        # curves (on a tight turn their headings and sideways offset can differ more than
        # above): their gap is measured along the lane.
        for p_ in np.flatnonzero(~following):
            a, b = vs[int(ii[p_])], vs[int(jj[p_])]
            if (
                a.target_lane_index != b.target_lane_index
                or a.lane_index != a.target_lane_index
                or b.lane_index != b.target_lane_index
                or isinstance(a, PullOutVehicle)
                or isinstance(b, PullOutVehicle)
            ):
                continue
            lane = self.map.network.get_lane(a.target_lane_index)
            s_a, r_a = lane.local_coordinates(a.position)
            s_b, r_b = lane.local_coordinates(b.position)
            if abs(r_b - r_a) > SAME_LANE_OFFSET:
                continue  # side by side (one still turning in): a crossing pair
            lon[p_] = s_b - s_a
            dh[p_] = 0.0
            following[p_] = True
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
                _set_yield(vs[f], acc)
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
        # hit_j: i's path runs into j's current box.
        hit_jm = np.asarray(
            corners_overlap(core_c[ci, 1:], core_c[cj, :1], core[ci, 1:, 4], core[cj, :1, 4])
        )
        hit_im = np.asarray(
            corners_overlap(core_c[cj, 1:], core_c[ci, :1], core[cj, 1:, 4], core[ci, :1, 4])
        )
        hit_j = np.asarray(hit_jm.any(1))
        hit_i = np.asarray(hit_im.any(1))
        # The first predicted time at which the path runs into the other's current box.
        khit_i = hit_jm.argmax(1) + 1
        khit_j = hit_im.argmax(1) + 1
        enter_i = np.asarray(m.any(2))  # [P, K]: i's box at time a is on j's swept path
        enter_j = np.asarray(m.any(1))
        first_i = np.where(enter_i.any(1), enter_i.argmax(1), k_n)
        first_j = np.where(enter_j.any(1), enter_j.argmax(1), k_n)
        for p_ in np.flatnonzero(sync | hit_j | hit_i):
            i, j = int(ci[p_]), int(cj[p_])
            hj, hi_ = bool(hit_j[p_]), bool(hit_i[p_])
            fi, fj = int(first_i[p_]), int(first_j[p_])
            if hj or hi_:
                # The other's current box is in the way: stop before its swept path or, when
                # that is too late for a comfortable stop, short of the box itself.
                yielders = []
                # Where each would stand on the other's way from 0.5 s on ([K]: i's box at
                # time a meets j's boxes of later times, and j's likewise).
                if hj:
                    yielders.append((i, fi, int(khit_i[p_]), j, np.asarray(m[p_, :, 1:].any(1))))
                if hi_:
                    yielders.append((j, fj, int(khit_j[p_]), i, np.asarray(m[p_, 1:, :].any(0))))
            else:
                y, o, fy, fo = (i, j, fi, fj)
                if self.right_of_way(vs[i]) >= self.right_of_way(vs[j]):
                    y, o, fy, fo = (j, i, fj, fi)
                # Commitment: a vehicle that can no longer stop comfortably before the other's
                # path goes first when the other can stop more gently.
                acc_y = self._stop_acc(vs[y], fy)
                if acc_y < -COMMIT_BRAKE and self._stop_acc(vs[o], fo) > acc_y:
                    y, fy = o, fo
                yielders = [(y, fy, fy, -1, np.zeros(k_n, dtype=bool))]
            for y, k0, k1, other, on_path in yielders:
                # Stop before entering the other's swept path.
                acc = self._stop_acc(vs[y], k0)
                # ... or, when that is harsh, short of the other's box, unless waiting there
                # would stand on the way the other is about to take (it turns across).
                if acc < -COMMIT_BRAKE and k1 > k0 and not on_path[k1 - 1]:
                    acc = max(acc, self._stop_acc(vs[y], k1 - 1, HIT_MARGIN))
                    if acc < -COMMIT_BRAKE:
                        # Where between the last clear sample and the first blocked one.
                        free = _free_distance(core[y, k1 - 1], core[y, k1], core[other, 0])
                        d = max(speed[y], CROSS_MIN_SPEED) * float(HORIZON[k1 - 1]) + free
                        if d - HIT_MARGIN > 0.05:
                            acc = max(acc, -(vs[y].speed ** 2) / (2 * (d - HIT_MARGIN)))
                _set_yield(vs[y], acc)

    def _stop_acc(self, v: SceneVehicle, k0: int, margin: float = STOP_MARGIN) -> float:
        """Constant deceleration [m/s^2] (negative) that stops ``v`` ``margin`` [m] before its
        predicted box at ``HORIZON[k0]`` (``-speed / dt``, a stop within one step, when that is
        too close; 0 when ``k0`` is past the horizon)."""
        if k0 >= len(HORIZON):
            return 0.0
        d_stop = max(v.speed, CROSS_MIN_SPEED) * float(HORIZON[k0]) - margin
        if d_stop <= 0.3:
            return -v.speed / self.dt
        return -(v.speed**2) / (2 * d_stop)
