"""The on-lane tests of every lane of a network at once.

``SceneRoad.neighbour_vehicles`` asks, for a few hundred lanes per tick, which vehicles
``lane.on_lane(p, margin=1)`` accepts and at which longitudinal coordinate
(:func:`scenegym.traffic.vehicles.lane_hits`, one lane against every vehicle). A
:class:`LaneTable` holds the straight, sine and circular lanes of a network as arrays and
answers for all of them with one set of array operations per tick (``[L, N]``: lanes by
vehicles), highway-env's ``local_coordinates`` formulas vectorized (``lane_hits``, which loops
over the lanes' own methods, is the reference); other lane types are left to ``lane_hits``.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

__all__ = ["LaneTable"]


class LaneTable:
    """Straight (and sine) and circular lanes of ``network`` as arrays.

    After :meth:`update` with the vehicles' positions, :meth:`hits` gives a lane's
    ``(indices [M], lon [M])`` as ``lane_hits(lane, positions)`` does, or None for a lane the
    table does not hold.
    """

    def __init__(self, network: RoadNetwork) -> None:
        lanes = [ln for to_dict in network.graph.values() for ls in to_dict.values() for ln in ls]
        flat = [ln for ln in lanes if type(ln) is StraightLane or type(ln) is SineLane]
        ring = [ln for ln in lanes if type(ln) is CircularLane]
        self._lanes = flat + ring  # kept alive: rows are found by id()
        self._row: dict[int, tuple[int, int]] = {}
        for k, ln in enumerate(flat):
            self._row[id(ln)] = (0, k)
        for k, ln in enumerate(ring):
            self._row[id(ln)] = (1, k)

        def col(values: list[float]) -> np.ndarray:
            return np.array(values, dtype=np.float64).reshape(-1, 1)

        def limits(ls: list[AbstractLane]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            half = col([ln.width / 2 + 1.0 for ln in ls])
            lo = col([-ln.VEHICLE_LENGTH for ln in ls])
            hi = col([ln.length + ln.VEHICLE_LENGTH for ln in ls])
            return half, lo, hi

        self._start = np.array([ln.start for ln in flat], dtype=np.float64).reshape(-1, 2)
        self._dir = np.array([ln.direction for ln in flat], dtype=np.float64).reshape(-1, 2)
        self._lat = np.array([ln.direction_lateral for ln in flat], dtype=np.float64).reshape(-1, 2)
        sine = [type(ln) is SineLane for ln in flat]
        self._sine = np.flatnonzero(sine)
        self._wave = np.array(
            [[ln.amplitude, ln.pulsation, ln.phase] for ln, s in zip(flat, sine) if s],
            dtype=np.float64,
        ).reshape(-1, 3)
        self._flat_limits = limits(flat)
        self._center = np.array([ln.center for ln in ring], dtype=np.float64).reshape(-1, 2)
        self._phase0 = col([ln.start_phase for ln in ring])
        self._sense = col([ln.direction for ln in ring])
        self._radius = col([ln.radius for ln in ring])
        self._ring_limits = limits(ring)
        self._ok: tuple[np.ndarray, np.ndarray] | None = None
        self._lon: tuple[np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self._lanes)

    def update(self, positions: np.ndarray) -> None:
        """The tests of every lane against the vehicles at ``positions`` ``[N, 2]`` [m]."""
        px = positions[:, 0][None, :]
        py = positions[:, 1][None, :]
        dx = px - self._start[:, 0:1]
        dy = py - self._start[:, 1:2]
        lon_f = dx * self._dir[:, 0:1] + dy * self._dir[:, 1:2]
        lat_f = dx * self._lat[:, 0:1] + dy * self._lat[:, 1:2]
        if len(self._sine):
            amp, puls, phase = (self._wave[:, k : k + 1] for k in range(3))
            lat_f[self._sine] -= amp * np.sin(puls * lon_f[self._sine] + phase)
        half, lo, hi = self._flat_limits
        ok_f = (np.abs(lat_f) <= half) & (lon_f >= lo) & (lon_f < hi)
        cx = px - self._center[:, 0:1]
        cy = py - self._center[:, 1:2]
        phi = np.arctan2(cy, cx)
        phi = self._phase0 + (np.remainder(phi - self._phase0 + np.pi, 2 * np.pi) - np.pi)
        r = np.sqrt(cx * cx + cy * cy)
        lon_c = self._sense * (phi - self._phase0) * self._radius
        lat_c = self._sense * (self._radius - r)
        half, lo, hi = self._ring_limits
        ok_c = (np.abs(lat_c) <= half) & (lon_c >= lo) & (lon_c < hi)
        self._ok = (ok_f, ok_c)
        self._lon = (lon_f, lon_c)

    def hits(self, lane: AbstractLane) -> tuple[np.ndarray, np.ndarray] | None:
        """``(indices [M], lon [M])`` of the vehicles on ``lane`` (as ``lane_hits``), or None
        when the table does not hold it. Requires :meth:`update` first."""
        where = self._row.get(id(lane))
        if where is None:
            return None
        if self._ok is None or self._lon is None:
            raise RuntimeError("LaneTable.hits before update")
        kind, row = where
        idx = np.flatnonzero(self._ok[kind][row])
        return idx, self._lon[kind][row, idx]
