"""Procedural maps: lane sampling, block geometry, connectivity and shapely layers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from highway_env.road.lane import CircularLane, SineLane, StraightLane

from scenegym.dataset import GenerateConfig, generate_dataset, open_dataset, scene_seed
from scenegym.geometry import box_corners
from scenegym.maps import BLOCK_NAMES, build_map, sample_lane, sample_lane_reference
from scenegym.maps.builder import l_connector, shift_connector, turn_connector
from scenegym.maps.generate import block_sequence
from scenegym.maps.lanes import accelerate_lanes, fast_coordinates, lane_headings
from scenegym.maps.layers import SLIVER_AREA, fill_small_holes, lane_union
from scenegym.maps.stats import enclosed_blocks, hole_areas, map_variety
from scenegym.scenario import MapConfig, load_scenario, scenario_names
from scenegym.scene import MAP_LAYERS, MapLayers, Structures
from scenegym.world import build_scene_map

SCENARIOS = ("urban", "highway", "roundabout", "intersection", "parking_merge", "city", "mixed")


def _lanes():
    return [
        StraightLane([1.0, 2.0], [40.0, -7.0], width=3.2),
        SineLane([0.0, 0.0], [50.0, 10.0], amplitude=1.5, pulsation=0.2, phase=0.3),
        CircularLane([5.0, 5.0], 12.0, 0.3, 2.0, clockwise=True),
        CircularLane([-3.0, 1.0], 20.0, 1.0, -0.5, clockwise=False),
    ]


@pytest.mark.parametrize("lane", _lanes(), ids=lambda ln: type(ln).__name__)
def test_vectorized_lane_sampling_matches_highway_env(lane):
    rng = np.random.default_rng(0)
    s = rng.uniform(-5, lane.length + 5, 50)
    r = rng.uniform(-2, 2, 50)
    np.testing.assert_allclose(
        sample_lane(lane, s, r), sample_lane_reference(lane, s, r), atol=1e-9
    )
    ref_h = np.array([lane.heading_at(float(x)) for x in s])
    np.testing.assert_allclose(lane_headings(lane, s), ref_h, atol=1e-9)


@pytest.mark.parametrize("lane", _lanes(), ids=lambda ln: type(ln).__name__)
def test_fast_lane_coordinates_match_highway_env(lane):
    rng = np.random.default_rng(1)
    fast = fast_coordinates(lane)
    assert fast is not None
    # Points around the lane and far from it, on both sides and past both ends (the circle's
    # wrap-around included).
    pts = rng.uniform(-60, 60, (200, 2))
    for p in pts:
        np.testing.assert_allclose(fast(p), type(lane).local_coordinates(lane, p), atol=1e-9)


def test_generated_maps_use_the_fast_coordinates_and_agree():
    road_map = build_map(load_scenario("city").map, 0)
    lanes = [ln for d in road_map.network.graph.values() for ls in d.values() for ln in ls]
    kinds = {type(ln) for ln in lanes}
    assert {StraightLane, CircularLane} <= kinds
    rng = np.random.default_rng(2)
    for lane in lanes:
        assert "local_coordinates" in vars(lane)  # set on the object by accelerate_lanes
        p = lane.position(float(rng.uniform(0, lane.length)), float(rng.uniform(-3, 3)))
        np.testing.assert_allclose(
            lane.local_coordinates(p), type(lane).local_coordinates(lane, p), atol=1e-9
        )
    # Idempotent (a second call gives the same answers); other lane types are left alone.
    p = lanes[0].position(1.0, 0.5)
    before = lanes[0].local_coordinates(p)
    accelerate_lanes(road_map.network)
    assert lanes[0].local_coordinates(p) == before
    assert fast_coordinates(object()) is None  # type: ignore[arg-type]


@pytest.mark.parametrize("turn", [1, -1])
@pytest.mark.parametrize("qx, qy", [(10.0, 10.0), (14.0, 9.0), (8.0, 13.0)])
def test_l_connector_is_continuous_and_ends_on_target(turn, qx, qy):
    p = np.array([3.0, -2.0])
    h = 0.4
    u, n = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
    q = p + qx * u + turn * qy * n
    lanes = l_connector(p, h, q, turn, 3.5, 10.0)
    np.testing.assert_allclose(lanes[0].position(0, 0), p, atol=1e-9)
    np.testing.assert_allclose(lanes[-1].position(lanes[-1].length, 0), q, atol=1e-6)
    for a, b in zip(lanes[:-1], lanes[1:]):
        np.testing.assert_allclose(a.position(a.length, 0), b.position(0, 0), atol=1e-6)
        assert abs(math.remainder(a.heading_at(a.length) - b.heading_at(0), 2 * math.pi)) < 1e-6
    end_h = lanes[-1].heading_at(lanes[-1].length)
    assert abs(math.remainder(end_h - (h + turn * math.pi / 2), 2 * math.pi)) < 1e-6
    with pytest.raises(ValueError, match="l_connector"):
        l_connector(p, h, p - 5 * u, turn, 3.5, 10.0)


@pytest.mark.parametrize("turn_deg", [-130.0, -75.0, -20.0, 3.0, 62.0, 118.0])
def test_turn_connector_is_continuous_and_ends_on_target(turn_deg):
    p, h = np.array([3.0, -2.0]), 0.4
    h2 = h + math.radians(turn_deg)
    corner = p + 14.0 * np.array([math.cos(h), math.sin(h)])
    q = corner + 9.0 * np.array([math.cos(h2), math.sin(h2)])
    lanes = turn_connector(p, h, q, h2, 3.5, 10.0)
    np.testing.assert_allclose(lanes[0].position(0, 0), p, atol=1e-9)
    np.testing.assert_allclose(lanes[-1].position(lanes[-1].length, 0), q, atol=1e-6)
    for a, b in zip(lanes[:-1], lanes[1:]):
        np.testing.assert_allclose(a.position(a.length, 0), b.position(0, 0), atol=1e-6)
        assert abs(math.remainder(a.heading_at(a.length) - b.heading_at(0), 2 * math.pi)) < 1e-6
    assert abs(math.remainder(lanes[0].heading_at(0) - h, 2 * math.pi)) < 1e-9
    end_h = lanes[-1].heading_at(lanes[-1].length)
    assert abs(math.remainder(end_h - h2, 2 * math.pi)) < 1e-6
    with pytest.raises(ValueError, match="turn_connector"):
        turn_connector(q, h2, p, h, 3.5, 10.0)


def test_shift_connector_keeps_heading_at_both_ends():
    p, q = np.array([0.0, 0.0]), np.array([30.0, 3.5])
    lane = shift_connector(p, 0.0, q, 3.5, 10.0)
    np.testing.assert_allclose(lane.position(0, 0), p, atol=1e-9)
    np.testing.assert_allclose(lane.position(lane.length, 0), q, atol=1e-9)
    assert abs(lane.heading_at(0)) < 1e-9 and abs(lane.heading_at(lane.length)) < 1e-9


def test_turn_connector_between_nearly_parallel_offset_ends_is_a_shift():
    """A junction's through movement between two arms 0.8 degrees apart and offset sideways
    (the case a city map once raised on: the tangent lines meet behind the end): one S-shaped
    lane from p to q; a large turn with that layout is still refused."""
    p, q = np.array([165.82853228, 113.54380539]), np.array([168.37571504, 82.7713837])
    h_in, h_out = 11.078664039873464, 11.092624832526445
    lanes = turn_connector(p, h_in, q, h_out, 3.55, 13.9)
    assert len(lanes) == 1
    lane = lanes[0]
    np.testing.assert_allclose(lane.position(0, 0), p, atol=1e-9)
    np.testing.assert_allclose(lane.position(lane.length, 0), q, atol=1e-9)
    kink = abs(math.remainder(lane.heading_at(lane.length) - h_out, 2 * math.pi))
    assert kink < math.radians(1.0)
    with pytest.raises(ValueError, match="corner not between"):
        turn_connector(p, h_in, q, h_in + math.radians(30), 3.55, 13.9)


def _check_layers_valid(map_layers):
    """Every layer valid and of its kind; the lane surfaces overlay the drivable region."""
    layers = map_layers.layers
    for name in MAP_LAYERS:
        geom = layers[name]
        assert shapely.is_valid(geom), (name, shapely.is_valid_reason(geom))
        kinds = ("Polygon", "MultiPolygon") if name in MapLayers.SURFACES else ("MultiLineString",)
        assert geom.geom_type in kinds, (name, geom.geom_type)
    map_layers.validate()
    drivable, lanes = layers["drivable"], layers["lane_surfaces"]
    on_road = drivable.intersection(lanes)  # raised a GEOS TopologyException on overlapping lanes
    assert lanes.area <= drivable.area + 1e-6
    assert on_road.area == pytest.approx(lanes.area, rel=1e-9, abs=1e-6), "lanes off the road"


def _check_map(m, cfg):
    layers = m.layers.layers
    assert set(layers) == set(MAP_LAYERS)
    _check_layers_valid(m.layers)
    drivable = layers["drivable"]
    assert drivable.is_valid and drivable.geom_type == "Polygon", "drivable must be connected"
    for ring in drivable.interiors:
        assert shapely.Polygon(ring).area >= SLIVER_AREA, "sliver hole in the drivable region"
    lo, hi = cfg.lanes_per_direction
    assert lo <= m.n_lanes <= hi
    assert cfg.lane_width[0] <= m.section.lane_width <= cfg.lane_width[1]
    # Every lane centre line lies on the drivable region, and lanes join their successors.
    for idx, info in m.lanes.items():
        s = np.linspace(0.05, info.length - 0.05, 8)
        pts = sample_lane(info.lane, s, 0.0)
        assert shapely.contains_xy(drivable, pts[:, 0], pts[:, 1]).all(), idx
        for succ in info.successors:
            nxt = m.lanes[succ].lane
            end = info.lane.position(info.length, 0)
            np.testing.assert_allclose(end, nxt.position(0, 0), atol=0.05, err_msg=str((idx, succ)))
            dh = math.remainder(info.lane.heading_at(info.length) - nxt.heading_at(0), 2 * math.pi)
            assert abs(dh) < math.radians(3), (idx, succ, dh)
        assert 3.0 <= info.width <= 5.0
    assert m.entries and m.exits
    # Curbside parking is on the drivable surface, driveways are their own layer; structures
    # clear of road, parking and sidewalks.
    assert layers["parking"].intersection(drivable).area < 1e-6
    st = m.layers.structures
    if len(st):
        polys = shapely.polygons(box_corners(st.boxes))
        paved = shapely.union_all([drivable, layers["parking"], layers["sidewalks"]])
        assert not shapely.intersects(paved, polys).any()
        assert (st.z[:, 1] > 0).all()
    for spot in m.parking_spots:
        if spot.kind == "strip":
            slot = shapely.Polygon(box_corners(np.array([spot.x, spot.y, 6.0, 2.0, spot.heading])))
            assert drivable.contains(slot), spot
        else:
            assert shapely.contains_xy(layers["parking"].buffer(1e-6), spot.x, spot.y)


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_maps_are_valid(name):
    cfg = load_scenario(name).map
    for seed in range(3):
        _check_map(build_map(cfg, seed, min_length=200.0), cfg)


@pytest.mark.parametrize("block", BLOCK_NAMES)
def test_every_block_builds_alone(block):
    cfg = MapConfig(blocks=("straight", block), lanes_per_direction=(1, 3), parking_prob=0.5)
    for seed in range(2):
        m = build_map(cfg, seed)
        assert block in m.blocks
        _check_map(m, cfg)


@pytest.mark.parametrize("name", scenario_names())
def test_every_layer_of_every_scenario_is_valid(name):
    sc = load_scenario(name)
    for seed in range(3):
        m = build_scene_map(sc, seed, duration_s=2.0)
        _check_layers_valid(m.layers)
        # The lane surfaces are the union of the lanes: every lane centre is on them.
        lanes = m.layers.layers["lane_surfaces"]
        area = sum(info.length * info.width for info in m.lanes.values())
        assert lanes.area <= area + 1e-6
        for info in m.lanes.values():
            s = np.linspace(0.05, info.length - 0.05, 5)
            pts = sample_lane(info.lane, s, 0.0)
            assert shapely.contains_xy(lanes, pts[:, 0], pts[:, 1]).all(), info.index


def test_map_validate_names_an_invalid_layer():
    good = build_map(load_scenario("urban").map, 0).layers
    overlapping = shapely.MultiPolygon([shapely.box(0, 0, 4, 4), shapely.box(2, 0, 6, 4)])
    bowtie = shapely.Polygon([(0, 0), (4, 4), (4, 0), (0, 4)])
    short_line = shapely.MultiLineString([[(0, 0), (0, 0)]])
    for name, geom, match in [
        ("lane_surfaces", overlapping, "is not a valid MultiPolygon: Self-intersection"),
        ("parking", bowtie, "is not a valid Polygon"),
        ("markings", short_line, "is not a valid MultiLineString: Too few points"),
        ("drivable", shapely.LineString([(0, 0), (1, 0)]), "must be a Polygon or MultiPolygon"),
        ("centerlines", shapely.box(0, 0, 1, 1), "must be a LineString or MultiLineString"),
        ("junctions", np.zeros(3), "must be a shapely geometry"),
    ]:
        bad = MapLayers({**good.layers, name: geom}, Structures.empty())
        with pytest.raises(ValueError, match=rf"MapLayers.layers\['{name}'\] {match}"):
            bad.validate()
    # Empty layers may be any empty geometry.
    MapLayers({n: shapely.GeometryCollection() for n in MAP_LAYERS}, Structures.empty()).validate()


def test_lane_union_keeps_lanes_that_share_an_edge():
    # Two lanes of one road (urban, seed 2): their common edge differs by ulps between the two
    # outlines, and GEOS's floating-point union of them was one lane (the other silently lost).
    a = [(332.4050250795846, -5.480513061941186), (290.39415006096664, -34.81504356789697)]
    a += [(288.51287310991535, -32.12080952007485), (330.5237481285333, -2.78627901411907)]
    b = [(330.5237481285333, -2.7862790141190716), (288.51287310991535, -32.12080952007485)]
    b += [(286.63159615886406, -29.426575472252736), (328.64247117748204, -0.092044966296956)]
    rings = [np.array(a), np.array(b)]
    probes = np.array([[310.46, -18.80], [308.58, -16.11]])  # the two lane centres
    for pts in (probes, np.array([[0.0, 0.0]])):  # a probe off the lanes forces snap-rounding
        union = lane_union(rings, pts)
        assert union.is_valid and union.geom_type == "Polygon"
        assert union.area == pytest.approx(2 * 168.3735059647, rel=1e-9)
    assert lane_union([], np.zeros((0, 2))).equals(shapely.MultiPolygon())


def test_fill_small_holes_keeps_parts_valid():
    # A part inside a dropped hole of another would overlap it once the hole is filled.
    frame = shapely.Polygon(
        shapely.box(0, 0, 10, 10).exterior.coords, [shapely.box(4, 4, 5, 5).exterior.coords]
    )
    island = shapely.box(4.25, 4.25, 4.75, 4.75)
    out = fill_small_holes(shapely.MultiPolygon([frame, island]), max_area=2.0)
    assert out.is_valid and out.equals(shapely.box(0, 0, 10, 10))
    kept = fill_small_holes(shapely.MultiPolygon([frame, island]), max_area=0.5)
    assert kept.is_valid and len(kept.geoms) == 2 and len(kept.geoms[0].interiors) == 1


def test_stored_map_layers_are_valid_and_equal_the_generated(tmp_path):
    config = GenerateConfig("intersection", scenes=1, seed=3, preset="cpu", duration_s=3.6)
    generate_dataset(tmp_path / "ds", config, progress=False)
    stored = open_dataset(tmp_path / "ds").scene(0).map
    built = build_scene_map(load_scenario("intersection"), scene_seed(3, 0), 3.6).layers
    _check_layers_valid(stored)
    for name in MAP_LAYERS:
        assert shapely.to_wkb(stored.layers[name]) == shapely.to_wkb(built.layers[name]), name
    np.testing.assert_array_equal(stored.structures.boxes, built.structures.boxes)


def test_map_is_deterministic_and_seed_dependent():
    cfg = load_scenario("urban").map
    a, b, c = build_map(cfg, 5), build_map(cfg, 5), build_map(cfg, 6)
    for name in MAP_LAYERS:
        assert shapely.to_wkb(a.layers.layers[name]) == shapely.to_wkb(b.layers.layers[name])
    assert a.layers.drivable.equals(b.layers.drivable)
    assert list(a.lanes) == list(b.lanes)
    np.testing.assert_array_equal(a.layers.structures.boxes, b.layers.structures.boxes)
    assert not a.layers.drivable.equals(c.layers.drivable)


def test_min_length_extends_the_main_chain():
    cfg = MapConfig(blocks=("straight",), straight_length=(50.0, 60.0))
    short, long_ = build_map(cfg, 0), build_map(cfg, 0, min_length=600.0)
    assert len(long_.blocks) > len(short.blocks)
    xs = long_.layers.drivable.bounds
    assert xs[2] - xs[0] >= 600.0


def test_urban_map_has_junctions_parking_sidewalks_and_structures():
    m = build_map(load_scenario("urban").map, 0)
    layers = m.layers.layers
    for name in ("junctions", "parking", "sidewalks", "markings", "centerlines"):
        assert not layers[name].is_empty, name
    moves = {info.movement for info in m.lanes.values()}
    assert {"left", "right", "straight", "uturn"} <= moves
    mats = set(m.layers.structures.material.tolist())
    assert len(mats) == 3  # buildings, poles, trees
    # Left-turn pockets exist: a lane with no predecessor whose only successor turns left.
    preds = {s for info in m.lanes.values() for s in info.successors}
    pockets = [
        i
        for i, info in m.lanes.items()
        if i not in preds and info.successors and m.lanes[info.successors[0]].movement == "left"
    ]
    assert pockets


def _junction_gaps(m):
    """Angles between neighbouring arms of every junction of a map [deg], from its connectors:
    the outward headings of the roads whose lanes the connectors join."""
    preds: dict = {}
    for idx, info in m.lanes.items():
        for s in info.successors:
            preds.setdefault(s, []).append(idx)
    gaps = []
    for poly in shapely.get_parts(m.layers.layers["junctions"]):
        heads = []
        for info in m.lanes.values():
            if info.junction or info.movement != "road":
                continue
            lane = info.lane
            for s, sign in ((0.0, 0.0), (info.length, math.pi)):
                p = lane.position(s, 0.0)
                if shapely.distance(poly, shapely.Point(*p)) < 0.5 and shapely.contains_xy(
                    poly.buffer(0.5), *p
                ):
                    h = lane.heading_at(s) + sign
                    heads.append(math.degrees(h) % 360.0)
        heads = sorted(heads)
        arms: list[float] = []
        for h in heads:  # lanes of one road share its heading
            if not arms or min(abs(math.remainder(h - a, 360.0)) for a in arms) > 5.0:
                arms.append(h)
        if len(arms) >= 3:
            arms.sort()
            gaps.append(np.diff(arms + [arms[0] + 360.0]))
    return gaps


@pytest.mark.parametrize("name", ["urban", "intersection", "roundabout", "highway", "city"])
def test_block_sequences_are_drawn_per_seed(name):
    sc = load_scenario(name)
    maps = [build_scene_map(sc, seed, duration_s=20.0) for seed in range(4)]
    assert len({m.blocks for m in maps}) >= 2, [m.blocks for m in maps]
    # Every map keeps the scenario's character.
    for m in maps:
        for block in sc.map.blocks if sc.map.network == "chain" else ():
            assert block in m.blocks, (block, m.blocks)
    variety = map_variety(maps)
    assert variety["max_iou"] < 0.75, variety


def test_junction_angles_vary_within_the_range():
    sc = load_scenario("urban")
    gaps = np.concatenate(
        [g for seed in range(4) for g in _junction_gaps(build_scene_map(sc, seed, 20.0))]
    )
    inner = gaps[gaps < 150.0]  # the open side of a T is not an angle between arms
    assert inner.min() >= 58.0 and inner.max() <= 122.0, (inner.min(), inner.max())
    assert np.abs(inner - 90.0).max() > 10.0, "every arm at 90 degrees"


def test_chains_do_not_run_into_themselves():
    for name in ("urban", "intersection", "roundabout", "highway"):
        sc = load_scenario(name)
        for seed in range(4):
            m = build_scene_map(sc, seed, 20.0)
            lanes = [info for info in m.lanes.values() if not info.junction]
            for info in lanes:  # ordinary lanes cross no other ordinary lane
                line = shapely.LineString(
                    sample_lane(info.lane, np.linspace(0.5, info.length - 0.5, 12))
                )
                for other in lanes:
                    if other is info or other.index[:2] == info.index[:2]:
                        continue
                    o = shapely.LineString(
                        sample_lane(other.lane, np.linspace(0.5, other.length - 0.5, 12))
                    )
                    assert not line.crosses(o), (name, seed, info.index, other.index)


def test_city_is_a_network_with_blocks_junction_kinds_one_way_and_curved_streets():
    sc = load_scenario("city")
    kinds: dict[str, int] = {}
    for seed in range(3):
        m = build_scene_map(sc, seed, 20.0)
        _check_map(m, sc.map)
        assert enclosed_blocks(m) >= 2, hole_areas(m)
        for tag in m.blocks[1:]:
            k, v = tag.split(":")
            kinds[k] = kinds.get(k, 0) + int(v)
        # Streets leave the map on several sides: entries and exits far apart.
        ends = np.array([m.lanes[i].lane.position(0, 0) for i in m.entries])
        assert np.ptp(ends[:, 0]) > 100 and np.ptp(ends[:, 1]) > 100
        # One-way streets: roads with lanes in one direction only.
        assert m.start_lanes and all(m.lanes[i].entry for i in m.start_lanes)
        # Every lane leads to an exit (no dead ends).
        assert all(math.isfinite(d) for d in m.exit_distance.values())
    for k in ("junction4", "junction3", "one_way", "curved", "exits"):
        assert kinds[k] > 0, kinds


def test_every_chain_lane_leads_to_an_exit():
    for name in ("urban", "intersection", "roundabout", "parking_merge"):
        m = build_scene_map(load_scenario(name), 1, 20.0)
        # A lane reaches an exit, or a lane that ends in a merge (vehicles change lanes there).
        ok = {i for i, d in m.exit_distance.items() if math.isfinite(d) or m.lanes[i].ending}
        grew = True
        while grew:
            more = {i for i, info in m.lanes.items() if ok.intersection(info.successors)}
            grew = bool(more - ok)
            ok |= more
        assert set(m.lanes) == ok, (name, set(m.lanes) - ok)


def test_curbside_parking_is_drivable_and_driveways_are_their_own_layer():
    m = build_map(load_scenario("parking_merge").map, 0)
    strips = [s for s in m.parking_spots if s.kind == "strip"]
    drives = [s for s in m.parking_spots if s.kind == "driveway"]
    assert strips and drives
    d = m.layers.drivable
    assert shapely.contains_xy(d, [s.x for s in strips], [s.y for s in strips]).all()
    assert not shapely.contains_xy(d, [s.x for s in drives], [s.y for s in drives]).any()
    assert not m.layers.layers["parking"].is_empty


def test_city_map_is_deterministic():
    cfg = load_scenario("city").map
    a, b = build_map(cfg, 3), build_map(cfg, 3)
    for name in MAP_LAYERS:
        assert shapely.to_wkb(a.layers.layers[name]) == shapely.to_wkb(b.layers.layers[name])
    assert list(a.lanes) == list(b.lanes) and a.entries == b.entries
    np.testing.assert_array_equal(a.layers.structures.boxes, b.layers.structures.boxes)


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("block_count", (3, 2), ["map.block_count", "min <= max"]),
        ("block_weights", {"u_turn": 1.0}, ["map.block_weights", "u_turn"]),
        ("block_weights", {"spiral": 1.0}, ["map.block_weights", "spiral"]),
        ("network", "ring", ["map.network", "grid"]),
        ("grid_size", (1, 3), ["map.grid_size", "[2, 6]"]),
        ("junction_angle_deg", (30.0, 90.0), ["map.junction_angle_deg"]),
        ("one_way_prob", 1.5, ["map.one_way_prob"]),
    ],
)
def test_network_fields_are_validated(field, value, words):
    with pytest.raises(ValueError) as err:
        MapConfig(**{field: value})
    for w in words:
        assert w in str(err.value)


def test_block_sequence_keeps_the_listed_blocks_and_the_terminal_last():
    cfg = MapConfig(
        blocks=("roundabout", "u_turn"),
        block_count=(3, 5),
        block_weights={"straight": 1.0, "curve": 1.0},
    )
    for seed in range(6):
        seq = block_sequence(cfg, np.random.default_rng(seed))
        assert seq[-1] == "u_turn" and seq.count("roundabout") == 1
        assert 3 <= len(seq) - 1 <= 5
    fixed = MapConfig(blocks=("straight", "curve", "u_turn"))
    assert block_sequence(fixed, np.random.default_rng(0)) == ["straight", "curve", "u_turn"]
