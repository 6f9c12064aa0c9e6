"""Off-street parking lots: the map layer and bays, and vehicles driving in and out of them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely

from scenegym.geometry import box_corners
from scenegym.maps import build_map
from scenegym.scenario import MapConfig, TrafficConfig, load_scenario
from scenegym.traffic import TrafficSimulation
from scenegym.traffic.vehicles import POSE_TANGENT, PullOutVehicle


def _with_lots(name: str, lot_prob: float = 1.0, **traffic):
    sc = load_scenario(name)
    return dataclasses.replace(
        sc,
        map=dataclasses.replace(sc.map, lot_prob=lot_prob),
        traffic=dataclasses.replace(sc.traffic, **traffic),
    )


@pytest.fixture(scope="module")
def lot_maps():
    return {
        name: build_map(_with_lots(name).map, seed, 300.0)
        for name, seed in (("urban", 0), ("city", 1))
    }


def test_lot_config_is_validated():
    with pytest.raises(ValueError, match=r"map\.lot_prob"):
        MapConfig(lot_prob=1.5)
    with pytest.raises(ValueError, match=r"map\.driveway_spacing"):
        MapConfig(driveway_spacing=(5.0, 20.0))
    with pytest.raises(ValueError, match=r"traffic\.lot_pullouts"):
        TrafficConfig(lot_pullouts=11)
    with pytest.raises(ValueError, match=r"traffic\.lot_parkins"):
        TrafficConfig(lot_parkins=-1)


@pytest.mark.parametrize("name", ["urban", "city"])
def test_lots_are_their_own_layer_behind_the_sidewalk(lot_maps, name):
    """Every bay lies in the parking layer, off the drivable surface and the sidewalks; its
    way in starts on the road's edge and runs through the lot; no structure stands in a lot;
    lots that would run into another road (a grid's cross street) are left out."""
    m = lot_maps[name]
    bays = [sp for sp in m.parking_spots if sp.kind == "lot"]
    assert len({sp.lot for sp in bays}) >= 3
    layers = m.layers.layers
    parking, drivable, sidewalks = layers["parking"], layers["drivable"], layers["sidewalks"]
    for sp in bays:
        bay = shapely.Polygon(
            box_corners(np.array([sp.x, sp.y, sp.length, sp.width, sp.heading]))
        ).buffer(-0.05)
        assert parking.contains(bay)
        assert not bay.intersects(drivable) and not bay.intersects(sidewalks)
        edge, aisle, pre = (np.array(v[:2]) for v in sp.via)
        assert drivable.boundary.distance(shapely.Point(edge)) < 0.1
        assert parking.contains(shapely.Point(aisle)) and parking.contains(shapely.Point(pre))
        lane = m.network.get_lane(sp.lane)
        s, lat = lane.local_coordinates(edge)
        assert s == pytest.approx(sp.s) and abs(lat) > lane.width / 2
        # The lot lies on the curb lane's right (the far side from the other direction).
        right = np.array([math.sin(lane.heading_at(s)), -math.cos(lane.heading_at(s))])
        assert (np.array([sp.x, sp.y]) - lane.position(s, 0.0)) @ right > 8.0
    st = m.layers.structures
    assert len(st.boxes)
    assert not shapely.intersects(shapely.polygons(box_corners(st.boxes)), parking).any()


def test_lots_leave_the_rest_of_the_map_as_it_was():
    """Lots draw from their own stream: with them, the lanes and the drivable surface are the
    same, and every other spot is one of the map's without them (those in front of an
    entrance or under a lot are left out)."""
    sc = load_scenario("urban")
    zero = build_map(dataclasses.replace(sc.map, lot_prob=0.0), 3, 300.0)
    lots = build_map(dataclasses.replace(sc.map, lot_prob=1.0), 3, 300.0)
    assert list(zero.lanes) == list(lots.lanes)
    assert zero.layers.layers["drivable"].equals(lots.layers.layers["drivable"])
    plain = {(s.x, s.y, s.kind) for s in zero.parking_spots}
    other = [(s.x, s.y, s.kind) for s in lots.parking_spots if s.kind != "lot"]
    assert set(other) <= plain and len(other) < len(plain)
    assert not any(s.kind == "lot" for s in zero.parking_spots)
    assert zero.layers.layers["parking"].area < lots.layers.layers["parking"].area


def test_driveway_spacing_spaces_the_driveways():
    """Wider driveway spacing leaves fewer driveways and the lanes and strips as they were
    (the spacing is one draw per side whatever its range)."""
    sc = load_scenario("urban")
    base = build_map(sc.map, 2, 300.0)
    sparse = build_map(dataclasses.replace(sc.map, driveway_spacing=(80.0, 120.0)), 2, 300.0)

    def count(m, kind):
        return sum(sp.kind == kind for sp in m.parking_spots)

    assert 0 < count(sparse, "driveway") < count(base, "driveway")
    assert count(sparse, "strip") == count(base, "strip")
    assert list(sparse.lanes) == list(base.lanes)
    # Structures are drawn the same; fewer driveways leave more of them standing.
    assert len(sparse.layers.structures.boxes) >= len(base.layers.structures.boxes)


def test_pose_paths_turn_right_angles_on_quarter_circles():
    """``setup_poses``: a right-angled turn between two poses stays within 0.5% of the
    quarter circle's radius; a straight piece stays on its line; headings are continuous."""
    r = 6.0
    v = PullOutVehicle.__new__(PullOutVehicle)
    poses = [
        (np.array([0.0, 0.0]), math.pi / 2),
        (np.array([r, r]), 0.0),
        (np.array([r + 10.0, r]), 0.0),
    ]
    v.setup_poses(poses, 3.0)
    pts = v.path_pts
    turn = pts[:101]
    dist = np.linalg.norm(turn - np.array([r, 0.0]), axis=1)
    assert np.abs(dist - r).max() < 0.005 * r, POSE_TANGENT
    assert np.abs(pts[101:, 1] - r).max() < 1e-9
    assert v.path_len == pytest.approx(math.pi * r / 2 + 10.0, rel=1e-3)
    assert np.abs(np.diff(v.path_h)).max() < 0.05
    with pytest.raises(ValueError, match="two poses"):
        v.setup_poses(poses[:1], 3.0)


def test_vehicles_drive_into_and_out_of_lots():
    """With lot traffic, vehicles leave lot bays onto their curb lane and others drive into
    free bays and park there; each stays on its way (the simulation's overlap check runs every
    tick), one vehicle at a time per lot."""
    sc = _with_lots("urban", 0.6, lot_pullouts=3, lot_parkins=3)
    outs = ins = 0
    for seed in range(3):
        m = build_map(sc.map, seed, 300.0)
        sim = TrafficSimulation(m, sc.traffic, seed=seed, n_frames=200, repair=True)
        busy = []

        def count(sim=sim, busy=busy):
            lots = [
                sim.actors[a].spot.lot
                for a, v in sim.vehicles.items()
                if isinstance(v, PullOutVehicle)
                and sim.actors[a].spot is not None
                and sim.actors[a].spot.lot >= 0
            ]
            busy.append(len(lots) - len(set(lots)))

        orig = sim._log

        def log_and_count(orig=orig, count=count):
            orig()
            count()

        sim._log = log_and_count
        log = sim.run()
        assert max(busy, default=0) == 0  # never two at once in a lot
        for aid, a in sim.actors.items():
            if a.spot is None or a.spot.kind != "lot":
                continue
            col = list(log.actor_ids).index(aid)
            track = log.boxes[log.valid[:, col], col]
            if a.kind == "pullout":
                # Out of the bay, onto the curb lane.
                lane = m.network.get_lane(a.spot.lane)
                _, lat = lane.local_coordinates(track[-1, :2])
                if abs(lat) < lane.width / 2:
                    outs += 1
            elif a.kind == "parkin" and aid in sim.parked_ids:
                end = track[-1]
                assert np.hypot(end[0] - a.spot.x, end[1] - a.spot.y) < 0.5
                ins += 1
    assert outs >= 2 and ins >= 1, (outs, ins)


def test_cars_back_out_of_driveways():
    """A car parked nose first in a driveway backs out into its curb lane (moving against its
    heading, slowly), stops with its nose down the lane and drives off forwards."""
    from scenegym.traffic.pullouts import BackOutVehicle

    sc = _with_lots("urban", 0.0, lot_pullouts=0, lot_parkins=0, backouts=3)
    reversed_tracks = drove_off = 0
    for seed in range(3):
        m = build_map(sc.map, seed, 300.0)
        sim = TrafficSimulation(m, sc.traffic, seed=seed, n_frames=200, repair=True)
        log = sim.run()
        plans = [p for p in sim.pullouts.plans if p.cusp is not None]
        assert all(isinstance(p.cusp, tuple) for p in plans)
        for p in plans:
            if p.actor not in sim.pullouts.started or p.actor not in list(log.actor_ids):
                continue
            col = list(log.actor_ids).index(p.actor)
            b = log.boxes[log.valid[:, col], col]
            step = np.diff(b[:, :2], axis=0)
            along = (step * np.column_stack([np.cos(b[:-1, 4]), np.sin(b[:-1, 4])])).sum(1)
            moving = np.linalg.norm(step, axis=1) > 1e-3
            back, fwd = (along < 0) & moving, (along > 0) & moving
            if back.any():
                reversed_tracks += 1
                # Backwards first and slowly, then (if the scene lasts) forwards.
                if fwd.any():
                    assert np.flatnonzero(back).max() < np.flatnonzero(fwd).min()
                    drove_off += 1
                assert (
                    np.linalg.norm(step[back], axis=1).max()
                    <= BackOutVehicle.REVERSE_SPEED * 0.1 + 1e-6
                )
    assert reversed_tracks >= 2 and drove_off >= 1
