"""Traffic lights: fixed-time two-phase plans at signalised 4-way junctions.

Each signalised junction has two groups of opposite arms (the arms in counter-clockwise order
0, 2 and 1, 3). A cycle is: group 0 green, yellow ``YELLOW`` s, all red ``ALL_RED`` s, group 1
green, yellow, all red. The cycle length, the split and the offset are drawn per junction
(per seed). Pedestrians crossing an arm walk while the *other* group is green (parallel to the
traffic that has green), and start only while enough of that green is left to cross.

:class:`SignalController` drives the lights of one simulation: its ``priority`` hook (passed
as ``ConflictResolver(priority=...)``) raises the right-of-way rank of the junction lanes of the
arms with green (or yellow) and lowers those of red arms, so that the conflict resolver lets
green traffic go first, without writing into the (shared) map; it tells which arms must stop and
logs the light state per frame.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenegym.maps.crosswalks import JunctionSite
from scenegym.maps.generate import RoadMap
from scenegym.maps.lanes import LaneIndex

__all__ = [
    "GREEN",
    "YELLOW",
    "RED",
    "YELLOW_TIME",
    "ALL_RED_TIME",
    "SignalPlan",
    "SignalController",
]

GREEN, YELLOW, RED = 0, 1, 2
YELLOW_TIME = 3.0  # [s]
ALL_RED_TIME = 2.0  # [s]
PRIORITY_BOOST = 4  # right-of-way ranks added to green arms' junction lanes (taken from red ones)


@dataclasses.dataclass(frozen=True)
class SignalPlan:
    """The fixed-time plan of one junction.

    Attributes:
        junction: index into ``RoadMap.junctions``.
        groups: int ``[K]``: the phase group (0 or 1) of each arm.
        green: ``(g0, g1)`` green times of the two groups [s].
        offset: time of the cycle at t = 0 [s].
    """

    junction: int
    groups: np.ndarray
    green: tuple[float, float]
    offset: float

    @property
    def cycle(self) -> float:
        return self.green[0] + self.green[1] + 2 * (YELLOW_TIME + ALL_RED_TIME)

    def _phase(self, t: float) -> tuple[int, int, float]:
        """``(group with right of way, its state, time left in that state [s])`` at ``t``."""
        u = (t + self.offset) % self.cycle
        for g in (0, 1):
            for state, length in (
                (GREEN, self.green[g]),
                (YELLOW, YELLOW_TIME),
                (RED, ALL_RED_TIME),
            ):
                if u < length:
                    return g, state, length - u
                u -= length
        return 1, RED, 0.0  # pragma: no cover - rounding at the cycle's end

    def states(self, t: float) -> np.ndarray:
        """int8 ``[K]``: the light (``GREEN``, ``YELLOW``, ``RED``) of each arm at time ``t`` [s]."""
        g, state, _ = self._phase(t)
        return np.where(self.groups == g, state, RED).astype(np.int8)

    def walk_time(self, t: float, arm: int) -> float:
        """Seconds of walk signal left for the crosswalk across ``arm`` at ``t`` (0: don't walk).

        The crosswalk across an arm is parallel to the other group's traffic: it has walk while
        that group is green."""
        g, state, left = self._phase(t)
        if state != GREEN or self.groups[arm] == g:
            return 0.0
        return float(left)


def _groups(site: JunctionSite) -> np.ndarray:
    order = np.argsort(np.mod(site.headings, 2 * math.pi), kind="stable")
    groups = np.zeros(site.n_arms, dtype=np.int64)
    groups[order[1::2]] = 1
    return groups


class SignalController:
    """The traffic lights of one simulation; deterministic in the draws of ``rng``.

    Args:
        road_map: the map (its ``junctions``; it is only read).
        probability: chance that a 4-way junction is signalised.
        cycle: ``(min, max)`` cycle length [s].
        rng: the generator the plans are drawn from.
    """

    def __init__(
        self,
        road_map: RoadMap,
        probability: float,
        cycle: tuple[float, float],
        rng: np.random.Generator,
    ) -> None:
        self.map = road_map
        self.plans: dict[int, SignalPlan] = {}
        for site in road_map.junctions:
            if site.n_arms != 4 or probability <= 0 or rng.random() >= probability:
                continue
            total = float(rng.uniform(*cycle))
            greens = total - 2 * (YELLOW_TIME + ALL_RED_TIME)
            split = float(rng.uniform(0.4, 0.6))
            plan = SignalPlan(
                site.index,
                _groups(site),
                (max(greens * split, 6.0), max(greens * (1 - split), 6.0)),
                float(rng.uniform(0.0, total)),
            )
            self.plans[site.index] = plan
        self.time = 0.0
        self._states: dict[int, np.ndarray] = {}
        self._boost: dict[LaneIndex, int] = {}  # junction lane -> rank added by its light

    @property
    def arms(self) -> list[tuple[int, int]]:
        """``(junction, arm)`` of every signalised arm, in the column order of the log."""
        return [(j, k) for j, plan in self.plans.items() for k in range(len(plan.groups))]

    def update(self, t: float) -> None:
        """Set the lights to time ``t`` [s]: their states and the junction lanes' boosts."""
        self.time = float(t)
        for j, plan in self.plans.items():
            states = plan.states(t)
            self._states[j] = states
            site = self.map.junctions[j]
            for k, lanes in enumerate(site.connectors):
                boost = PRIORITY_BOOST if states[k] != RED else -PRIORITY_BOOST
                for idx in lanes:
                    self._boost[idx] = boost

    def priority(self, idx: LaneIndex, base: int) -> int:
        """Right-of-way rank of lane ``idx`` now, given its map rank ``base``: raised by
        ``PRIORITY_BOOST`` on the junction lanes of arms with green or yellow, lowered on
        those of red arms, unchanged elsewhere (the ``ConflictResolver`` hook)."""
        return base + self._boost.get(idx, 0)

    def restore(self) -> None:
        """End of a run (the lights no longer write into the map: nothing to give back)."""

    def state(self, junction: int, arm: int) -> int:
        """The light of ``arm`` of ``junction`` now (``GREEN`` at unsignalised junctions)."""
        states = self._states.get(junction)
        return GREEN if states is None else int(states[arm])

    def stopping_arms(self) -> list[tuple[int, int]]:
        """``(junction, arm)`` of every arm whose traffic must stop now (yellow or red)."""
        return [
            (j, k)
            for j, states in self._states.items()
            for k in np.flatnonzero(states != GREEN).tolist()
        ]

    def walk_time(self, junction: int, arm: int) -> float | None:
        """Seconds of walk signal left for the crosswalk across ``arm`` of ``junction`` (None:
        the junction has no lights, pedestrians cross when the traffic lets them)."""
        plan = self.plans.get(junction)
        return None if plan is None else plan.walk_time(self.time, arm)

    def states_log(self, n_frames: int, dt: float) -> np.ndarray:
        """int8 ``[F, S]``: the light of each signalised arm (``arms`` order) at t = f * dt."""
        out = np.zeros((int(n_frames), len(self.arms)), dtype=np.int8)
        for f in range(int(n_frames)):
            row = [plan.states(f * dt) for plan in self.plans.values()]
            if row:
                out[f] = np.concatenate(row)
        return out
