"""Actors of a scene: the actor classes with their size ranges, the sampling of per-instance
sizes and classes, and :class:`Actor`, one actor's static attributes and its per-frame log."""

from __future__ import annotations

import dataclasses

import numpy as np

from scenegym.maps.builder import ParkingSpot
from scenegym.scene import ACTOR_CLASSES
from scenegym.traffic.drivers import truncated_normal

__all__ = ["Actor", "ActorClassSpec", "ACTOR_SPECS", "sample_size", "sample_class"]


@dataclasses.dataclass(frozen=True)
class ActorClassSpec:
    """Size distribution of one actor class: a normal ``(mean, std)`` per dimension, truncated
    to its ``(min, max)`` range.

    Attributes:
        name: a name from ``ACTOR_CLASSES``.
        length: ``(min, max)`` [m].
        width: ``(min, max)`` [m].
        height: ``(min, max)`` [m].
        speed_factor: desired speed relative to the drawn factor (trucks and buses are slower).
        mean: ``(length, width, height)`` means [m].
        std: ``(length, width, height)`` standard deviations [m].
    """

    name: str
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]
    speed_factor: float = 1.0
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (0.0, 0.0, 0.0)


#: Realistic dimensions (compact to full-size cars; SUVs and vans; rigid trucks; city buses),
#: with the spread of the vehicle fleet (nuScenes / Argoverse 2 box statistics: car widths
#: about 1.8 +- 0.1 m, lengths 4.5 +- 0.35 m).
ACTOR_SPECS: dict[str, ActorClassSpec] = {
    "car": ActorClassSpec(
        "car", (3.6, 5.2), (1.58, 2.00), (1.35, 1.70), 1.0, (4.45, 1.80, 1.48), (0.35, 0.09, 0.07)
    ),
    "suv": ActorClassSpec(
        "suv", (4.3, 5.4), (1.78, 2.10), (1.60, 2.10), 1.0, (4.80, 1.93, 1.78), (0.28, 0.07, 0.12)
    ),
    "truck": ActorClassSpec(
        "truck",
        (6.5, 10.5),
        (2.30, 2.55),
        (2.80, 3.90),
        0.85,
        (8.2, 2.45, 3.30),
        (1.2, 0.06, 0.30),
    ),
    "bus": ActorClassSpec(
        "bus", (10.5, 12.2), (2.50, 2.55), (3.00, 3.30), 0.8, (11.6, 2.53, 3.15), (0.5, 0.02, 0.1)
    ),
    # nuScenes box statistics: pedestrians 0.73 x 0.67 x 1.77 m; a bicycle with its rider
    # about 1.75 x 0.65 x 1.70 m. speed_factor is unused for them (their own speed models).
    "pedestrian": ActorClassSpec(
        "pedestrian",
        (0.45, 1.0),
        (0.45, 0.9),
        (1.2, 2.0),
        1.0,
        (0.73, 0.67, 1.74),
        (0.1, 0.08, 0.12),
    ),
    "cyclist": ActorClassSpec(
        "cyclist", (1.5, 2.0), (0.5, 0.8), (1.5, 1.95), 1.0, (1.76, 0.64, 1.72), (0.08, 0.05, 0.08)
    ),
}
assert tuple(ACTOR_SPECS) == ACTOR_CLASSES


def sample_size(name: str, rng: np.random.Generator) -> tuple[float, float, float]:
    """``(length, width, height)`` [m] of one instance of class ``name``."""
    spec = ACTOR_SPECS[name]
    return (
        truncated_normal(rng, spec.mean[0], spec.std[0], *spec.length),
        truncated_normal(rng, spec.mean[1], spec.std[1], *spec.width),
        truncated_normal(rng, spec.mean[2], spec.std[2], *spec.height),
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
        kind: ``"ego"``, ``"vehicle"``, ``"parked"``, ``"pullout"`` or ``"parkin"`` (a
            vehicle that parks during the scene).
        boxes: frame -> box ``(x, y, l, w, theta)`` ``[5]`` [m, rad].
        speeds: frame -> speed [m/s].
        maneuver: frames in which the actor is leaving or entering its parking slot.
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
