"""The MultiXNet-style model: rotated IoU/NMS against references, RoI sampling, targets,
decoding, the frame transform, the forward contract and overfitting one batch."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from shapely.geometry import Polygon

from agents.config import LossConfig, ModelConfig
from agents.losses.detection import box_regression_loss, sigmoid_focal_loss
from agents.losses.terms import detection_terms
from agents.model import (
    MultiXNet,
    actor_to_ego,
    box_iou_rotated,
    build_targets,
    decode_boxes,
    encode_boxes,
    nms_rotated,
    nms_rotated_reference,
    rotated_roi_features,
)
from agents.model.detection import detect, feature_cell_centers
from agents.model.roi import roi_sample_points
from scenegym.geometry import Grid, box_corners
from scenegym.presets import get_preset
from scenegym.scene import ACTOR_CLASSES, CLASS_GROUPS

T_F = get_preset("cpu").t_future


def _random_boxes(n: int, seed: int, spread: float = 4.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * spread
    lw = torch.rand(n, 2, generator=g) * 3 + 0.5
    th = torch.rand(n, 1, generator=g) * 2 * math.pi - math.pi
    return torch.cat([xy, lw, th], 1)


def test_rotated_iou_matches_shapely():
    a, b = _random_boxes(40, 0), _random_boxes(30, 1)
    b[0] = a[0]  # identical
    b[1] = a[1]
    b[1, 4] = a[1, 4] + math.pi  # same rectangle, flipped heading
    b[2] = a[2] + torch.tensor([100.0, 0, 0, 0, 0])  # far apart
    iou = box_iou_rotated(a, b).double().numpy()
    pa = [Polygon(c) for c in box_corners(a.double().numpy())]
    pb = [Polygon(c) for c in box_corners(b.double().numpy())]
    ref = np.array(
        [
            [p.intersection(q).area / (p.area + q.area - p.intersection(q).area) for q in pb]
            for p in pa
        ]
    )
    np.testing.assert_allclose(iou, ref, atol=1e-5)
    assert iou[0, 0] == pytest.approx(1.0) and iou[1, 1] == pytest.approx(1.0)
    assert iou[2, 2] == 0.0
    aligned = box_iou_rotated(a[:30], b, pairwise=False).double().numpy()
    np.testing.assert_allclose(aligned, np.diag(ref[:30]), atol=1e-5)


def test_rotated_iou_axis_aligned_closed_form():
    a = torch.tensor([[0.0, 0.0, 4.0, 2.0, 0.0]])
    b = torch.tensor([[1.0, 0.0, 4.0, 2.0, 0.0], [0.0, 0.0, 2.0, 4.0, math.pi / 2]])
    iou = box_iou_rotated(a, b)[0]
    assert iou[0].item() == pytest.approx(6.0 / 10.0, abs=1e-6)
    assert iou[1].item() == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("threshold", [0.05, 0.3, 0.7])
def test_nms_rotated_matches_reference(threshold):
    boxes = _random_boxes(60, 3, spread=12.0)
    # near-duplicates, as neighbouring cells of one object produce
    boxes = torch.cat(
        [boxes, boxes[:20] + 0.05 * torch.randn(20, 5, generator=torch.Generator().manual_seed(5))]
    )
    scores = torch.rand(80, generator=torch.Generator().manual_seed(4))
    keep = nms_rotated(boxes, scores, threshold)
    ref = nms_rotated_reference(boxes, scores, threshold)
    assert keep.tolist() == ref.tolist()
    assert len(keep) < 80  # something was suppressed
    assert nms_rotated(boxes[:0], scores[:0], threshold).numel() == 0
    # Stopping after max_keep kept boxes gives the head of the full result.
    assert nms_rotated(boxes, scores, threshold, max_keep=5).tolist() == ref.tolist()[:5]
    with pytest.raises(ValueError, match="max_keep"):
        nms_rotated(boxes, scores, threshold, max_keep=0)


def test_encode_decode_roundtrip():
    boxes = _random_boxes(20, 5)
    cx, cy = torch.rand(20), torch.rand(20)
    back = decode_boxes(encode_boxes(boxes, cx, cy, 1.6), cx, cy, 1.6)
    torch.testing.assert_close(back[:, :4], boxes[:, :4], atol=1e-5, rtol=1e-5)
    dth = torch.remainder(back[:, 4] - boxes[:, 4] + math.pi, 2 * math.pi) - math.pi
    assert dth.abs().max() < 1e-5


def test_build_targets_against_loop():
    grid = Grid(-20.0, 20.0, -20.0, 20.0, 0.4)
    stride = 4
    shape = (25, 25)
    gt = torch.tensor(
        [
            [[0.0, 0.0, 4.5, 1.9, 0.3], [5.3, -7.1, 10.0, 2.5, 2.0], [30.0, 0.0, 4.0, 2.0, 0.0]],
            [[-3.0, 4.0, 0.5, 0.5, 0.0], [1.0, 1.0, 4.0, 2.0, -1.0], [0.0, 0.0, 0.0, 0.0, 0.0]],
        ]
    )
    valid = torch.tensor([[True, True, True], [True, True, False]])
    assigned, codes = build_targets(gt, valid, grid, stride, shape)
    xs, ys = feature_cell_centers(grid, stride, shape)
    size = stride * grid.cell
    for b in range(2):
        for i in range(shape[0]):
            for j in range(shape[1]):
                best, best_d = -1, math.inf
                for a in range(3):
                    if not valid[b, a]:
                        continue
                    x, y, l, w, th = gt[b, a].tolist()
                    dx, dy = xs[i].item() - x, ys[j].item() - y
                    u = math.cos(th) * dx + math.sin(th) * dy
                    v = -math.sin(th) * dx + math.cos(th) * dy
                    inside = abs(u) <= l / 2 and abs(v) <= w / 2
                    centre = (
                        math.floor((x - grid.x_min) / size) == i
                        and math.floor((y - grid.y_min) / size) == j
                    )
                    if (inside or centre) and dx * dx + dy * dy < best_d:
                        best, best_d = a, dx * dx + dy * dy
                assert assigned[b, i, j].item() == best, (b, i, j)
                if best >= 0:
                    x, y = gt[b, best, 0].item(), gt[b, best, 1].item()
                    assert codes[b, i, j, 0].item() == pytest.approx(
                        (x - xs[i].item()) / size, abs=1e-5
                    )
                    assert codes[b, i, j, 1].item() == pytest.approx(
                        (y - ys[j].item()) / size, abs=1e-5
                    )
    # the small box gets its centre cell; the box outside the grid gets nothing
    assert (assigned[1] == 0).sum() == 1
    assert (assigned[0] == 2).sum() == 0


def test_rotated_roi_features_sample_the_right_points():
    grid = Grid(-20.0, 20.0, -16.0, 16.0, 0.4)
    stride = 2
    h, w = 50, 40
    xs, ys = feature_cell_centers(grid, stride, (h, w))
    # channel 0 = x, channel 1 = y: bilinear sampling of a linear ramp is exact
    feats = torch.stack([xs[:, None].expand(h, w), ys[None, :].expand(h, w)])[None].repeat(
        2, 1, 1, 1
    )
    feats[1] *= 2.0
    rois = torch.tensor(
        [[1.0, 2.0, 4.0, 2.0, 0.7], [-3.0, 0.5, 4.0, 2.0, -2.5], [0.0, 0.0, 1.0, 1.0, 0.0]]
    )
    batch_index = torch.tensor([0, 1, 1])
    kw = dict(front=6.0, back=2.0, half_width=3.0)
    out = rotated_roi_features(feats, rois, batch_index, grid, stride, (5, 4), **kw)
    pts = roi_sample_points(rois, (5, 4), **kw).float()
    scale = torch.tensor([1.0, 2.0, 2.0])[:, None, None]
    torch.testing.assert_close(out[:, 0], pts[..., 0] * scale, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(out[:, 1], pts[..., 1] * scale, atol=1e-4, rtol=1e-4)
    # heading 0.7: the first sample row lies behind the actor, the last ahead of it
    ahead = pts[0, -1].mean(0) - pts[0, 0].mean(0)
    assert torch.allclose(
        ahead / ahead.norm(), torch.tensor([math.cos(0.7), math.sin(0.7)]), atol=1e-5
    )


def test_actor_to_ego():
    rois = torch.tensor([[1.0, 2.0, 4.0, 2.0, math.pi / 2]])
    local = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.1], [0.0, 1.0, -0.2]]])
    out = actor_to_ego(rois, local)
    expected = torch.tensor(
        [
            [1.0, 2.0, 4.0, 2.0, math.pi / 2],
            [1.0, 3.0, 4.0, 2.0, math.pi / 2 + 0.1],
            [0.0, 2.0, 4.0, 2.0, math.pi / 2 - 0.2],
        ]
    )
    torch.testing.assert_close(out[0], expected, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("kind", ["vanilla", "offroad", "ellipse", "point_dtr"])
def test_training_forward_returns_named_finite_terms(tiny_model, synthetic_batch, kind):
    torch.manual_seed(0)
    model = MultiXNet(tiny_model, LossConfig(kind=kind)).train()
    batch = synthetic_batch()
    batch["drivable"][:, :, :100] = 0.0  # half the grid is off-road
    terms = model(batch)
    expected = {"detection", "box", "motion", "trajectory"} | (
        {kind} if kind != "vanilla" else set()
    )
    assert set(terms) == expected
    assert all(torch.isfinite(v) and v.dim() == 0 for v in terms.values())
    sum(terms.values()).backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None]
    assert not missing


def test_eval_forward_shapes_and_channels_last(tiny_model, synthetic_batch):
    torch.manual_seed(0)
    model = MultiXNet(tiny_model).to(memory_format=torch.channels_last).eval()
    out = model(synthetic_batch(b=3))
    assert len(out) == 3
    for det in out:
        k = det["scores"].shape[0]
        assert det["boxes"].shape == (k, 5)
        assert det["trajectories"].shape == (k, T_F, 5)
        if k:
            assert torch.all(det["scores"][:-1] >= det["scores"][1:])
            # box size stays the detected one over the horizon
            torch.testing.assert_close(
                det["trajectories"][..., 2:4], det["boxes"][:, None, 2:4].expand(k, T_F, 2)
            )


def test_bad_input_shapes_raise(tiny_model, synthetic_batch):
    model = MultiXNet(tiny_model).eval()
    batch = synthetic_batch(b=1)
    batch["lidar"] = batch["lidar"][:, :3]
    with pytest.raises(ValueError, match="lidar"):
        model(batch)
    with pytest.raises(ValueError, match="output_stride"):
        ModelConfig(output_stride=8)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="kind"):
        LossConfig(kind="l2")  # type: ignore[arg-type]


def test_overfit_one_batch_lowers_total_loss_90_percent(tiny_model, synthetic_batch):
    torch.manual_seed(0)
    model = MultiXNet(tiny_model, LossConfig(kind="ellipse")).train()
    batch = synthetic_batch(b=2, n_actors=4)
    batch["drivable"][:, :, :40] = 0.0
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        total = sum(model(batch).values())
        first = float(total.detach()) if first is None else first
        opt.zero_grad()
        total.backward()
        opt.step()
    with torch.no_grad():
        last = float(sum(model(batch).values()))
    assert last <= 0.1 * first, (first, last)
    # and the detector now finds the actors
    model.eval()
    det = model(batch)[0]
    gt = batch["gt_boxes"][0, :4]
    iou = box_iou_rotated(det["boxes"][det["scores"] > 0.3], gt)
    assert (iou.max(0).values > 0.5).sum() >= 3


def test_detect_is_class_aware():
    """Two overlapping boxes of different classes both survive NMS; of the same class one does."""
    grid = get_preset("cpu").grid
    stride = 4
    h, w = grid.shape[0] // stride, grid.shape[1] // stride
    logits = torch.full((1, h, w, 3), -20.0)
    codes = torch.zeros(1, h, w, 3, 6)
    codes[..., 2], codes[..., 3] = math.log(4.0), math.log(2.0)
    codes[..., 5] = 1.0  # heading 0
    i, j = h // 2, w // 2
    logits[0, i, j, 0] = 3.0  # a vehicle
    logits[0, i + 1, j, 0] = 2.0  # the same vehicle again (next cell ahead: IoU > 0.2)
    logits[0, i, j, 2] = 1.0  # a cyclist at the same place
    kw = dict(score_threshold=0.05, pre_nms_top_k=50, nms_iou=0.2, max_detections=10)
    scores, boxes, labels = detect(logits, codes, grid, stride, **kw)[0]
    assert labels.tolist() == [0, 2]
    assert torch.all(scores[:-1] >= scores[1:])
    # one class: the old single-class shapes give the same vehicle detections
    s1, b1, l1 = detect(logits[..., 0], codes[..., 0, :], grid, stride, **kw)[0]
    torch.testing.assert_close(s1, scores[labels == 0])
    torch.testing.assert_close(b1, boxes[labels == 0])
    assert l1.tolist() == [0]
    with pytest.raises(ValueError, match="codes"):
        detect(logits, codes[..., :5], grid, stride, **kw)


def test_detection_terms_per_class_targets():
    """A positive cell is positive for its box's class only; with one class the per-class form
    is the single-class loss."""
    torch.manual_seed(0)
    logits = torch.randn(2, 5, 6, 3)
    codes = torch.randn(2, 5, 6, 3, 6)
    assigned = torch.full((2, 5, 6), -1)
    assigned[0, 1, 1], assigned[1, 3, 2] = 0, 1
    cell_classes = torch.zeros_like(assigned)
    cell_classes[1, 3, 2] = 2
    target = torch.randn(2, 5, 6, 6)
    kw = dict(focal_alpha=0.25, focal_gamma=2.0, box_weight=1.0)
    terms = detection_terms(logits, codes, assigned, target, cell_classes=cell_classes, **kw)
    onehot = torch.zeros(2, 5, 6, 3)
    onehot[0, 1, 1, 0] = onehot[1, 3, 2, 2] = 1.0
    want = sigmoid_focal_loss(logits, onehot, 0.25, 2.0).sum() / 2
    torch.testing.assert_close(terms["detection"], want)
    chosen = torch.stack([codes[0, 1, 1, 0], codes[1, 3, 2, 2]])
    pos = torch.stack([target[0, 1, 1], target[1, 3, 2]])
    torch.testing.assert_close(terms["box"], box_regression_loss(chosen, pos) / 2)
    single = detection_terms(logits[..., 0], codes[..., 0, :], assigned, target, **kw)
    per = detection_terms(logits[..., :1], codes[..., :1, :], assigned, target, **kw)
    for key in single:
        torch.testing.assert_close(single[key], per[key])


def test_multiclass_model_labels_and_background(tiny_model, synthetic_batch):
    """Pedestrians and cyclists train their own heads; a vehicle-only model treats them as
    background; eval detections carry CLASS_GROUPS indices."""
    batch = synthetic_batch(b=2, n_actors=6)
    classes = torch.zeros(2, 64, dtype=torch.long)
    classes[:, 1] = ACTOR_CLASSES.index("pedestrian")
    classes[:, 2] = ACTOR_CLASSES.index("cyclist")
    classes[:, 3] = ACTOR_CLASSES.index("bus")
    batch["gt_classes"] = classes
    model = MultiXNet(tiny_model).train()
    labels = model.labels_of(batch)
    assert labels[0, :4].tolist() == [0, 1, 2, 0]
    vehicles = MultiXNet(dataclasses.replace(tiny_model, classes=("vehicle",))).train()
    assert vehicles.labels_of(batch)[0, :4].tolist() == [0, -1, -1, 0]
    assert vehicles.det_head.cls.out_channels == 1 and model.det_head.cls.out_channels == 3
    terms = model(batch)
    assert all(torch.isfinite(v) for v in terms.values())
    model.eval()
    with torch.no_grad():
        for det in model(batch):
            assert det.classes.dtype == torch.int64 and det.classes.shape == det.scores.shape
            assert det.classes.numel() == 0 or 0 <= int(det.classes.min()) <= int(
                det.classes.max()
            ) < len(CLASS_GROUPS)
    with pytest.raises(ValueError, match="classes"):
        ModelConfig(classes=("vehicle", "truck"))


def test_history_occupancy_can_leave_the_ground_bin_out():
    """``skip_bins=1``: a sweep's occupancy ignores its lowest height bin (the ground's returns)
    and keeps the bins above; out-of-range values and a model config asking for more bins than
    a sweep has are errors naming the field."""
    from agents.model.history import history_occupancy
    from scenegym.presets import get_preset

    pr = get_preset("cpu")
    v, th = pr.n_z, pr.t_history
    lidar = torch.zeros(1, v * th, 6, 6)
    lidar[0, 2 * v + 0, 1, 1] = 1.0  # sweep 2, ground bin
    lidar[0, 2 * v + 3, 4, 4] = 1.0  # sweep 2, bin 3 (1.0-1.4 m)
    lidar[0, 0 * v + 0, 2, 2] = 1.0  # sweep 0, ground bin only
    every = history_occupancy(lidar, th)
    above = history_occupancy(lidar, th, skip_bins=1)
    assert every[0, 2, 1, 1] == 1 and every[0, 0, 2, 2] == 1 and every.sum() == 3
    assert above[0, 2, 4, 4] == 1 and above.sum() == 1
    assert torch.equal(history_occupancy(lidar, th, skip_bins=3), above)
    assert history_occupancy(lidar, th, skip_bins=4).sum() == 0
    with pytest.raises(ValueError, match="skip_bins"):
        history_occupancy(lidar, th, skip_bins=v)
    with pytest.raises(ValueError, match="history_skip_bins"):
        ModelConfig(history_roi=True, history_skip_bins=v)
    with pytest.raises(ValueError, match="history_skip_bins"):
        ModelConfig(history_skip_bins=-1)


def test_history_roi_reads_the_actors_own_past_sweeps(tiny_model, synthetic_batch):
    """``history_roi``: the window of sweep t sees a point where it lies in the actor frame
    (a point 4 m behind a car heading +y, in sweep 2 only); the model trains (every parameter
    gets a gradient) and evaluates with it, and the trajectories depend on the history."""
    from agents.model.history import history_occupancy, history_roi
    from scenegym.presets import get_preset

    pr = get_preset("cpu")
    g = pr.grid
    v, th = pr.n_z, pr.t_history
    lidar = torch.zeros(1, v * th, *g.shape)
    x, y = 10.2, -3.8  # a cell centre 4 m behind an actor at (10.2, 0.2) heading +y
    i, j = int((x - g.x_min) / g.cell), int((y - g.y_min) / g.cell)
    lidar[0, 2 * v + 1, i, j] = 1.0  # sweep 2, height bin 1
    occ = history_occupancy(lidar, th)
    assert occ.shape == (1, th, *g.shape) and occ[0, 2, i, j] == 1 and occ.sum() == 1
    roi = torch.tensor([[10.2, 0.2, 4.0, 2.0, math.pi / 2]])
    # one sample per 0.4 m cell centre: u in [-7.8, 4.2], v in [-2.2, 2.2]
    win = history_roi(occ, roi, torch.zeros(1, dtype=torch.long), g, (30, 11),
                      front=4.2, back=7.8, half_width=2.2)  # fmt: skip
    assert win.shape == (1, th, 30, 11)
    assert win[0, [0, 1, 3, 4]].abs().max() == 0
    hot = torch.nonzero(win[0, 2] > 0.5).tolist()
    assert hot == [[9, 5]] and float(win[0, 2, 9, 5]) > 0.99  # u = -4 m, v = 0
    assert float(win[0, 2].sum()) == pytest.approx(1.0, abs=1e-4)

    cfg = dataclasses.replace(tiny_model, history_roi=True, history_samples=(8, 4))
    torch.manual_seed(0)
    model = MultiXNet(cfg, LossConfig(kind="ellipse")).train()
    batch = synthetic_batch()
    terms = model(batch)
    sum(terms.values()).backward()
    assert not [n for n, p in model.named_parameters() if p.grad is None]
    assert any(n.startswith("history.") for n, _ in model.named_parameters())
    model.eval()
    rois = batch["gt_boxes"][0, :3].float()
    idx = torch.zeros(3, dtype=torch.long)
    with torch.no_grad():
        feats, _, _, motion = model.first_stage(batch)
        a = model.predict_trajectories(feats[:1], rois, idx, motion[:1], batch["lidar"][:1])
        b = model.predict_trajectories(
            feats[:1], rois, idx, motion[:1], torch.zeros_like(batch["lidar"][:1])
        )
        assert len(model(batch)) == batch["lidar"].shape[0]
    assert not torch.allclose(a, b)
    with pytest.raises(ValueError, match="history_roi"):
        model.predict_trajectories(feats[:1], rois, idx, motion[:1])


def test_shift_correlation_agrees_with_its_reference_and_finds_the_travel():
    """The vectorised correlation equals the plain loops on random windows (shifts of both
    signs, one beyond the window, an empty sweep); a box that travels 3 samples per sweep peaks
    at 3 t for sweep t, and the encoder's soft-argmax travel reads 3 samples per sweep."""
    from agents.model.history import (
        HistoryEncoder,
        correlation_shifts,
        shift_correlation,
        shift_correlation_reference,
    )

    g = torch.Generator().manual_seed(0)
    w = (torch.rand(3, 4, 10, 5, generator=g) > 0.6).float()
    w[1, 2] = 0  # an empty past sweep: correlation 0
    shifts = (-2, -1, 0, 1, 3, 12)
    fast = shift_correlation(w, shifts)
    ref = shift_correlation_reference(w, shifts)
    assert fast.shape == (3, 3, 6)
    assert torch.allclose(fast.double(), ref, atol=1e-6)
    assert fast[1, 1].abs().max() == 0 and fast[:, :, -1].abs().max() == 0

    su, t_h = 32, 5
    win = torch.zeros(1, t_h, su, 6)
    for t in range(t_h):  # the current sweep's box at u = 20..24; sweep t is 3 t samples back
        win[0, t, 20 - 3 * t : 25 - 3 * t, 1:5] = 1
    shifts = correlation_shifts((su, 6), front=4.0, back=9.0)
    assert shifts[0] < 0 < shifts[-1] and 0 in shifts
    corr = shift_correlation(win, shifts)
    peaks = [shifts[i] for i in corr[0].argmax(-1).tolist()]
    assert peaks == [3, 6, 9, 12]
    enc = HistoryEncoder(t_h, (su, 6), shifts=shifts)
    out = enc(win)
    assert out.shape == (1, enc.out_features)
    travel = out[0, -(t_h - 1) :] * max(abs(s) for s in shifts)
    assert torch.allclose(travel, torch.full((t_h - 1,), 3.0), atol=0.05)
    assert HistoryEncoder(t_h, (su, 6)).out_features == enc.out_features - (t_h - 1) * (
        len(shifts) + 1
    )


def test_history_correlation_trains_and_requires_the_history_roi(tiny_model, synthetic_batch):
    with pytest.raises(ValueError, match="history_correlation requires history_roi"):
        ModelConfig(history_correlation=True)
    cfg = dataclasses.replace(
        tiny_model, history_roi=True, history_samples=(16, 4), history_correlation=True
    )
    torch.manual_seed(0)
    model = MultiXNet(cfg, LossConfig(kind="ellipse")).train()
    assert model.history is not None and model.history.shifts
    terms = model(synthetic_batch())
    sum(terms.values()).backward()
    assert not [n for n, p in model.named_parameters() if p.grad is None]
