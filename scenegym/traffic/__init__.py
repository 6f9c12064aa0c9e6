"""Traffic: highway-env IDM/MOBIL vehicles, parked cars and pull-outs on a generated map."""

from scenegym.traffic.actors import ACTOR_SPECS, ActorClassSpec, sample_class, sample_size
from scenegym.traffic.conflicts import boxes_overlap, boxes_overlap_reference, overlapping_pairs
from scenegym.traffic.simulation import (
    CollisionError,
    OffroadError,
    TrafficLog,
    TrafficSimulation,
    offroad_frames,
)
from scenegym.traffic.vehicles import PullOutVehicle, SceneRoad, SceneVehicle

__all__ = [
    "ACTOR_SPECS",
    "ActorClassSpec",
    "sample_class",
    "sample_size",
    "boxes_overlap",
    "boxes_overlap_reference",
    "overlapping_pairs",
    "CollisionError",
    "OffroadError",
    "TrafficLog",
    "TrafficSimulation",
    "offroad_frames",
    "PullOutVehicle",
    "SceneRoad",
    "SceneVehicle",
]
