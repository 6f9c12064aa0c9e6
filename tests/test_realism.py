"""Realism of the traffic: human-like lane changes, lane keeping, comfort, park-ins, driver
parameters and sizes (``scenegym.realism`` figures on a few short scenes), with the invariants
(no overlaps, no moving box off the drivable surface, determinism)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from scenegym.geometry import box_corners
from scenegym.realism import (
    FIGURES,
    REFERENCE,
    aggregate,
    in_range,
    lane_coordinates,
    map_figures,
    scene_samples,
)
from scenegym.scenario import load_scenario
from scenegym.traffic import ACTOR_SPECS, offroad_frames, overlapping_pairs, sample_size
from scenegym.traffic.drivers import sample_driver, truncated_normal
from scenegym.traffic.idm import acc_blend
from scenegym.traffic.simulation import TrafficSimulation
from scenegym.traffic.vehicles import LaneChangePlan
from scenegym.world import build_scene_map, generate_scene


@pytest.fixture(scope="module")
def highway_scenes():
    sc = load_scenario("highway")
    out = []
    for seed in (0, 1):
        scene = generate_scene("highway", seed=seed, duration_s=15.0)
        out.append((scene, build_scene_map(sc, seed, 15.0)))
    return out


@pytest.fixture(scope="module")
def urban_scene():
    scene = generate_scene("urban", seed=1, duration_s=15.0)
    return scene, build_scene_map(load_scenario("urban"), 1, 15.0)


def test_figures_have_reference_ranges():
    assert len({f.key for f in FIGURES}) == len(FIGURES)
    for f in FIGURES:
        assert f.lo <= f.hi and f.source
        assert REFERENCE[f.key] == (f.lo, f.hi)
    assert in_range("jerk_p99", 1.0) and not in_range("jerk_p99", math.nan)


def test_lane_coordinates_match_highway_env(urban_scene):
    _, road_map = urban_scene
    rng = np.random.default_rng(0)
    for info in list(road_map.lanes.values())[::5]:
        lane = info.lane
        pos = np.array(
            [lane.position(s, r) for s, r in rng.uniform(0, 1, (6, 2)) * [lane.length, 2]]
        )
        lon, lat = lane_coordinates(lane, pos)
        ref = np.array([lane.local_coordinates(p) for p in pos])
        np.testing.assert_allclose(np.column_stack([lon, lat]), ref, atol=1e-6)


def test_highway_driving_is_human_like(highway_scenes):
    figs = aggregate(scene_samples(s, m) for s, m in highway_scenes)
    assert figs["lane_changes"] >= 3
    assert 3.0 <= figs["lc_duration_s"] <= 6.5
    assert figs["lc_heading_deg"] <= 8.0
    # Most highway lane changes here are on-ramp merges; the heading tracks the plan's (its
    # rate fed forward), so the lateral speed stays under the drivers' 1.4 m/s (1.55-1.83 m/s
    # when the heading lagged the plan).
    assert figs["lc_lat_speed"] <= 1.5
    assert figs["jerk_p99"] <= 5.0
    assert figs["lat_acc_p99"] <= 3.0
    assert figs["sideslip_p99_deg"] <= 3.0
    assert 0.15 <= figs["offset_std"] <= 0.3
    assert figs["near_center_share"] <= 0.3
    assert figs["uturn_share"] == 0.0
    for scene, _ in highway_scenes:
        assert not overlapping_pairs_any(scene)


def overlapping_pairs_any(scene) -> bool:
    return any(
        len(overlapping_pairs(scene.boxes[f], scene.valid[f])) for f in range(scene.n_frames)
    )


def test_urban_lane_keeping_and_invariants(urban_scene):
    scene, road_map = urban_scene
    figs = aggregate([scene_samples(scene, road_map)])
    assert 0.12 <= figs["offset_std"] <= 0.3
    assert figs["near_center_share"] <= 0.3
    assert figs["sideslip_p99_deg"] <= REFERENCE["sideslip_p99_deg"][1] + 1.0  # one short scene
    assert figs["lat_acc_p99"] <= 3.0
    assert figs["uturn_share"] <= 0.05
    assert figs["cv_orfp_3s"] >= 0.02
    assert not overlapping_pairs_any(scene)


def test_vehicles_park_in_and_stay_within_the_rules():
    """Park-ins drive, then stand in their slot (strips and driveways); pull-outs leave strips
    and driveways; no overlap and no moving box off the road outside the manoeuvres."""
    sc = load_scenario("urban")
    m = build_scene_map(sc, 0, 15.0)
    lots = m.layers.layers["parking"]  # driveways (curbside strips are drivable)
    parked_in = in_driveway = from_driveway = 0
    for seed in range(2):
        sim = TrafficSimulation(m, sc.traffic, seed=seed, n_frames=150, repair=True)
        log = sim.run()
        cols = [i for i, k in enumerate(log.kinds) if k == "parkin"]
        for c in cols:
            f = np.flatnonzero(log.valid[:, c])
            man = log.maneuver[f, c]
            assert not man[0] and man.any()  # drives first, then parks (and stands)
            assert man[int(np.argmax(man)) :].all()
            assert np.isfinite(log.boxes[f, c]).all()
            stands = log.speeds[f[-5:], c].max() == 0.0
            parked_in += int(stands)
            last = shapely.Polygon(box_corners(log.boxes[f[-1], c]))
            in_driveway += int(stands and last.difference(lots).area < 1e-3)
        for c in [i for i, k in enumerate(log.kinds) if k == "pullout"]:
            first = shapely.Polygon(box_corners(log.boxes[np.flatnonzero(log.valid[:, c])[0], c]))
            from_driveway += int(first.difference(lots).area < 1e-3)
        assert not offroad_frames(log, m.layers.drivable).any()
        for fr in range(log.boxes.shape[0]):
            assert len(overlapping_pairs(log.boxes[fr], log.valid[fr])) == 0
    assert parked_in >= 1 and in_driveway >= 1 and from_driveway >= 1


def test_lane_change_plan_is_smooth():
    plan = LaneChangePlan(y0=-3.5, length=60.0)
    s = np.linspace(0, 60, 601)
    y, slope = plan.profile(s, 0.0)
    assert y[0] == -3.5 and y[-1] == pytest.approx(0.0)
    assert slope[0] == 0.0 and slope[-1] == pytest.approx(0.0)
    assert np.all(np.diff(y) >= 0)
    np.testing.assert_allclose(np.gradient(y, s), slope, atol=2e-3)
    curv = np.array([plan.curvature(x, 0.0) for x in s])
    np.testing.assert_allclose(np.gradient(slope, s)[1:-1], curv[1:-1], atol=1e-6)
    assert plan.curvature(-1.0, 0.0) == plan.curvature(61.0, 0.0) == 0.0
    assert math.degrees(math.atan(slope.max())) < 6.5  # 1.875 * 3.5 / 60


def test_driver_parameters_are_realistic():
    rng = np.random.default_rng(0)
    ds = [sample_driver("car", (0.8, 1.05), rng) for _ in range(400)]
    th = np.array([d.time_headway for d in ds])
    assert 1.2 < th.mean() < 1.6 and th.std() > 0.15 and th.min() >= 0.9
    acc = np.array([d.acc for d in ds])
    brake = np.array([d.brake for d in ds])
    assert 1.0 < acc.mean() < 1.8 and 1.5 < brake.mean() < 2.5 and brake.max() <= 2.8
    sf = np.array([d.speed_factor for d in ds])
    assert 0.8 <= sf.min() and sf.max() <= 1.05 and sf.std() > 0.04
    trucks = [sample_driver("truck", (0.8, 1.05), rng) for _ in range(100)]
    assert np.mean([d.acc for d in trucks]) < acc.mean()
    assert all(0.5 <= truncated_normal(rng, 0.0, 10.0, 0.5, 0.6) <= 0.6 for _ in range(20))


def test_sizes_spread_like_the_fleet():
    rng = np.random.default_rng(1)
    cars = np.array([sample_size("car", rng) for _ in range(500)])
    assert 0.07 < cars[:, 1].std() < 0.12  # widths: about 1.8 +- 0.09 m
    assert 0.25 < cars[:, 0].std() < 0.45
    spec = ACTOR_SPECS["car"]
    assert cars[:, 1].min() >= spec.width[0] and cars[:, 1].max() <= spec.width[1]


def test_map_figures():
    import shapely

    a = shapely.box(0, 0, 10, 10)
    b = shapely.box(5, 0, 15, 10)
    ring = shapely.box(0, 0, 60, 60).difference(shapely.box(10, 10, 50, 50))
    figs = map_figures([a, b])
    assert figs["iou_between_seeds"] == pytest.approx(1 / 3)
    assert map_figures([ring])["enclosed_blocks"] == 1.0


def test_traffic_is_deterministic_with_drivers():
    sc = load_scenario("urban")
    m = build_scene_map(sc, 3, 4.0)
    logs = [TrafficSimulation(m, sc.traffic, seed=5, n_frames=40).run() for _ in range(2)]
    assert logs[0].boxes.tobytes() == logs[1].boxes.tobytes()


def test_acc_model_brakes_comfortably_unless_it_must():
    # A leader cuts in 4 m ahead at the same speed: IDM alone brakes far beyond comfort, the
    # ACC model (CAH blend) only moderately.
    a_idm = -9.0
    cut_in = acc_blend(a_idm, 10.0, 10.0, 0.0, 4.0, 1.4, 2.0)
    assert -3.0 < cut_in < 0.0
    # A standing obstacle 10 m ahead at 10 m/s needs 5 m/s^2: that braking stays.
    stop = acc_blend(a_idm, 10.0, 0.0, 0.0, 10.0, 1.4, 2.0)
    assert stop <= -5.0
    # Where IDM brakes less than the heuristic, IDM decides.
    assert acc_blend(-0.5, 10.0, 0.0, 0.0, 10.0, 1.4, 2.0) == -0.5


@pytest.mark.parametrize(("scenario", "seed"), [("mixed", 0), ("highway", 2)])
def test_lane_drop_merges_zip_instead_of_waiting(scenario, seed):
    """At a lane drop (mixed seed 0: two lanes into one before a roundabout), a vehicle on the
    ending lane near its end is let in by the first vehicle behind it on the through lane, and
    drops behind one alongside instead of racing it to the end; at an on-ramp's end (highway
    seed 2) a forced merge may ask the follower for comfortable braking: nobody stands at the
    end of an ending lane (before: the SDV waited 3 s side by side with the same car, a
    highway car 8 s at the end of its acceleration lane)."""
    sc = load_scenario(scenario)
    road_map = build_scene_map(sc, seed, 20.0)
    scene = generate_scene(scenario, seed=seed, duration_s=20.0)
    ends = [info.lane for info in road_map.lanes.values() if info.ending]
    assert ends, "the map has a lane drop"
    standing = 0
    for a in range(scene.valid.shape[1]):
        f = np.flatnonzero(scene.valid[:, a])
        if len(f) < 3:
            continue
        p = scene.boxes[f, a, :2]
        speed = np.linalg.norm(np.gradient(p, scene.dt, axis=0), axis=1)
        for lane in ends:
            s, y = lane_coordinates(lane, p)
            at_end = (np.abs(y) < 1.0) & (s > 0) & (lane.length - s < 15.0) & (speed < 0.5)
            standing += int(at_end.sum())
    assert standing == 0
    assert not overlapping_pairs_any(scene)
