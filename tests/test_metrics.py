"""Tests of agents.metrics on hand-made cases, with shapely as the IoU reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import torch

from agents import metrics
from scenegym.geometry import Grid, box_corners

GRID = Grid(0.0, 10.0, 0.0, 10.0, 1.0)


def _road():
    drivable = np.ones(GRID.shape)
    drivable[7:] = 0  # x >= 7 m is off-road
    return drivable


def test_offroad_center_vs_box_one_corner():
    # Centre on-road at x = 6; only the front-right corner (x = 7.1) crosses into x >= 7.
    box = np.array([6.0, 5.0, 2.0, 1.0, 0.3])
    corners = box_corners(box)
    assert (corners[:, 0] >= 7).sum() == 1
    off_c, valid_c = metrics.offroad(box[None], _road(), GRID, policy="center")
    off_b, valid_b = metrics.offroad(box[None], _road(), GRID, policy="box")
    assert valid_c[0] and valid_b[0]
    assert not off_c[0] and off_b[0]
    # The same as ORFP against an on-road ground truth.
    pred = box[None, None]
    gt = np.array([[[3.0, 5.0, 2.0, 1.0, 0.0]]])
    assert not metrics.orfp(pred, gt, _road(), GRID, policy="center")[0, 0]
    assert metrics.orfp(pred, gt, _road(), GRID, policy="box")[0, 0]


def test_offroad_validity_and_torch():
    boxes = np.array(
        [[8.0, 5.0, 2.0, 1.0, 0.0], [10.5, 5.0, 1.0, 1.0, 0.0], [9.6, 5.0, 2.0, 1.0, 0.0]]
    )
    off, valid = metrics.offroad(boxes, _road(), GRID, policy="center")
    assert list(off) == [True, False, True] and list(valid) == [True, False, True]
    off, valid = metrics.offroad(boxes, _road(), GRID, policy="box")
    assert list(valid) == [True, False, False]  # a corner of the last one is outside the grid
    assert list(off) == [True, False, False]
    off_t, valid_t = metrics.offroad(
        torch.as_tensor(boxes), torch.as_tensor(_road()), GRID, policy="box"
    )
    assert off_t.dtype == torch.bool and off_t.tolist() == [True, False, False]
    # Batched masks.
    masks = np.stack([_road(), np.ones(GRID.shape)])
    off_b, _ = metrics.offroad(boxes, masks, GRID, policy="center", batch_index=np.array([0, 0, 1]))
    assert list(off_b) == [True, False, False]


def test_orfp_out_of_grid_rule():
    road = _road()
    on = [3.0, 5.0, 2.0, 1.0, 0.0]
    off = [8.0, 5.0, 2.0, 1.0, 0.0]
    out = [20.0, 5.0, 2.0, 1.0, 0.0]
    nan = [math.nan] * 5
    pred = np.array(
        [
            [off, out, on, out, off, off],  # t=2 reuses t=1's True; t=4 reuses t=3's False
            [out, off, out, off, on, off],  # t=1 out of grid: False
        ]
    )
    gt = np.array([[on, on, on, on, on, off], [on, on, on, nan, on, on]])
    flags = metrics.orfp(pred, gt, road, GRID, policy="center")
    assert flags.tolist() == [
        [True, True, False, False, True, False],
        [False, True, True, True, False, True],
    ]
    flags_t = metrics.orfp(torch.as_tensor(pred), torch.as_tensor(gt), road, GRID, policy="box")
    assert flags_t.dtype == torch.bool and flags_t.shape == (2, 6)
    avg, at = metrics.orfp_ratios(flags, horizon=6)
    assert avg == pytest.approx(7 / 12) and at == pytest.approx(0.5)


def test_l2():
    pred = np.zeros((2, 3, 5))
    gt = np.zeros((2, 3, 5))
    gt[0, :, 0] = [3.0, 0.0, 6.0]
    gt[1, :, 1] = [0.0, 4.0, 8.0]
    gt[1, 2] = np.nan
    avg, at = metrics.l2(pred, gt, horizon=3)
    assert avg == pytest.approx((3 + 0 + 6 + 0 + 4) / 5) and at == pytest.approx(6.0)
    valid = np.ones((2, 3), dtype=bool)
    valid[0, 2] = False
    avg, at = metrics.l2(pred, np.nan_to_num(gt), valid, horizon=3)
    assert avg == pytest.approx(7 / 5) and at == pytest.approx(0.0)
    with pytest.raises(ValueError, match="horizon"):
        metrics.l2(pred, gt, horizon=4)


def _shapely_iou(a, b):
    pa = shapely.polygons(box_corners(a))
    pb = shapely.polygons(box_corners(b))
    inter = shapely.area(shapely.intersection(pa[:, None], pb[None, :]))
    union = shapely.area(pa)[:, None] + shapely.area(pb)[None, :] - inter
    return inter / union


def test_bev_iou_matches_shapely():
    rng = np.random.default_rng(0)
    n = 80
    a = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(0.3, 5, (n, 2)), rng.uniform(-4, 4, n)]
    b = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(0.3, 5, (n, 2)), rng.uniform(-4, 4, n)]
    b[:10] = a[:10]  # identical
    b[10:20] = a[10:20] + [0, 0, 0, 0, math.pi]  # same box, heading flipped
    b[20:30] = a[20:30] + [0, 0, 0, 0, math.pi / 2]  # crosses
    b[30:40] = a[30:40] * [1, 1, 0.5, 0.5, 1]  # contained
    b[40:50, :2] = a[40:50, :2] + 1e3  # far apart
    iou = metrics.bev_iou(a, b)
    ref = _shapely_iou(a, b)
    assert iou.shape == (n, n)
    np.testing.assert_allclose(iou, ref, atol=1e-9)
    np.testing.assert_allclose(np.diag(iou)[:20], 1.0, atol=1e-12)
    np.testing.assert_allclose(np.diag(iou)[30:40], 0.25, atol=1e-12)
    assert np.all(np.diag(iou)[40:50] == 0)
    assert (ref > 0).mean() > 0.3  # the random part exercises real overlaps
    # Shared edges and corners (touching boxes, axis-aligned halves).
    c = np.array([[0.0, 0.0, 2.0, 2.0, 0.0], [0.0, 0.0, 2.0, 2.0, 0.0]])
    d = np.array([[2.0, 0.0, 2.0, 2.0, 0.0], [0.5, 0.0, 1.0, 2.0, 0.0]])
    np.testing.assert_allclose(metrics.bev_iou(c, d), _shapely_iou(c, d), atol=1e-12)
    assert metrics.bev_iou(np.zeros((0, 5)), b).shape == (0, n)
    with pytest.raises(ValueError, match="boxes_a"):
        metrics.bev_iou(np.zeros((3, 4)), b)


def test_greedy_matching_by_score():
    gt = np.array([[0.0, 0.0, 4.0, 2.0, 0.0], [10.0, 0.0, 4.0, 2.0, 0.0]])
    det = np.array(
        [
            [0.2, 0.0, 4.0, 2.0, 0.0],  # IoU 0.905 with gt 0, low score
            [0.0, 0.0, 4.0, 2.0, 0.0],  # exact gt 0, high score: takes it
            [10.0, 0.0, 4.0, 2.0, 1.5],  # crossing gt 1: IoU < 0.5
            [30.0, 0.0, 4.0, 2.0, 0.0],
        ]
    )
    match = metrics.match_detections(det, np.array([0.5, 0.9, 0.8, 0.7]), gt)
    assert match.tolist() == [-1, 0, -1, -1]
    match = metrics.match_detections(det, np.array([0.95, 0.9, 0.8, 0.7]), gt)
    assert match.tolist() == [0, -1, -1, -1]
    assert metrics.match_detections(det, np.ones(4), np.zeros((0, 5))).tolist() == [-1] * 4


def test_average_precision_and_recall_threshold():
    scores = np.array([0.9, 0.8, 0.7])
    tp = np.array([True, False, True])
    assert metrics.average_precision(scores, tp, 3) == pytest.approx(1 / 3 + (1 / 3) * (2 / 3))
    assert metrics.average_precision(scores, np.ones(3, bool), 3) == pytest.approx(1.0)
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    tp = np.array([True, True, False, True, True, False])
    thr, max_recall = metrics.recall_threshold(scores, tp, 5, target_recall=0.8)
    assert thr == 0.5 and max_recall == pytest.approx(0.8)
    thr, max_recall = metrics.recall_threshold(scores, tp, 6, target_recall=0.8)
    assert thr is None and max_recall == pytest.approx(4 / 6)


def _frame(offset_pred: float):
    gt_boxes = np.array([[2.0, 5.0, 2.0, 1.0, 0.0], [4.0, 2.0, 2.0, 1.0, 0.0]])
    t = 3
    gt_future = np.repeat(gt_boxes[:, None], t, axis=1).copy()
    gt_future[:, :, 0] += np.arange(1, t + 1) * 1.0
    pred = gt_future.copy()
    pred[0, :, 0] += offset_pred  # actor 0 drifts toward x >= 7
    return gt_boxes, gt_future, pred


def test_evaluator_reached_and_not_reached():
    gt_boxes, gt_future, pred = _frame(2.5)
    ev = metrics.Evaluator(GRID, horizon=3)
    # Detection 0 matches gt 0 exactly, detection 1 is a false positive far away.
    det = np.array([gt_boxes[0], [9.0, 9.0, 1.0, 1.0, 0.0]])
    traj = np.stack([pred[0], pred[0]])
    ev.add(det, np.array([0.9, 0.95]), traj, gt_boxes, gt_future, _road())
    res = ev.result()
    assert not res.reached_recall and res.max_recall == pytest.approx(0.5)
    assert res.l2_avg is None and res.box_orfp_3s is None and res.num_tp == 0
    # Second frame: both actors found (recall 3/4 < 0.8); a third frame brings it to 4/5.
    ev.add(gt_boxes.copy(), np.array([0.6, 0.4]), pred, gt_boxes, gt_future, _road())
    assert not ev.result().reached_recall
    ev.add(gt_boxes[:1], np.array([0.3]), pred[:1], gt_boxes[:1], gt_future[:1], _road())
    res = ev.result()
    assert res.reached_recall and res.max_recall == pytest.approx(0.8)
    assert res.score_threshold == pytest.approx(0.3) and res.num_tp == 4
    # Three true positives of actor 0, whose predicted x is 2 + t + 2.5 -> 5.5, 6.5, 7.5 and
    # box front x + 1: centre off-road at t=3 only, box off-road at t=2 and t=3, ground truth
    # on-road. Actor 1 is predicted exactly (its ground truth leaves the road at t=3: no ORFP).
    assert res.ctr_orfp_avg == pytest.approx(3 / 12) and res.ctr_orfp_3s == pytest.approx(3 / 4)
    assert res.box_orfp_avg == pytest.approx(6 / 12) and res.box_orfp_3s == pytest.approx(3 / 4)
    assert res.l2_avg == pytest.approx(2.5 * 9 / 12) and res.l2_3s == pytest.approx(2.5 * 3 / 4)
    want_ap = metrics.average_precision([0.95, 0.9, 0.6, 0.4, 0.3], [0, 1, 1, 1, 1], 5)
    assert res.ap == pytest.approx(want_ap) and 0 < res.ap < 1
    assert set(res.as_dict()) >= {"reached_recall", "max_recall", "box_orfp_3s"}


def test_bad_inputs():
    boxes = np.zeros((2, 5))
    with pytest.raises(ValueError, match="policy"):
        metrics.offroad(boxes, _road(), GRID, policy="corner")
    with pytest.raises(ValueError, match="drivable"):
        metrics.offroad(boxes, np.ones((11, 10)), GRID, policy="box")
    with pytest.raises(ValueError, match="boxes"):
        metrics.offroad(np.zeros((2, 4)), _road(), GRID, policy="box")
    with pytest.raises(ValueError, match="batch_index"):
        metrics.offroad(boxes, np.ones((2, 10, 10)), GRID, policy="box")
    with pytest.raises(ValueError, match="gt"):
        metrics.orfp(np.zeros((2, 3, 5)), np.zeros((2, 4, 5)), _road(), GRID, policy="box")
    with pytest.raises(ValueError, match="target_recall"):
        metrics.Evaluator(GRID, target_recall=0.0)
    with pytest.raises(ValueError, match="pred_traj"):
        metrics.Evaluator(GRID, horizon=3).add(
            boxes, np.ones(2), np.zeros((3, 3, 5)), boxes, np.zeros((2, 3, 5)), _road()
        )
