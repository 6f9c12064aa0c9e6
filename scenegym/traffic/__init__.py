"""Traffic: highway-env IDM/MOBIL vehicles, parked cars and pull-outs on a generated map.

``actors`` (classes, size distributions, the actor record), ``drivers`` (per-vehicle driver
parameters), ``vehicles`` (road and vehicle classes with human-like control), ``routing``
(lane-level routing behind the ``RouteProvider`` protocol), ``conflicts`` (box overlap tests and
the right-of-way resolver), ``pullouts`` (pull-out plans and their schedule), ``parkins``
(vehicles parking in free curbside slots), ``signals`` (traffic lights), ``stops`` (stop
zones: red lights, crosswalks in use), ``pedestrians`` (the walk network and the pedestrians),
``cyclists`` (cyclists at the lane's right edge), ``vru`` (lights, pedestrians and cyclists in
the tick loop) and ``simulation`` (the tick loop and its log).
"""

from scenegym.traffic.actors import ACTOR_SPECS, Actor, ActorClassSpec, sample_class, sample_size
from scenegym.traffic.conflicts import (
    ConflictResolver,
    boxes_overlap,
    boxes_overlap_reference,
    overlapping_pairs,
)
from scenegym.traffic.cyclists import Cyclist
from scenegym.traffic.drivers import DriverProfile, sample_driver
from scenegym.traffic.parkins import ParkInPlan, ParkInScheduler
from scenegym.traffic.pedestrians import Pedestrian, PedestrianCrowd, WalkNetwork
from scenegym.traffic.pullouts import PullOutPlan, PullOutScheduler
from scenegym.traffic.routing import RoutedVehicle, RouteProvider, Router
from scenegym.traffic.signals import SignalController, SignalPlan
from scenegym.traffic.simulation import (
    CollisionError,
    OffroadError,
    TrafficLog,
    TrafficSimulation,
    offroad_frames,
)
from scenegym.traffic.stops import StopZones
from scenegym.traffic.vehicles import (
    LaneChangePlan,
    ParkInVehicle,
    PullOutVehicle,
    SceneRoad,
    SceneVehicle,
)
from scenegym.traffic.vru import RoadUsers

__all__ = [
    "ACTOR_SPECS",
    "Actor",
    "ActorClassSpec",
    "sample_class",
    "sample_size",
    "ConflictResolver",
    "boxes_overlap",
    "boxes_overlap_reference",
    "overlapping_pairs",
    "DriverProfile",
    "sample_driver",
    "ParkInPlan",
    "ParkInScheduler",
    "PullOutPlan",
    "PullOutScheduler",
    "RoutedVehicle",
    "RouteProvider",
    "Router",
    "CollisionError",
    "OffroadError",
    "TrafficLog",
    "TrafficSimulation",
    "offroad_frames",
    "LaneChangePlan",
    "ParkInVehicle",
    "PullOutVehicle",
    "SceneRoad",
    "SceneVehicle",
    "Cyclist",
    "Pedestrian",
    "PedestrianCrowd",
    "WalkNetwork",
    "SignalController",
    "SignalPlan",
    "StopZones",
    "RoadUsers",
]
