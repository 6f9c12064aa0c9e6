"""Scenario files: TOML in ``scenarios/`` loaded into frozen, validated dataclasses.

A scenario has three tables::

    name = "urban"
    description = "..."

    [map]
    blocks = ["straight", "intersection", "curve", "u_turn"]
    lanes_per_direction = [1, 2]
    ...

    [traffic]
    density = 2.0
    ...

Unknown keys, out-of-range values and unknown block names raise ``ValueError`` naming the field
and the allowed values. ``load_scenario(name_or_path)`` finds a scenario by name in the
``scenarios/`` directory (next to the package, or ``$SCENEGYM_SCENARIOS``) or reads a TOML file.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

try:  # Python >= 3.11
    import tomllib
except ImportError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from scenegym.maps.blocks import BLOCK_NAMES, TERMINAL_BLOCKS
from scenegym.scene import VEHICLE_CLASSES

__all__ = [
    "MapConfig",
    "TrafficConfig",
    "Scenario",
    "load_scenario",
    "scenario_names",
    "scenario_dirs",
    "scenario_from_dict",
]

MOVEMENT_KEYS: tuple[str, ...] = ("straight", "left", "right", "uturn")

#: Map network kinds (``MapConfig.network``).
NETWORKS: tuple[str, ...] = ("chain", "grid")


def _range(name: str, value: Any, lo: float, hi: float, integer: bool = False) -> tuple:
    """Validate a ``[min, max]`` pair inside ``[lo, hi]``."""
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"{name} must be a pair [min, max] within [{lo}, {hi}], got {value!r}")
    out = []
    for v in value:
        _number(name, v, lo, hi, integer)
        out.append(int(v) if integer else float(v))
    if out[0] > out[1]:
        raise ValueError(f"{name} must be [min, max] with min <= max, got {value!r}")
    return tuple(out)


def _number(name: str, value: Any, lo: float, hi: float, integer: bool = False) -> None:
    ok_type = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, ok_type):
        kind = "an integer" if integer else "a number"
        raise ValueError(f"{name} must be {kind} in [{lo}, {hi}], got {value!r}")
    if not (math.isfinite(float(value)) and lo <= value <= hi):
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {value!r}")


def _bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be true or false, got {value!r}")


@dataclasses.dataclass(frozen=True)
class MapConfig:
    """How maps of a scenario are built.

    Attributes:
        blocks: block names in order (see ``scenegym.maps.blocks.BLOCK_NAMES``); a terminal
            block (``u_turn``) may only come last. A grid network does not read them.
        lanes_per_direction: ``[min, max]`` lanes per direction, sampled per map, in [1, 4].
        lane_width: ``[min, max]`` lane width [m], sampled per map, in [3.0, 3.8].
        left_turn_lanes: 4-way intersections get left-turn pockets (the median is then one
            lane wide).
        median: painted median width when there are no pockets [m], in [0, 6].
        sidewalk: sidewalk width [m], in [0, 5] (0: none).
        speed_limit: speed limit [m/s], in (0, 40].
        straight_length: ``[min, max]`` length of straight blocks [m], in [20, 400].
        curve_radius: ``[min, max]`` radius of curves [m], in [15, 600].
        curve_angle_deg: ``[min, max]`` angle of curves [deg], in [10, 120].
        parking_prob: probability that a side of a straight block has a parking strip, [0, 1].
        driveway_spacing: ``[min, max]`` spacing of the driveways along an urban sidewalk [m]
            (drawn per side of a straight), in [10, 500].
        lot_prob: probability that a side of an urban straight with a sidewalk has an
            off-street parking lot behind it (an entrance across the sidewalk, an aisle and a
            row of bays; not drivable: the ``parking`` layer), in [0, 1]; drawn only where one
            fits, from its own random stream (0 leaves the maps as they were).
        urban: urban roadside (buildings, street lights) rather than highway roadside.
        structure_density: multiplier on the number of roadside structures, in [0, 4].
        block_count: ``[min, max]`` body blocks per map, in [0, 12]. ``[0, 0]`` (the default)
            builds ``blocks`` as written; otherwise the count is drawn per seed, every body
            block of ``blocks`` is placed once and the rest are drawn from ``block_weights``,
            in an order drawn per seed (as MetaDrive's procedural generator does); a terminal
            block of ``blocks`` still comes last.
        block_weights: relative frequency of the drawn body blocks (non-terminal block names).
        junction_angle_deg: ``[min, max]`` angle between neighbouring junction arms [deg], in
            [45, 135] (the roads of a grid network too).
        network: ``"chain"`` (blocks one after another) or ``"grid"`` (a city grid network).
        grid_size: ``[min, max]`` junctions along each side of a grid network, in [2, 6].
        block_size: ``[min, max]`` spacing of the grid's junctions [m], in [60, 250].
        one_way_prob: probability that a street line of the grid is one-way, in [0, 1].
        curve_prob: probability that a street of the grid is curved, in [0, 1].
        drop_prob: probability that an inner street of the grid is left out (merging two city
            blocks and making T-junctions), in [0, 1].
    """

    blocks: tuple[str, ...] = ("straight", "intersection", "straight")
    lanes_per_direction: tuple[int, int] = (1, 2)
    lane_width: tuple[float, float] = (3.0, 3.8)
    left_turn_lanes: bool = True
    median: float = 0.3
    sidewalk: float = 2.5
    speed_limit: float = 13.9
    straight_length: tuple[float, float] = (60.0, 120.0)
    curve_radius: tuple[float, float] = (30.0, 80.0)
    curve_angle_deg: tuple[float, float] = (30.0, 90.0)
    parking_prob: float = 0.5
    driveway_spacing: tuple[float, float] = (28.0, 45.0)
    lot_prob: float = 0.0
    urban: bool = True
    structure_density: float = 1.0
    block_count: tuple[int, int] = (0, 0)
    block_weights: dict[str, float] = dataclasses.field(default_factory=dict)
    junction_angle_deg: tuple[float, float] = (60.0, 120.0)
    network: str = "chain"
    grid_size: tuple[int, int] = (3, 4)
    block_size: tuple[float, float] = (70.0, 110.0)
    one_way_prob: float = 0.0
    curve_prob: float = 0.0
    drop_prob: float = 0.0

    def __post_init__(self) -> None:
        blocks = self.blocks
        if isinstance(blocks, str) or not isinstance(blocks, (list, tuple)) or not blocks:
            raise ValueError(
                f"map.blocks must be a non-empty list of block names from {list(BLOCK_NAMES)}, "
                f"got {blocks!r}"
            )
        for i, name in enumerate(blocks):
            if name not in BLOCK_NAMES:
                raise ValueError(
                    f"map.blocks[{i}]: unknown block name {name!r}; allowed: {list(BLOCK_NAMES)}"
                )
            if name in TERMINAL_BLOCKS and i != len(blocks) - 1:
                raise ValueError(
                    f"map.blocks[{i}]: block {name!r} ends the road and must come last; "
                    f"terminal blocks: {sorted(TERMINAL_BLOCKS)}"
                )
        object.__setattr__(self, "blocks", tuple(blocks))
        set_ = object.__setattr__
        set_(
            self,
            "lanes_per_direction",
            _range("map.lanes_per_direction", self.lanes_per_direction, 1, 4, True),
        )
        set_(self, "lane_width", _range("map.lane_width", self.lane_width, 3.0, 3.8))
        _bool("map.left_turn_lanes", self.left_turn_lanes)
        _number("map.median", self.median, 0.0, 6.0)
        _number("map.sidewalk", self.sidewalk, 0.0, 5.0)
        _number("map.speed_limit", self.speed_limit, 1e-3, 40.0)
        set_(
            self,
            "straight_length",
            _range("map.straight_length", self.straight_length, 20.0, 400.0),
        )
        set_(self, "curve_radius", _range("map.curve_radius", self.curve_radius, 15.0, 600.0))
        set_(
            self,
            "curve_angle_deg",
            _range("map.curve_angle_deg", self.curve_angle_deg, 10.0, 120.0),
        )
        _number("map.parking_prob", self.parking_prob, 0.0, 1.0)
        set_(
            self,
            "driveway_spacing",
            _range("map.driveway_spacing", self.driveway_spacing, 10.0, 500.0),
        )
        _number("map.lot_prob", self.lot_prob, 0.0, 1.0)
        _bool("map.urban", self.urban)
        _number("map.structure_density", self.structure_density, 0.0, 4.0)
        set_(self, "block_count", _range("map.block_count", self.block_count, 0, 12, True))
        weights = self.block_weights
        if not isinstance(weights, dict):
            raise ValueError(f"map.block_weights must be a table of block names, got {weights!r}")
        body = [n for n in BLOCK_NAMES if n not in TERMINAL_BLOCKS]
        for k, v in weights.items():
            if k not in body:
                raise ValueError(
                    f"map.block_weights: unknown or terminal block {k!r}; allowed keys: {body}"
                )
            _number(f"map.block_weights.{k}", v, 0.0, 1e6)
        if self.block_count[1] > 0 and sum(weights.values()) <= 0:
            n_body = sum(1 for n in self.blocks if n not in TERMINAL_BLOCKS)
            if self.block_count[1] > n_body:
                raise ValueError(
                    "map.block_weights must give some block a positive weight when "
                    "map.block_count allows more blocks than map.blocks has"
                )
        set_(self, "block_weights", dict(weights))
        set_(
            self,
            "junction_angle_deg",
            _range("map.junction_angle_deg", self.junction_angle_deg, 45.0, 135.0),
        )
        if self.network not in NETWORKS:
            raise ValueError(f"map.network must be one of {list(NETWORKS)}, got {self.network!r}")
        set_(self, "grid_size", _range("map.grid_size", self.grid_size, 2, 6, True))
        set_(self, "block_size", _range("map.block_size", self.block_size, 60.0, 250.0))
        _number("map.one_way_prob", self.one_way_prob, 0.0, 1.0)
        _number("map.curve_prob", self.curve_prob, 0.0, 1.0)
        _number("map.drop_prob", self.drop_prob, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class TrafficConfig:
    """Traffic of a scenario.

    Attributes:
        density: vehicles per 100 m of lane at the start, in [0, 10].
        spawn_rate: vehicles per minute per entry lane, in [0, 60].
        class_mix: relative frequency of each vehicle class (keys from ``VEHICLE_CLASSES``;
            pedestrians and cyclists have their own densities).
        turns: relative frequency of the movements at junctions (``straight``, ``left``,
            ``right``, ``uturn``: back into the arm it came from, where the junction is wide
            enough; absent: 0).
        speed_factor: ``[min, max]`` desired speed as a fraction of the speed limit, in [0.3, 1.5].
        ego_speed_factor: the SDV's desired speed as a fraction of the speed limit, in [0.3, 1.5].
        parked_fraction: fraction of parking slots that hold a parked vehicle, in [0, 1].
        pullouts: number of parked vehicles that pull out into traffic per scene, in [0, 10].
        parkins: number of moving vehicles that park in a free roadside slot per scene (at
            most; when one passes by), in [0, 10].
        lot_pullouts: number of vehicles that drive out of an off-street lot (``map.lot_prob``)
            into traffic per scene (at most: backed-in ones, one at a time per lot), in [0, 10].
        backouts: number of cars parked nose first in a driveway that back out into the curb
            lane and drive off per scene (at most), in [0, 10].
        lot_parkins: number of moving vehicles that drive into a free bay of an off-street lot
            per scene (at most; when one passes by), in [0, 10].
        lane_changes: vehicles change lanes (MOBIL).
        pedestrians: pedestrians per 100 m of sidewalk at the start, in [0, 20].
        pedestrian_standing: fraction of the pedestrians that stand (in groups, at bus stops),
            in [0, 1].
        midblock_crossing: probability that a pedestrian's walk ends in a crossing of the road
            away from a crosswalk, in [0, 1].
        cyclists: cyclists per 100 m of curb lane at the start, in [0, 5].
        cyclist_spawn_rate: cyclists per minute per entry lane, in [0, 30].
        signals: probability that a 4-way junction has traffic lights, in [0, 1].
        signal_cycle: ``[min, max]`` traffic-light cycle length [s], drawn per junction, in
            [20, 180].
        warmup_s: seconds of traffic simulated before the first frame, in [0, 30]: the placed
            traffic settles (the crossing conflicts and queues of the placement resolve) before
            the log starts; the ego enters at the first frame. 0 (the default of a file that
            does not set it): the log starts at placement; the built-in scenarios set 3.
    """

    density: float = 2.0
    spawn_rate: float = 8.0
    class_mix: dict[str, float] = dataclasses.field(
        default_factory=lambda: {"car": 0.7, "suv": 0.2, "truck": 0.06, "bus": 0.04}
    )
    turns: dict[str, float] = dataclasses.field(
        default_factory=lambda: {"straight": 0.5, "left": 0.25, "right": 0.25}
    )
    speed_factor: tuple[float, float] = (0.8, 1.05)
    ego_speed_factor: float = 0.9
    parked_fraction: float = 0.5
    pullouts: int = 1
    parkins: int = 1
    lot_pullouts: int = 0
    lot_parkins: int = 0
    backouts: int = 0
    lane_changes: bool = True
    pedestrians: float = 0.0
    pedestrian_standing: float = 0.25
    midblock_crossing: float = 0.15
    cyclists: float = 0.0
    cyclist_spawn_rate: float = 0.0
    signals: float = 0.0
    signal_cycle: tuple[float, float] = (40.0, 70.0)
    warmup_s: float = 0.0

    def __post_init__(self) -> None:
        _number("traffic.density", self.density, 0.0, 10.0)
        _number("traffic.spawn_rate", self.spawn_rate, 0.0, 60.0)
        for field, allowed in (("class_mix", VEHICLE_CLASSES), ("turns", MOVEMENT_KEYS)):
            value = getattr(self, field)
            if not isinstance(value, dict):
                raise ValueError(f"traffic.{field} must be a table with keys from {list(allowed)}")
            for k, v in value.items():
                if k not in allowed:
                    raise ValueError(
                        f"traffic.{field}: unknown key {k!r}; allowed keys: {list(allowed)}"
                    )
                _number(f"traffic.{field}.{k}", v, 0.0, 1e6)
            if sum(value.values()) <= 0:
                raise ValueError(f"traffic.{field} must have a positive total weight, got {value}")
            object.__setattr__(self, field, {k: float(value.get(k, 0.0)) for k in allowed})
        object.__setattr__(
            self, "speed_factor", _range("traffic.speed_factor", self.speed_factor, 0.3, 1.5)
        )
        _number("traffic.ego_speed_factor", self.ego_speed_factor, 0.3, 1.5)
        _number("traffic.parked_fraction", self.parked_fraction, 0.0, 1.0)
        _number("traffic.pullouts", self.pullouts, 0, 10, integer=True)
        _number("traffic.parkins", self.parkins, 0, 10, integer=True)
        _number("traffic.lot_pullouts", self.lot_pullouts, 0, 10, integer=True)
        _number("traffic.lot_parkins", self.lot_parkins, 0, 10, integer=True)
        _number("traffic.backouts", self.backouts, 0, 10, integer=True)
        _bool("traffic.lane_changes", self.lane_changes)
        _number("traffic.pedestrians", self.pedestrians, 0.0, 20.0)
        _number("traffic.pedestrian_standing", self.pedestrian_standing, 0.0, 1.0)
        _number("traffic.midblock_crossing", self.midblock_crossing, 0.0, 1.0)
        _number("traffic.cyclists", self.cyclists, 0.0, 5.0)
        _number("traffic.cyclist_spawn_rate", self.cyclist_spawn_rate, 0.0, 30.0)
        _number("traffic.signals", self.signals, 0.0, 1.0)
        _number("traffic.warmup_s", self.warmup_s, 0.0, 30.0)
        object.__setattr__(
            self, "signal_cycle", _range("traffic.signal_cycle", self.signal_cycle, 20.0, 180.0)
        )

    def __hash__(self) -> int:  # dict fields: hash their items
        return hash((self.density, self.spawn_rate, tuple(self.class_mix.items())))


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A scenario: a family of maps and traffic.

    Attributes:
        name: scenario name (the file stem for files in ``scenarios/``).
        description: one line for humans.
        map: map configuration.
        traffic: traffic configuration.
    """

    name: str
    description: str = ""
    map: MapConfig = dataclasses.field(default_factory=MapConfig)
    traffic: TrafficConfig = dataclasses.field(default_factory=TrafficConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str):
            raise ValueError(f"description must be a string, got {self.description!r}")
        if not isinstance(self.map, MapConfig):
            raise ValueError(f"map must be a MapConfig, got {type(self.map).__name__}")
        if not isinstance(self.traffic, TrafficConfig):
            raise ValueError(f"traffic must be a TrafficConfig, got {type(self.traffic).__name__}")


def _fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def _check_keys(table: dict, cls, where: str) -> None:
    allowed = _fields(cls)
    for key in table:
        if key not in allowed:
            raise ValueError(f"unknown key {key!r} in {where}; allowed keys: {allowed}")


def scenario_from_dict(data: dict, name: str | None = None) -> Scenario:
    """Build a ``Scenario`` from a parsed TOML document (validating every key)."""
    if not isinstance(data, dict):
        raise ValueError(f"a scenario must be a table, got {type(data).__name__}")
    _check_keys(data, Scenario, "the scenario's top level")
    data = dict(data)
    for key, cls in (("map", MapConfig), ("traffic", TrafficConfig)):
        table = data.get(key, {})
        if not isinstance(table, dict):
            raise ValueError(f"[{key}] must be a table with keys {_fields(cls)}, got {table!r}")
        _check_keys(table, cls, f"[{key}]")
        data[key] = cls(**table)
    if name is not None and "name" not in data:
        data["name"] = name
    if "name" not in data:
        raise ValueError("name is missing from the scenario")
    return Scenario(**data)


def scenario_dirs() -> list[Path]:
    """Directories searched for scenario files, in order."""
    dirs: list[Path] = []
    env = os.environ.get("SCENEGYM_SCENARIOS")
    if env:
        dirs.extend(Path(p) for p in env.split(os.pathsep) if p)
    here = Path(__file__).resolve().parent
    dirs.append(here / "scenarios")  # packaged next to the modules (installed wheels)
    dirs.append(here.parent / "scenarios")  # the repository's scenarios/ (source checkouts)
    return [d for d in dirs if d.is_dir()]


def scenario_names() -> list[str]:
    """Names of the known scenarios (the stems of ``*.toml`` in the scenario directories)."""
    names: list[str] = []
    for d in scenario_dirs():
        for f in sorted(d.glob("*.toml")):
            if f.stem not in names:
                names.append(f.stem)
    return names


def load_scenario(name_or_path: str | os.PathLike | Scenario) -> Scenario:
    """Load a scenario by name, from a TOML file, or pass a ``Scenario`` through.

    Raises:
        ValueError: unknown name (listing the known ones), an unreadable or non-UTF-8 file, invalid
            TOML, or invalid content; the message names the file.
    """
    if isinstance(name_or_path, Scenario):
        return name_or_path
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise ValueError(
            f"scenario must be a name from {scenario_names()}, a path to a .toml file or a "
            f"Scenario, got {type(name_or_path).__name__}"
        )
    text = os.fspath(name_or_path)
    path = Path(text)
    if text.endswith(".toml") or path.is_file():
        if not path.is_file():
            raise ValueError(f"scenario file {text!r} does not exist")
    else:
        for d in scenario_dirs():
            if (d / f"{text}.toml").is_file():
                path = d / f"{text}.toml"
                break
        else:
            raise ValueError(f"unknown scenario {text!r}; known scenarios: {scenario_names()}")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ValueError(
            f"scenario file {str(path)!r} cannot be read: {exc.strerror or exc}"
        ) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"scenario file {str(path)!r} is not UTF-8 text (byte {exc.start}: {exc.reason}); "
            "save it as UTF-8"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"scenario file {str(path)!r} is not valid TOML: {exc}") from None
    try:
        return scenario_from_dict(data, name=path.stem)
    except ValueError as exc:
        raise ValueError(f"{path.name}: {exc}") from None
