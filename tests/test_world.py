"""generate_scene: the Scene contract, determinism and the world's invariants over seeds."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

import scenegym
from scenegym.geometry import box_corners
from scenegym.scene import ACTOR_CLASSES, MAP_LAYERS, Scene
from scenegym.traffic import offroad_frames, overlapping_pairs
from scenegym.traffic.simulation import TrafficLog
from scenegym.world import generate_scene, n_frames_for

SCENARIOS = ("urban", "highway", "roundabout", "intersection", "parking_merge", "city", "mixed")


def _digest(scene: Scene) -> str:
    h = hashlib.sha256()
    for arr in (scene.boxes, scene.valid, scene.parked, scene.z, scene.classes, scene.actor_ids):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(shapely.to_wkb(scene.drivable))
    return h.hexdigest()


def test_default_scene_is_20_seconds_at_10_hz():
    scene = scenegym.generate_scene("urban", seed=0, preset="cpu")
    assert isinstance(scene, Scene)
    assert scene.n_frames == 200 == n_frames_for(20.0)  # t = 0 .. 19.9 s
    assert scene.dt == 0.1
    f, a = scene.valid.shape
    assert scene.boxes.shape == (f, a, 5)
    assert np.isnan(scene.boxes[~scene.valid]).all() and np.isfinite(scene.boxes[scene.valid]).all()
    assert scene.ego_index == 0 and scene.valid[:, 0].all() and not scene.parked[0]
    # The ego drives through the map.
    travel = np.linalg.norm(np.diff(scene.boxes[:, 0, :2], axis=0), axis=1).sum()
    assert travel > 100.0
    assert set(scene.map.layers) == set(MAP_LAYERS)
    assert len(scene.map.structures) > 0
    assert scene.classes.min() >= 0 and scene.classes.max() < len(ACTOR_CLASSES)
    assert (scene.z[:, 0] == 0).all() and (scene.z[:, 1] > 1.0).all()
    assert len(np.unique(scene.actor_ids)) == a
    assert np.all(np.abs(scene.boxes[scene.valid][:, 4]) <= np.pi + 1e-12)
    np.testing.assert_array_equal(scene.speeds[~scene.valid], np.nan)
    # The box sizes are per actor and constant over time.
    for col in range(a):
        dims = scene.boxes[scene.valid[:, col], col, 2:4]
        assert np.ptp(dims, axis=0).max() == 0.0


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_generates(name):
    scene = generate_scene(name, seed=1, duration_s=2.0)
    assert scene.scenario == name and scene.n_frames == 20
    assert scene.valid[:, scene.ego_index].all()
    assert (~scene.parked).sum() >= 5


def test_deterministic_also_in_a_fresh_process():
    scene = generate_scene("intersection", seed=3, duration_s=3.0)
    again = generate_scene("intersection", seed=3, duration_s=3.0)
    assert _digest(scene) == _digest(again)
    root = str(Path(__file__).resolve().parents[1])
    code = (
        f"import sys; sys.path.insert(0, {root!r}); "
        "from tests.test_world import _digest; from scenegym.world import generate_scene; "
        "print(_digest(generate_scene('intersection', seed=3, duration_s=3.0)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={"PYTHONHASHSEED": "123", "PATH": ""},
    )
    assert out.stdout.strip().splitlines()[-1] == _digest(scene)
    assert _digest(generate_scene("intersection", seed=4, duration_s=3.0)) != _digest(scene)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"scenario": "nowhere"}, ["unknown scenario", "urban"]),
        ({"scenario": "urban", "seed": -1}, ["seed", "non-negative"]),
        ({"scenario": "urban", "seed": 1.5}, ["seed"]),
        ({"scenario": "urban", "preset": "gpu"}, ["preset", "cpu", "paper"]),
        ({"scenario": "urban", "duration_s": 0.0}, ["duration_s", "[0.1, 600]"]),
        ({"scenario": "urban", "duration_s": "long"}, ["duration_s"]),
    ],
)
def test_bad_arguments(kwargs, words):
    with pytest.raises(ValueError) as err:
        generate_scene(**kwargs)
    for w in words:
        assert w in str(err.value)


def max_turn_within(scene: Scene, window_s: float = 3.0) -> float:
    """Largest heading change [deg] of a moving actor within ``window_s`` seconds."""
    w = int(round(window_s / scene.dt))
    best = 0.0
    for a in np.flatnonzero(~scene.parked):
        idx = np.flatnonzero(scene.valid[:, a])
        if len(idx) < 2:
            continue
        h = np.unwrap(scene.boxes[idx, a, 4])
        for k in range(len(idx)):
            j = np.searchsorted(idx, idx[k] + w, "right")
            best = max(best, float(np.abs(h[k:j] - h[k]).max()))
    return float(np.degrees(best))


def check_invariants(scene: Scene) -> None:
    """Collision-free, moving boxes on the drivable region, parked on curbside strips (drivable)
    or in driveways, pull-outs from a parking place onto the road."""
    for f in range(scene.n_frames):
        pairs = overlapping_pairs(scene.boxes[f], scene.valid[f])
        assert len(pairs) == 0, f"boxes {pairs.tolist()} overlap at frame {f}"
    maneuver = scene.metadata["maneuver"]
    log = TrafficLog(
        scene.boxes,
        scene.valid,
        scene.speeds,
        scene.parked,
        scene.classes,
        scene.z[:, 1],
        scene.actor_ids,
        maneuver,
        scene.metadata["kinds"],
    )
    off = offroad_frames(log, scene.drivable)
    assert not off.any(), f"moving actors {np.flatnonzero(off.any(0)).tolist()} leave the road"
    drivable = scene.drivable
    lots = scene.map.layers["parking"]  # driveways and lots; curbside strips are drivable
    paved = shapely.union(drivable, lots)
    for a in np.flatnonzero(scene.parked):
        idx = np.flatnonzero(scene.valid[:, a])
        assert np.ptp(scene.boxes[idx, a], axis=0).max() == 0.0, "parked actors do not move"
        poly = shapely.Polygon(box_corners(scene.boxes[idx[0], a]))
        on_road = poly.difference(drivable).area < 1e-6  # a curbside strip
        in_lot = poly.intersection(drivable).area < 1e-6 and poly.intersects(lots)
        assert on_road or in_lot, "parked actors stand on a curbside strip or in a driveway"
    for a in [i for i, k in enumerate(scene.metadata["kinds"]) if k == "pullout"]:
        idx = np.flatnonzero(scene.valid[:, a])
        c0 = box_corners(scene.boxes[idx[0], a])
        assert shapely.contains_xy(paved.buffer(0.3), c0[:, 0], c0[:, 1]).all(), "starts parked"
        done = idx[~maneuver[idx, a]]
        if len(done):  # the manoeuvre finished within the scene
            c1 = box_corners(scene.boxes[done[0], a])
            assert shapely.contains_xy(drivable, c1[:, 0], c1[:, 1]).all(), "ends on-road"


#: Seeds per scenario of the invariants test: the busy scenarios (pedestrians, cyclists,
#: lights: several seconds a scene) get fewer; benchmarks/bench_realism.py covers more.
INVARIANT_SEEDS = {"urban": 12, "intersection": 12, "city": 10, "mixed": 10}


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_invariants_over_seeds(name):
    turning = name in ("urban", "intersection")
    duration = {"urban": 5.0, "intersection": 4.0, "highway": 2.0}.get(name, 3.0)
    pullouts = 0
    seeds = range(INVARIANT_SEEDS.get(name, 20))
    sharp = []
    for seed in seeds:
        scene = generate_scene(name, seed=seed, duration_s=duration)
        check_invariants(scene)
        assert scene.metadata["repairs"] == 0
        if turning:
            sharp.append(max_turn_within(scene, 3.0) > 60.0)
        pullouts += scene.metadata["kinds"].count("pullout")
    if turning:
        # Most short scenes have a sharp turn. Not every one: after the warm-up, no vehicle is
        # placed in the middle of a turn at the first frame.
        assert sum(sharp) >= 0.75 * len(seeds), f"sharp turns in {sum(sharp)} of {len(seeds)}"
    if name == "parking_merge":
        assert pullouts > 0


def test_pull_outs_go_from_off_road_to_on_road():
    """Pull-outs happen and finish (a pull-out can wait a whole scene for a gap in dense curb-lane
    traffic, so the first seed of a few where one finishes is checked)."""
    finished: list[int] = []
    started = 0
    for seed in (3, 4, 5, 6, 7):
        scene = generate_scene("parking_merge", seed=seed, duration_s=14.0)
        pulls = [i for i, k in enumerate(scene.metadata["kinds"]) if k == "pullout"]
        started += len(pulls)
        check_invariants(scene)
        maneuver, valid = scene.metadata["maneuver"], scene.valid
        finished = [a for a in pulls if (~maneuver[:, a] & valid[:, a]).any()]
        if finished:
            break
    assert started and finished


def test_sensor_attachment():
    scene = generate_scene("roundabout", seed=0, duration_s=1.0)
    if scene.lidar_source is None:
        with pytest.raises(NotImplementedError, match="no sensor"):
            scene.lidar(0)
    else:
        pts = scene.lidar(0)
        assert pts.ndim == 2 and pts.shape[1] == 4 and pts.dtype == np.float32
        assert scene.beam_angles is not None and scene.azimuths is not None
