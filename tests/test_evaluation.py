"""The evaluation harness: vector-map compliance metrics on hand-made cases, the kinematic
baselines, the paired scene bootstrap and the Evaluator's baselines, subsets and records."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from scenegym import baselines, bootstrap, compliance, evaluation
from scenegym.geometry import Grid

# A straight road y in [-4, 4], x in [-50, 50] (world frame).
ROAD = shapely.box(-50.0, -4.0, 50.0, 4.0)
GRID = Grid(-20.0, 20.0, -20.0, 20.0, 0.5)


def _raster(grid: Grid = GRID) -> np.ndarray:
    """The road on ``grid`` (identity ego pose): cells whose centre has |y| <= 4."""
    ys = grid.y_min + (np.arange(grid.n_y) + 0.5) * grid.cell
    return np.repeat((np.abs(ys) <= 4.0)[None, :], grid.n_x, axis=0).astype(np.float32)


def test_signed_distance_and_contains_on_hand_cases() -> None:
    vmap = compliance.VectorMap(ROAD)
    pts = np.array([[0.0, 0.0], [0.0, 3.0], [0.0, 4.0], [0.0, 5.5], [60.0, 0.0]])
    np.testing.assert_allclose(vmap.signed_distance(pts), [-4.0, -1.0, 0.0, 1.5, 10.0])
    np.testing.assert_array_equal(vmap.contains(pts), [True, True, True, False, False])
    # The same point seen from an ego frame at (10, 0) rotated by 90 degrees: ego (a, b) is
    # world (10 - b, a).
    ego = vmap.at([10.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(ego.signed_distance([[5.5, 10.0]]), [1.5], atol=1e-9)
    with pytest.raises(ValueError, match="drivable"):
        compliance.VectorMap(shapely.LineString([(0, 0), (1, 1)]))


def test_dac_edge_distance_and_offroad_trajectory() -> None:
    vmap = compliance.VectorMap(ROAD)
    # 4 m x 2 m boxes along x: centred on the road; corners 0.2 m over the edge; 0.5 m over.
    boxes = np.array(
        [[0.0, 0.0, 4.0, 2.0, 0.0], [0.0, 3.2, 4.0, 2.0, 0.0], [0.0, 3.5, 4.0, 2.0, 0.0]]
    )
    np.testing.assert_allclose(compliance.edge_distance(boxes, vmap), [-3.0, 0.2, 0.5], atol=1e-9)
    np.testing.assert_array_equal(compliance.dac(boxes, vmap), [True, True, False])
    np.testing.assert_array_equal(compliance.dac(boxes, vmap, tolerance=0.1), [True, False, False])
    # A rotated box: 4 x 2 at 90 degrees centred at y = 2 spans y in [0, 4]: on the edge.
    assert compliance.edge_distance([[0.0, 2.0, 4.0, 2.0, math.pi / 2]], vmap)[0] == pytest.approx(
        0.0, abs=1e-9
    )
    traj = np.zeros((2, 3, 5))
    traj[:, :, 0] = [10.0, 20.0, 30.0]
    traj[1, 2, 1] = 6.0  # the last centre of the second trajectory leaves the road
    np.testing.assert_array_equal(compliance.offroad_trajectory(traj, vmap), [False, True])
    valid = np.array([[True, True, True], [True, True, False]])
    np.testing.assert_array_equal(compliance.offroad_trajectory(traj, vmap, valid), [False, False])
    with pytest.raises(ValueError, match="tolerance"):
        compliance.dac(boxes, vmap, tolerance=-1.0)
    with pytest.raises(ValueError, match="boxes"):
        compliance.edge_distance(np.zeros((2, 4)), vmap)


def test_constant_velocity_and_turn_rate_rollouts() -> None:
    box = np.array([[1.0, 2.0, 4.0, 2.0, 0.3]])
    cv = baselines.constant_velocity(box, [[3.0, -1.0]], 20, 0.1)
    assert cv.shape == (1, 20, 5)
    np.testing.assert_allclose(cv[0, -1, :2], [1.0 + 3.0 * 2.0, 2.0 - 1.0 * 2.0])
    np.testing.assert_allclose(cv[0, :, 2:], np.repeat(box[:, 2:], 20, axis=0))
    # CTRV: a quarter circle of radius r = v / w in t = (pi / 2) / w.
    v, w = 5.0, 0.5
    t_end = (math.pi / 2) / w
    steps = 100
    ctrv = baselines.constant_turn_rate(
        [[0.0, 0.0, 4.0, 2.0, 0.0]], [[v, 0.0]], [w], steps, t_end / steps
    )
    r = v / w
    np.testing.assert_allclose(ctrv[0, -1, :2], [r, r], atol=1e-9)
    assert ctrv[0, -1, 4] == pytest.approx(math.pi / 2)
    # Without a yaw rate CTRV is constant velocity; the step agrees with a fine Euler rollout.
    np.testing.assert_allclose(
        baselines.constant_turn_rate(box, [[3.0, -1.0]], [0.0], 20, 0.1), cv, atol=1e-12
    )
    x = np.zeros(2)
    phi = 0.2
    for _ in range(10_000):
        x += 0.0003 * v * np.array([math.cos(phi), math.sin(phi)])
        phi += 0.0003 * w
    euler = baselines.constant_turn_rate(
        [[0.0, 0.0, 4.0, 2.0, 0.0]], [[v * math.cos(0.2), v * math.sin(0.2)]], [w], 1, 3.0
    )
    np.testing.assert_allclose(euler[0, 0, :2], x, atol=5e-3)
    with pytest.raises(ValueError, match="velocity"):
        baselines.constant_velocity(box, np.zeros((2, 2)), 3)


def _scene_terms(rng: np.random.Generator, scale: float, n_scenes: int = 60):
    """Per-scene totals of a metric whose per-actor values are ``scale`` times a shared draw
    (paired: the same actors in the same scenes), times noise of mean 1: the true ratio is
    ``scale``."""
    base = rng.gamma(2.0, 1.0, size=(n_scenes, 20))
    a = base * scale * rng.lognormal(-0.02, 0.2, size=base.shape)
    ones = np.ones(n_scenes) * 20
    return (a.sum(axis=1), ones), (base.sum(axis=1), ones)


def test_bootstrap_recovers_a_known_difference() -> None:
    rng = np.random.default_rng(3)
    a, b = _scene_terms(rng, 0.5)
    out = bootstrap.ratio_interval(a, b, resamples=2000, seed=1)
    lo, hi = out["ci95"]
    true = 0.5
    assert abs(out["mean"] - true) < 0.03 and lo < true < hi and hi < 0.6
    assert out["resamples"] == 2000 and out["dropped"] == 0
    # No difference: the interval holds 1.
    a, b = _scene_terms(rng, 1.0)
    lo, hi = bootstrap.ratio_interval(a, b, resamples=1000, seed=2)["ci95"]
    assert lo < 1.0 < hi


def test_bootstrap_interval_covers_the_true_ratio() -> None:
    """Over many simulated test sets, the 95% interval holds the true ratio about 95% of the
    time (the scenes are the independent unit; the true ratio is 0.7)."""
    rng = np.random.default_rng(0)
    hits = 0
    trials = 150
    for k in range(trials):
        a, b = _scene_terms(rng, 0.7, n_scenes=40)
        lo, hi = bootstrap.ratio_interval(a, b, resamples=400, seed=k)["ci95"]
        hits += lo <= 0.7 <= hi
    assert 0.88 <= hits / trials <= 0.995


def test_scene_totals_and_bad_inputs() -> None:
    num, den = bootstrap.scene_totals([0, 2, 2], [1.0, 2.0, 3.0], [1, 1, 2], 4)
    np.testing.assert_allclose(num, [1.0, 0.0, 5.0, 0.0])
    np.testing.assert_allclose(den, [1.0, 0.0, 3.0, 0.0])
    with pytest.raises(ValueError, match="scene values"):
        bootstrap.scene_totals([5], [1.0], [1.0], 4)
    with pytest.raises(ValueError, match="resamples"):
        bootstrap.ratio_interval((num, den), (num, den), resamples=0)
    with pytest.raises(ValueError, match="same S scenes"):
        bootstrap.ratio_interval((num, den), (num[:2], den[:2]))
    # A reference of zero everywhere: the ratio is undefined, said so.
    out = bootstrap.ratio_interval((num, den), (np.zeros(4), den), resamples=10)
    assert out["mean"] is None and out["ci95"] == [None, None] and out["dropped"] == 10


def _frame():
    """Two actors on the road (world = ego frame): actor 0 drives along x at 10 m/s, actor 1 is
    parked. Returns boxes, futures (T = 30), velocities."""
    t = 30
    gt = np.array([[0.0, 0.0, 4.0, 2.0, 0.0], [5.0, 2.0, 4.0, 2.0, 0.0]])
    fut = np.repeat(gt[:, None], t, axis=1).copy()
    fut[0, :, 0] += 1.0 * np.arange(1, t + 1)  # 10 m/s
    vel = np.array([[10.0, 0.0], [0.0, 0.0]])
    return gt, fut, vel


def test_evaluator_reports_baselines_subsets_compliance_and_records() -> None:
    gt, fut, vel = _frame()
    ev = evaluation.Evaluator(GRID, horizon=30)
    vmap = compliance.VectorMap(ROAD, pose=[0.0, 0.0, 0.0])
    pred = fut.copy()
    pred[0, :, 1] += np.linspace(0.0, 6.0, 30)  # the moving actor drifts off the road (y > 4)
    oracle = fut.copy()
    ev.add(
        gt,
        np.array([0.9, 0.8]),
        pred,
        gt,
        fut,
        _raster(),
        gt_velocity=vel,
        gt_yaw_rate=np.zeros(2),
        vector_map=vmap,
        oracle_traj=oracle,
        scene=3,
    )
    res = ev.result()
    assert res.reached_recall and res.num_tp == 2
    assert res.l2_3s == pytest.approx(6.0 / 2)
    # The drifting actor's 3 s box is at y = 6 +- 1: 3 m outside; the parked one complies.
    assert res.dac_3s == pytest.approx(0.5) and res.offroad_traj == pytest.approx(0.5)
    assert res.edge_dist_3s == pytest.approx((3.0 + -1.0) / 2)
    # Constant velocity from the true track is exact here.
    cv = res.baselines["constant_velocity"]
    assert cv["l2_3s"] == pytest.approx(0.0, abs=1e-9) and cv["box_orfp_3s"] == 0.0
    assert res.baselines["constant_turn_rate"]["l2_avg"] == pytest.approx(0.0, abs=1e-9)
    moving = res.subsets["moving"]
    assert moving["num_tp"] == 1 and moving["model"]["l2_3s"] == pytest.approx(6.0)
    by_man = res.subsets["by_manoeuvre"]
    assert list(by_man) == list(evaluation.MANOEUVRES)
    assert by_man["straight"]["num_tp"] == 1 and by_man["straight"]["model"]["l2_3s"] == 6.0
    assert by_man["static"]["num_tp"] == 1 and by_man["static"]["model"]["l2_3s"] == 0.0
    assert by_man["turn"]["num_tp"] == 0 and by_man["turn"]["model"]["l2_3s"] is None
    assert res.oracle is not None and res.oracle["l2_avg"] == pytest.approx(0.0)
    assert res.ground_truth["dac_3s"] == 1.0 and res.ground_truth["offroad_traj"] == 0.0
    rec = ev.records()
    np.testing.assert_array_equal(rec["gt_scene"], [3, 3])
    np.testing.assert_array_equal(rec["gt_moving"], [True, False])
    assert [evaluation.MANOEUVRES[m] for m in rec["gt_manoeuvre"]] == ["straight", "static"]
    np.testing.assert_array_equal(np.sort(rec["tp_gt"]), [0, 1])
    for key in evaluation.METRICS:
        num, den = rec[f"tp/{key}/num"], rec[f"tp/{key}/den"]
        assert num.sum() / den.sum() == pytest.approx(getattr(res, key))
    assert rec["constant_velocity/l2_3s/num"].shape == (2,)
    assert set(res.as_dict()) >= {"baselines", "subsets", "oracle", "dac_3s", "ground_truth"}
    # per waypoint: the drift is 6 t / 29 m on one of two actors; at the horizon the curves are
    # the @3s metrics
    curves = res.by_horizon
    assert [len(c) for c in curves.values()] == [30, 30, 30]
    np.testing.assert_allclose(curves["l2"], np.linspace(0.0, 6.0, 30) / 2)
    assert curves["l2"][-1] == pytest.approx(res.l2_3s)
    assert curves["box_orfp"][-1] == pytest.approx(res.box_orfp_3s)
    assert curves["ctr_orfp"][-1] == pytest.approx(res.ctr_orfp_3s)
    assert curves["box_orfp"][0] == 0.0 and max(curves["box_orfp"]) == 0.5


def test_evaluator_without_recall_has_no_prediction_metrics() -> None:
    gt, fut, vel = _frame()
    ev = evaluation.Evaluator(GRID, horizon=30)
    ev.add(gt[:1], np.array([0.9]), fut[:1], gt, fut, _raster(), gt_velocity=vel)
    res = ev.result()
    assert not res.reached_recall and res.l2_3s is None and res.dac_3s is None
    assert res.baselines == {} and res.subsets == {}
    assert ev.records()["tp_gt"].size == 0
    with pytest.raises(ValueError, match="gt_velocity"):
        ev.add(gt, np.ones(2), fut, gt, fut, _raster(), gt_velocity=np.zeros((3, 2)))


def test_moving_actors_uses_the_last_known_waypoint() -> None:
    gt, fut, _ = _frame()
    valid = np.ones((2, 30), bool)
    valid[0, 5:] = False  # known for 0.5 s only: 5 m moved
    np.testing.assert_array_equal(evaluation.moving_actors(gt, fut, valid, 30), [True, False])
    valid[0, 1:] = False  # 1 m at t = 1: not more than 1 m
    np.testing.assert_array_equal(evaluation.moving_actors(gt, fut, valid, 30), [False, False])


def test_manoeuvres_on_hand_made_tracks() -> None:
    """Six actors, one per manoeuvre: parked; moving out of a space off the road; straight on;
    a 30-degree curve; a 90-degree turn; a 180-degree U-turn (heading at the last known
    waypoint when the track ends before 3 s). The Evaluator's centre test on the raster and
    on the vector map agree."""
    t = 30
    gt = np.zeros((6, 5))
    gt[:, 2:4] = (4.0, 2.0)
    gt[1, 1] = 6.0  # off the road (|y| > 4)
    fut = np.repeat(gt[:, None], t, axis=1).copy()
    for a in range(1, 6):
        fut[a, :, 0] += 0.5 * np.arange(1, t + 1)
    fut[3, :, 4] = np.radians(30.0)
    fut[4, :, 4] = np.radians(-90.0)
    fut[5, :, 4] = np.radians(170.0)
    fut[5, 20:, 4] = np.radians(-178.0)  # past the track's end: not seen
    valid = np.ones((6, t), bool)
    valid[5, 20:] = False
    names = ["static", "from_off_road", "straight", "curve", "turn", "u_turn"]
    road = np.abs(gt[:, 1]) <= 4.0
    cats = evaluation.manoeuvres(gt, fut, valid, 30, road)
    assert [evaluation.MANOEUVRES[c] for c in cats] == names
    ev = evaluation.Evaluator(GRID, horizon=30)
    vmap = compliance.VectorMap(ROAD, pose=[0.0, 0.0, 0.0])
    np.testing.assert_array_equal(ev.gt_manoeuvres(gt, fut, valid, _raster()), cats)
    np.testing.assert_array_equal(ev.gt_manoeuvres(gt, fut, valid, None, vmap), cats)
    # Either side of the bounds; a parked actor off the road is static.
    fut[3, :, 4] = np.radians(10.5)
    fut[4, :, 4] = np.radians(44.5)
    cats = evaluation.manoeuvres(gt, fut, valid, 30, np.zeros(6, bool))
    assert [evaluation.MANOEUVRES[c] for c in cats] == ["static"] + ["from_off_road"] * 5
    cats = evaluation.manoeuvres(gt, fut, valid, 30, np.ones(6, bool))
    assert [evaluation.MANOEUVRES[c] for c in cats][3:5] == ["curve", "curve"]
    fut[3, :, 4] = np.radians(9.5)
    fut[4, :, 4] = np.radians(-45.5)
    cats = evaluation.manoeuvres(gt, fut, valid, 30, np.ones(6, bool))
    assert [evaluation.MANOEUVRES[c] for c in cats][3:5] == ["straight", "turn"]
    with pytest.raises(ValueError, match="on_road"):
        evaluation.manoeuvres(gt, fut, valid, 30, np.ones(5, bool))


def test_constant_velocity_from_detection_starts_at_the_detected_box() -> None:
    """The ``constant_velocity_from_detection`` baseline rolls the true velocity out from each
    true positive's detected box: detections 0.5 m off the truth give l2 = 0.5 m at every
    horizon where constant velocity from the true box is exact."""
    gt, fut, vel = _frame()
    ev = evaluation.Evaluator(GRID, horizon=30)
    det = gt.copy()
    det[:, 0] += 0.5  # still IoU > 0.5
    ev.add(det, np.array([0.9, 0.8]), fut, gt, fut, _raster(), gt_velocity=vel)
    res = ev.result()
    assert res.num_tp == 2
    assert res.baselines["constant_velocity"]["l2_3s"] == pytest.approx(0.0, abs=1e-9)
    from_det = res.baselines[evaluation.FROM_DETECTION]
    assert from_det["l2_3s"] == pytest.approx(0.5) and from_det["l2_avg"] == pytest.approx(0.5)
    assert res.subsets["moving"][evaluation.FROM_DETECTION]["l2_3s"] == pytest.approx(0.5)
    # The records carry it per true positive, and the comparison pools it from them (two
    # "seeds" of these records: still 0.5 m; on the moving actor alone too).
    from agents.pooling import pooled_baselines

    rec = ev.records()
    num, den = rec["tp_from_detection/l2_3s/num"], rec["tp_from_detection/l2_3s/den"]
    assert num.shape == rec["tp_gt"].shape and num.sum() / den.sum() == pytest.approx(0.5)
    pooled = pooled_baselines([rec, rec])
    assert pooled[evaluation.FROM_DETECTION]["l2_3s"] == pytest.approx(0.5)
    assert pooled["constant_velocity"]["l2_3s"] == pytest.approx(0.0, abs=1e-9)
    moving = pooled_baselines([rec], subset="moving")[evaluation.FROM_DETECTION]
    assert moving["l2_3s"] == pytest.approx(0.5)
    assert evaluation.FROM_DETECTION not in pooled_baselines([rec], subset="every_actor")
    old = {k: v for k, v in rec.items() if not k.startswith("tp_from_detection/")}
    assert evaluation.FROM_DETECTION not in pooled_baselines([old])  # records before it


def test_frame_scoring_in_one_call_equals_one_call_per_prediction_set() -> None:
    """``Evaluator.add`` scores all of a frame's prediction sets in one call: the same rows as
    :func:`score_predictions` on each set alone (rows are independent), empty sets included."""
    rng = np.random.default_rng(3)
    vmap = compliance.VectorMap(ROAD)
    parts = {}
    for name, n in (("a", 5), ("empty", 0), ("b", 3)):
        pred = np.zeros((n, 6, 5))
        pred[..., 0] = rng.uniform(-15, 15, (n, 1)) + np.arange(6) * rng.uniform(0, 2, (n, 1))
        pred[..., 1] = rng.uniform(-7, 7, (n, 1)) + np.arange(6) * rng.uniform(-1, 1, (n, 1))
        pred[..., 2], pred[..., 3] = 4.5, 1.9
        pred[..., 4] = rng.uniform(-0.5, 0.5, (n, 1))
        gt = pred + rng.normal(0, 1.0, pred.shape) * np.array([1, 1, 0, 0, 0.1])
        valid = rng.random((n, 6)) > 0.2
        parts[name] = (pred, gt, valid)
    got = evaluation._score_parts(parts, _raster(), GRID, 6, vmap)
    assert list(got) == list(parts)
    for name, (pred, gt, valid) in parts.items():
        want = evaluation.score_predictions(
            pred, gt, valid, _raster(), GRID, horizon=6, vector_map=vmap
        )
        for field in ("err", "ctr", "box", "dac", "offroad", "edge"):
            np.testing.assert_array_equal(getattr(got[name], field), getattr(want, field))
    assert got["a"].box.any() or got["b"].box.any() or got["a"].dac.min() < 1  # not all trivial
