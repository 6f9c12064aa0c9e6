"""Procedural road maps: blocks composed into a highway-env RoadNetwork plus shapely layers."""

from scenegym.maps.blocks import BLOCK_NAMES, BLOCKS, TERMINAL_BLOCKS, BlockParams
from scenegym.maps.builder import CrossSection, MapBuilder, ParkingSpot, Socket
from scenegym.maps.generate import RoadMap, build_map
from scenegym.maps.lanes import LaneInfo, sample_lane, sample_lane_reference

__all__ = [
    "BLOCK_NAMES",
    "BLOCKS",
    "TERMINAL_BLOCKS",
    "BlockParams",
    "CrossSection",
    "MapBuilder",
    "ParkingSpot",
    "Socket",
    "RoadMap",
    "build_map",
    "LaneInfo",
    "sample_lane",
    "sample_lane_reference",
]
