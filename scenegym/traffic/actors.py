"""Actors of a scene: the actor classes with their size ranges, the sampling of per-instance
sizes and classes, and :class:`Actor`, one actor's static attributes and its per-frame log."""

from __future__ import annotations

import dataclasses

import numpy as np

from scenegym.maps.builder import ParkingSpot
from scenegym.scene import ACTOR_CLASSES

__all__ = ["Actor", "ActorClassSpec", "ACTOR_SPECS", "sample_size", "sample_class"]


@dataclasses.dataclass(frozen=True)
class ActorClassSpec:
    """Size ranges of one actor class (uniform sampling within each range).

    Attributes:
        name: a name from ``ACTOR_CLASSES``.
        length: ``(min, max)`` [m].
        width: ``(min, max)`` [m].
        height: ``(min, max)`` [m].
        speed_factor: desired speed relative to the drawn factor (trucks and buses are slower).
    """

    name: str
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]
    speed_factor: float = 1.0


#: Realistic dimensions: compact to full-size cars; SUVs and vans; rigid trucks; city buses.
ACTOR_SPECS: dict[str, ActorClassSpec] = {
    "car": ActorClassSpec("car", (3.8, 4.9), (1.70, 1.88), (1.40, 1.55)),
    "suv": ActorClassSpec("suv", (4.5, 5.3), (1.85, 2.05), (1.65, 2.05)),
    "truck": ActorClassSpec("truck", (6.5, 9.5), (2.30, 2.50), (2.80, 3.80), 0.85),
    "bus": ActorClassSpec("bus", (10.5, 12.2), (2.50, 2.55), (3.00, 3.30), 0.8),
}
assert tuple(ACTOR_SPECS) == ACTOR_CLASSES


def sample_size(name: str, rng: np.random.Generator) -> tuple[float, float, float]:
    """``(length, width, height)`` [m] of one instance of class ``name``."""
    spec = ACTOR_SPECS[name]
    return (
        float(rng.uniform(*spec.length)),
        float(rng.uniform(*spec.width)),
        float(rng.uniform(*spec.height)),
    )


def sample_class(mix: dict[str, float], rng: np.random.Generator) -> str:
    """Draw a class name from relative weights ``mix`` (keys in ``ACTOR_CLASSES``)."""
    names = [n for n in ACTOR_CLASSES if mix.get(n, 0.0) > 0]
    p = np.array([mix[n] for n in names], dtype=np.float64)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


@dataclasses.dataclass
class Actor:
    """One actor's static attributes and its log.

    Attributes:
        actor_id: id, unique in a scene (column order of the log).
        cls: a name from ``ACTOR_CLASSES``.
        length, width, height: size [m].
        parked: standing in a parking slot at the start.
        kind: ``"ego"``, ``"vehicle"``, ``"parked"`` or ``"pullout"``.
        boxes: frame -> box ``(x, y, l, w, theta)`` ``[5]`` [m, rad].
        speeds: frame -> speed [m/s].
        maneuver: frames in which the actor is leaving its parking slot.
        parked_box: the parked box ``[5]`` (parked actors only).
        spot: the parking slot (parked actors only).
    """

    actor_id: int
    cls: str
    length: float
    width: float
    height: float
    parked: bool
    kind: str
    boxes: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)
    speeds: dict[int, float] = dataclasses.field(default_factory=dict)
    maneuver: set[int] = dataclasses.field(default_factory=set)
    parked_box: np.ndarray | None = None
    spot: ParkingSpot | None = None
