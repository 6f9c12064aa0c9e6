"""U-turns at junctions: the half-circle connector, where maps offer it, who takes it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from scenegym.maps import build_map
from scenegym.maps.builder import SHOULDER
from scenegym.maps.junctions import UTURN_MIN_RADIUS, uturn_connector
from scenegym.scenario import load_scenario
from scenegym.traffic.routing import default_next, sdv_next


@pytest.mark.parametrize("h_in", [0.0, 1.1, -2.5])
def test_uturn_connector_joins_the_ends_with_a_half_circle(h_in: float) -> None:
    u = np.array([math.cos(h_in), math.sin(h_in)])
    nrm = np.array([-u[1], u[0]])
    pa = np.array([3.0, -2.0])
    pd = pa + 6.8 * nrm
    (lane,) = uturn_connector(pa, h_in, pd, 3.4, 5.0)  # type: ignore[misc]
    np.testing.assert_allclose(lane.position(0.0, 0.0), pa, atol=1e-9)
    np.testing.assert_allclose(lane.position(lane.length, 0.0), pd, atol=1e-9)
    assert math.remainder(lane.heading_at(0.0) - h_in, 2 * math.pi) == pytest.approx(0, abs=1e-9)
    end = lane.heading_at(lane.length)
    assert math.remainder(end - h_in - math.pi, 2 * math.pi) == pytest.approx(0, abs=1e-9)
    assert lane.length == pytest.approx(math.pi * 3.4)
    # Midway it is a radius ahead of the mouth, between the ends.
    np.testing.assert_allclose(lane.position(lane.length / 2, 0.0), pa + 3.4 * nrm + 3.4 * u)
    # Too narrow, to the right, or not level: none.
    assert uturn_connector(pa, h_in, pa + 2 * UTURN_MIN_RADIUS * 0.9 * nrm, 3.4, 5.0) is None
    assert uturn_connector(pa, h_in, pa - 6.8 * nrm, 3.4, 5.0) is None
    assert uturn_connector(pa, h_in, pa + 6.8 * nrm + 0.5 * u, 3.4, 5.0) is None


@pytest.mark.parametrize("name", ["urban", "city", "intersection"])
def test_junction_uturns_lie_on_the_paving_and_turn_back_into_their_arm(name: str) -> None:
    """Every U-turn connector of a junction joins an approach lane to a depart lane of the same
    road (opposite headings, side by side), lies on the drivable surface with its shoulder,
    and is a junction lane that yields like a left turn."""
    road_map = build_map(load_scenario(name).map, 0)
    lanes = road_map.lanes
    drivable = road_map.layers.drivable
    preds: dict = {}
    for k, other in lanes.items():
        for nxt in other.successors:
            preds.setdefault(nxt, []).append(k)
    # A junction's U-turn is one lane between ordinary ones (a turnaround's is a chain of three).
    halves = [
        idx
        for idx, info in lanes.items()
        if info.movement == "uturn"
        and [lanes[k].movement for k in info.successors] != ["uturn"]
        and [lanes[k].movement for k in preds.get(idx, [])] != ["uturn"]
    ]
    for idx in halves:
        info = lanes[idx]
        lane = info.lane
        ((src,), (dst,)) = preds[idx], info.successors
        assert info.junction and info.priority in (0, 2)
        assert lane.radius >= UTURN_MIN_RADIUS
        h0, h1 = lane.heading_at(0.0), lane.heading_at(lane.length)
        assert abs(math.remainder(h1 - h0 - math.pi, 2 * math.pi)) < 1e-6
        src_lane, dst_lane = lanes[src].lane, lanes[dst].lane
        np.testing.assert_allclose(
            src_lane.position(src_lane.length, 0), lane.position(0, 0), atol=1e-6
        )
        np.testing.assert_allclose(
            dst_lane.position(0, 0), lane.position(lane.length, 0), atol=1e-6
        )
        for s in np.linspace(0.0, lane.length, 25):
            for lat in (-lane.width_at(s) / 2 - SHOULDER, 0.0, lane.width_at(s) / 2 + SHOULDER):
                assert drivable.buffer(0.05).contains(shapely.Point(lane.position(s, lat)))
    assert halves


def test_the_sdv_never_turns_back_and_others_only_when_they_chose_to() -> None:
    road_map = build_map(load_scenario("city").map, 0)
    lanes = road_map.lanes
    offers = [
        info.successors
        for info in lanes.values()
        if len(info.successors) > 1 and "uturn" in {lanes[k].movement for k in info.successors}
    ]
    assert offers
    for succ in offers:
        assert lanes[sdv_next(road_map, succ)].movement != "uturn"
        assert lanes[default_next(road_map, succ)].movement != "uturn"
    # With a U-turn as the only way on, it is the way on.
    only = [k for k, info in lanes.items() if info.movement == "uturn"][:1]
    assert sdv_next(road_map, only) == only[0] and default_next(road_map, only) == only[0]
