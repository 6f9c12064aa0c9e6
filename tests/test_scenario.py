"""Scenario files: loading, the registry and validation errors."""

from __future__ import annotations

import dataclasses

import pytest

from scenegym.maps.blocks import BLOCK_NAMES
from scenegym.scenario import (
    MapConfig,
    Scenario,
    TrafficConfig,
    load_scenario,
    scenario_dirs,
    scenario_from_dict,
    scenario_names,
)

REQUIRED = ("urban", "highway", "roundabout", "intersection", "parking_merge")


def test_registry_lists_the_shipped_scenarios():
    names = scenario_names()
    for name in REQUIRED:
        assert name in names
    assert scenario_dirs(), "the scenarios/ directory must be found"


@pytest.mark.parametrize("name", REQUIRED)
def test_every_scenario_loads(name):
    sc = load_scenario(name)
    assert isinstance(sc, Scenario)
    assert sc.name == name
    assert all(b in BLOCK_NAMES for b in sc.map.blocks)
    lo, hi = sc.map.lanes_per_direction
    assert 1 <= lo <= hi <= 4
    assert 3.0 <= sc.map.lane_width[0] <= sc.map.lane_width[1] <= 3.8


def test_load_from_path_and_passthrough(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('[map]\nblocks = ["straight", "curve"]\n[traffic]\ndensity = 1.0\n')
    sc = load_scenario(path)
    assert sc.name == "mine"
    assert sc.map.blocks == ("straight", "curve")
    assert load_scenario(sc) is sc
    assert load_scenario(str(path)).map == sc.map


def test_configs_are_frozen():
    sc = load_scenario("urban")
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.name = "x"  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.map.blocks = ()  # type: ignore[misc]


@pytest.mark.parametrize(
    "doc, words",
    [
        ({"name": "x", "colour": "red"}, ["colour", "allowed keys", "map", "traffic"]),
        ({"name": "x", "map": {"lanes": 2}}, ["lanes", "[map]", "lanes_per_direction"]),
        ({"name": "x", "traffic": {"cars": 2}}, ["cars", "[traffic]", "density"]),
        ({"name": "x", "traffic": {"class_mix": {"tank": 1.0}}}, ["tank", "car", "bus"]),
        ({"name": "x", "traffic": {"turns": {"backwards": 1.0}}}, ["backwards", "left"]),
    ],
)
def test_unknown_keys_name_the_field_and_the_allowed_ones(doc, words):
    with pytest.raises(ValueError) as err:
        scenario_from_dict(doc)
    for w in words:
        assert w in str(err.value)


@pytest.mark.parametrize(
    "table, value, words",
    [
        ("map", {"lanes_per_direction": [0, 2]}, ["map.lanes_per_direction", "[1, 4]"]),
        ("map", {"lanes_per_direction": [2, 5]}, ["map.lanes_per_direction", "[1, 4]"]),
        ("map", {"lanes_per_direction": [3, 2]}, ["map.lanes_per_direction", "min <= max"]),
        ("map", {"lane_width": [2.5, 3.2]}, ["map.lane_width", "[3.0, 3.8]"]),
        ("map", {"lane_width": 3.2}, ["map.lane_width", "pair"]),
        ("map", {"speed_limit": -3.0}, ["map.speed_limit"]),
        ("map", {"parking_prob": 1.5}, ["map.parking_prob", "[0.0, 1.0]"]),
        ("map", {"left_turn_lanes": "yes"}, ["map.left_turn_lanes", "true or false"]),
        ("traffic", {"density": 50.0}, ["traffic.density", "[0.0, 10.0]"]),
        ("traffic", {"pullouts": 2.5}, ["traffic.pullouts", "integer"]),
        ("traffic", {"class_mix": {"car": -1.0}}, ["traffic.class_mix.car"]),
        ("traffic", {"class_mix": {"car": 0.0}}, ["traffic.class_mix", "positive"]),
        ("traffic", {"speed_factor": [0.1, 1.0]}, ["traffic.speed_factor"]),
    ],
)
def test_out_of_range_values_name_the_field_and_the_range(table, value, words):
    with pytest.raises(ValueError) as err:
        scenario_from_dict({"name": "x", table: value})
    for w in words:
        assert w in str(err.value), str(err.value)


def test_unknown_block_name_lists_the_blocks():
    with pytest.raises(ValueError) as err:
        MapConfig(blocks=("straight", "spiral"))
    msg = str(err.value)
    assert "spiral" in msg and "map.blocks[1]" in msg
    for name in BLOCK_NAMES:
        assert name in msg


def test_terminal_block_must_come_last():
    with pytest.raises(ValueError, match="u_turn.*last"):
        MapConfig(blocks=("u_turn", "straight"))
    with pytest.raises(ValueError, match="map.blocks"):
        MapConfig(blocks=())


def test_bad_files_and_names(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario 'nope'.*urban"):
        load_scenario("nope")
    with pytest.raises(ValueError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[map\nblocks = 3")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_scenario(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('[map]\nblocks = ["straight", "loop"]\n')
    with pytest.raises(ValueError, match="wrong.toml.*loop"):
        load_scenario(wrong)
    with pytest.raises(ValueError, match="scenario must be"):
        load_scenario(42)  # type: ignore[arg-type]


def test_non_utf8_file_is_named(tmp_path):
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ValueError) as err:
        load_scenario(latin1)
    msg = str(err.value)
    assert str(latin1) in msg and "not UTF-8" in msg and "byte 11" in msg
    utf8 = tmp_path / "utf8.toml"
    utf8.write_text('name = "caf\xe9"\n', encoding="utf-8")
    assert load_scenario(utf8).name == "caf\xe9"


def test_defaults_are_valid():
    sc = Scenario(name="default")
    assert isinstance(sc.map, MapConfig) and isinstance(sc.traffic, TrafficConfig)
    assert hash(sc.traffic) == hash(TrafficConfig())
