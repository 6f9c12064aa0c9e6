import math

import numpy as np
import pytest
import torch

from scenegym.geometry import (
    Grid,
    box_corners,
    box_iou_rotated,
    boxes_world_to_frame,
    frame_to_world,
    wrap_angle,
    wrap_angle_float,
)
from scenegym.presets import PRESETS, LidarConfig, get_preset


def test_grid_shapes_match_presets():
    assert PRESETS["paper"].grid.shape == (938, 625)
    assert PRESETS["cpu"].grid.shape == (200, 200)
    assert PRESETS["paper"].n_z == 16 and PRESETS["cpu"].n_z == 8
    assert (PRESETS["paper"].t_history, PRESETS["paper"].t_future) == (10, 30)
    assert (PRESETS["cpu"].t_history, PRESETS["cpu"].t_future) == (5, 30)


def test_cell_centers_and_index_agree():
    g = Grid(-2.0, 2.0, -1.0, 1.0, 0.5)
    xs, ys = g.cell_centers()
    assert xs.dtype == np.float64 and xs.shape == (8,) and ys.shape == (4,)
    assert xs[0] == pytest.approx(-1.75) and ys[-1] == pytest.approx(0.75)
    i, j, inside = g.cell_index(xs[:, None], ys[None, :])
    assert inside.all()
    assert (i == np.arange(8)[:, None]).all() and (j == np.arange(4)[None, :]).all()
    _, _, inside = g.cell_index(np.array([2.0, -2.01, np.nan]), np.array([0.0, 0.0, 0.0]))
    assert not inside.any()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(x_min=0, x_max=-1, y_min=0, y_max=1, cell=0.1), "x_max"),
        (dict(x_min=0, x_max=1, y_min=0, y_max=1, cell=0), "cell"),
        (dict(x_min=0, x_max=1, y_min=0, y_max=1, cell=float("nan")), "cell"),
    ],
)
def test_grid_rejects_bad_arguments(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Grid(**kwargs)


def test_box_corners_numpy_and_torch_agree():
    boxes = np.array([[1.0, 2.0, 4.0, 2.0, 0.0], [0.0, 0.0, 2.0, 1.0, math.pi / 2]])
    c = box_corners(boxes)
    assert c.shape == (2, 4, 2)
    np.testing.assert_allclose(c[0], [[3, 3], [-1, 3], [-1, 1], [3, 1]])
    np.testing.assert_allclose(c[1], [[-0.5, 1], [-0.5, -1], [0.5, -1], [0.5, 1]], atol=1e-12)
    ct = box_corners(torch.tensor(boxes))
    assert isinstance(ct, torch.Tensor)
    np.testing.assert_allclose(ct.numpy(), c)


def test_wrap_angle_range():
    t = np.array([-math.pi, math.pi, 3 * math.pi, -3.5 * math.pi, 0.1])
    w = wrap_angle(t)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(t), atol=1e-12)
    np.testing.assert_allclose(wrap_angle(torch.tensor(t)).numpy(), w)


def test_wrap_angle_float_is_wrap_angle_bit_for_bit():
    rng = np.random.default_rng(0)
    t = np.concatenate(
        [
            rng.uniform(-40.0, 40.0, 2000),
            np.arange(-8, 9) * math.pi,
            np.arange(-8, 9) * math.pi / 2,
            np.nextafter(np.arange(-4, 5) * math.pi, np.inf),
            np.nextafter(np.arange(-4, 5) * math.pi, -np.inf),
            [0.0, -0.0, 1e-300, -1e-300],
        ]
    )
    got = np.array([wrap_angle_float(x) for x in t])
    np.testing.assert_array_equal(got.view(np.int64), wrap_angle(t).view(np.int64))
    assert isinstance(wrap_angle_float(np.float64(4.0)), float)


def test_frame_round_trip():
    pose = np.array([10.0, -3.0, 0.7])
    box = np.array([[12.0, -1.0, 4.5, 1.9, 0.9]])
    local = boxes_world_to_frame(box, pose)
    np.testing.assert_allclose(frame_to_world(local[:, :2], pose), box[:, :2])
    assert local[0, 4] == pytest.approx(0.2)


def test_presets_lookup_and_lidar_validation():
    assert get_preset("cpu").name == "cpu"
    with pytest.raises(ValueError, match="preset must be one of"):
        get_preset("gpu")
    with pytest.raises(ValueError, match="beam_angles_deg"):
        LidarConfig(beam_angles_deg=())
    with pytest.raises(ValueError, match="beam_angles_deg"):
        LidarConfig(beam_angles_deg=(-5.0, 2.0))
    with pytest.raises(ValueError, match="max_range"):
        LidarConfig(max_range=-1.0)


def test_box_iou_rotated_numpy_and_torch_agree():
    rng = np.random.default_rng(3)
    a = np.c_[rng.uniform(-4, 4, (30, 2)), rng.uniform(0.5, 5, (30, 2)), rng.uniform(-4, 4, 30)]
    b = np.c_[rng.uniform(-4, 4, (20, 2)), rng.uniform(0.5, 5, (20, 2)), rng.uniform(-4, 4, 20)]
    ref = box_iou_rotated(a, b)
    assert ref.shape == (30, 20) and ref.dtype == np.float64 and (ref > 0).mean() > 0.2
    got = box_iou_rotated(torch.from_numpy(a).float(), torch.from_numpy(b).float())
    assert got.dtype == torch.float32 and got.shape == (30, 20)
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-5)
    aligned = box_iou_rotated(a[:20], b, pairwise=False)
    np.testing.assert_allclose(aligned, np.diag(ref[:20]), atol=1e-12)
    with pytest.raises(ValueError, match="pairwise=False needs N == M"):
        box_iou_rotated(a, b, pairwise=False)
    with pytest.raises(ValueError, match=r"\[N, 5\]"):
        box_iou_rotated(a[:, :4], b)


def _shapely_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from shapely.geometry import Polygon

    pa = [Polygon(c) for c in box_corners(a)]
    pb = [Polygon(c) for c in box_corners(b)]
    out = np.zeros((len(pa), len(pb)))
    for i, p in enumerate(pa):
        for j, q in enumerate(pb):
            inter = p.intersection(q).area
            union = p.area + q.area - inter
            out[i, j] = inter / union if union > 0 else 0.0
    return out


def test_box_iou_rotated_matches_shapely_in_float64_on_edge_cases():
    rng = np.random.default_rng(11)
    a = np.c_[rng.uniform(-3, 3, (40, 2)), rng.uniform(0.3, 5, (40, 2)), rng.uniform(-4, 4, 40)]
    b = np.c_[rng.uniform(-3, 3, (40, 2)), rng.uniform(0.3, 5, (40, 2)), rng.uniform(-4, 4, 40)]
    cases = np.array(
        [
            [0.0, 0.0, 4.0, 2.0, 0.0],  # itself
            [0.0, 0.0, 2.0, 1.0, 0.3],  # inside, rotated
            [4.0, 0.0, 4.0, 2.0, 0.0],  # shares an edge: touching, IoU 0
            [2.0, 1.0, 4.0, 2.0, 0.0],  # shares a quarter
            [0.0, 0.0, 4.0, 2.0, math.pi],  # same rectangle, opposite heading
            [0.0, 0.0, 2.0, 2.0, math.pi / 4],  # a diamond across the long sides
            [0.0, 0.0, 0.0, 2.0, 0.0],  # zero area
        ]
    )
    a = np.r_[np.tile([[0.0, 0.0, 4.0, 2.0, 0.0]], (len(cases), 1)), a]
    b = np.r_[cases, b]
    got = box_iou_rotated(a, b)
    np.testing.assert_allclose(got, _shapely_iou(a, b), atol=1e-9)
    assert got[0, 0] == pytest.approx(1.0) and got[0, 1] == pytest.approx(2.0 / 8.0)
    assert got[0, 2] == pytest.approx(0.0, abs=1e-12) and got[0, 3] == pytest.approx(2 / 14)
    assert got[0, 4] == pytest.approx(1.0) and got[0, 6] == 0.0
    pairs = box_iou_rotated(a, b[: len(a)], pairwise=False)
    np.testing.assert_allclose(pairs, np.diag(got), atol=1e-12)
