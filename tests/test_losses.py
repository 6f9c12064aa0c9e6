"""Tests of agents.losses: the ellipse loss (fast vs dense vs a per-waypoint loop), point DTR,
vanilla and off-road regression losses."""

from __future__ import annotations

import functools
import math
import re

import pytest
import torch

from agents.config import LOSS_KINDS
from agents.losses import (
    BACKENDS,
    K_SIGMA,
    SCENE_TERMS,
    SIGMA_MIN_CELLS,
    TRUNCATION_SLACK,
    ellipse_loss,
    ellipse_loss_dense,
    offroad,
    point_dtr,
    vanilla,
)
from agents.losses.ellipse import window_cells
from scenegym.geometry import Grid
from scenegym.presets import get_preset

GRID = Grid(-6.0, 6.0, -4.0, 5.0, 0.25)  # 48 x 36 cells


@pytest.fixture(params=["numba", "torch"])
def path(request):
    """The backend of the fast version: the fused CPU kernel, and the torch path (used on other
    devices)."""
    return request.param


def _on(fn, backend):
    """``fn`` with ``backend=`` bound (the dense reference has a single implementation)."""
    return fn if fn is ellipse_loss_dense else functools.partial(fn, backend=backend)


def _random_waypoints(n, t, seed, grid=GRID, dtype=torch.float64, spread=1.2):
    g = torch.Generator().manual_seed(seed)
    wp = torch.empty(n, t, 5, dtype=dtype)
    cx, cy = 0.5 * (grid.x_min + grid.x_max), 0.5 * (grid.y_min + grid.y_max)
    hx, hy = 0.5 * (grid.x_max - grid.x_min), 0.5 * (grid.y_max - grid.y_min)
    wp[..., 0] = cx + spread * hx * (2 * torch.rand(n, t, generator=g, dtype=dtype) - 1)
    wp[..., 1] = cy + spread * hy * (2 * torch.rand(n, t, generator=g, dtype=dtype) - 1)
    wp[..., 2] = 1.0 + 4.0 * torch.rand(n, t, generator=g, dtype=dtype)
    wp[..., 3] = 0.6 + 1.6 * torch.rand(n, t, generator=g, dtype=dtype)
    wp[..., 4] = math.pi * (2 * torch.rand(n, t, generator=g, dtype=dtype) - 1)
    return wp


def _random_mask(shape, seed):
    g = torch.Generator().manual_seed(seed)
    # Blobs rather than salt-and-pepper, so the gradients are of a realistic kind.
    coarse = torch.rand(*shape[:-2], shape[-2] // 4 + 1, shape[-1] // 4 + 1, generator=g) > 0.5
    fine = coarse.repeat_interleave(4, -2).repeat_interleave(4, -1)
    return fine[..., : shape[-2], : shape[-1]].to(torch.float64)


def _loop_reference(waypoints, drivable, grid, truncation, gt_inside=None, batch_index=None):
    """A plain per-waypoint loop with explicit matrices (torch.linalg.inv, det) over all cells."""
    xs, ys = grid.cell_centers()
    cx, cy = torch.meshgrid(torch.as_tensor(xs), torch.as_tensor(ys), indexing="ij")
    cells = torch.stack([cx.reshape(-1), cy.reshape(-1)], dim=1)  # [C, 2]
    masks = drivable if drivable.dim() == 3 else drivable[None]
    floor = SIGMA_MIN_CELLS * grid.cell
    rows = []
    for i in range(waypoints.shape[0]):
        b = 0 if batch_index is None else int(batch_index[i])
        nondrivable = 1.0 - masks[b].reshape(-1).to(torch.float64)
        row = []
        for t in range(waypoints.shape[1]):
            x, y, length, width, theta = waypoints[i, t].to(torch.float64)
            sl = torch.clamp(K_SIGMA * length.detach(), min=floor)
            sw = torch.clamp(K_SIGMA * width.detach(), min=floor)
            rot = torch.stack(
                [
                    torch.stack([torch.cos(theta), -torch.sin(theta)]),
                    torch.stack([torch.sin(theta), torch.cos(theta)]),
                ]
            )
            sigma = rot @ torch.diag(torch.stack([sl**2, sw**2])) @ rot.T
            d = cells - torch.stack([x, y])
            m2 = torch.einsum("ci,ij,cj->c", d, torch.linalg.inv(sigma), d)
            dens = torch.exp(-0.5 * m2) / (2 * math.pi * torch.sqrt(torch.linalg.det(sigma)))
            if truncation is None:
                keep = torch.ones_like(m2)
            else:
                keep = (m2 <= truncation**2 * (1 + TRUNCATION_SLACK)).double()
            value = (dens * keep * nondrivable).sum() * grid.cell**2
            if gt_inside is not None:
                value = value * gt_inside[i, t]
            row.append(value)
        rows.append(torch.stack(row))
    return torch.stack(rows)


def _grads(fn, wp, *args, **kwargs):
    w = wp.clone().requires_grad_(True)
    out = fn(w, *args, **kwargs)
    (
        out * torch.linspace(0.5, 1.5, out.numel(), dtype=out.dtype).reshape(out.shape)
    ).sum().backward()
    return out.detach(), w.grad


@pytest.mark.parametrize("truncation", [1.0, 0.5, 2.0, None])
def test_fast_dense_loop_agree(truncation, path):
    wp = _random_waypoints(3, 4, seed=1)
    mask = _random_mask(GRID.shape, seed=2)
    fast, g_fast = _grads(_on(ellipse_loss, path), wp, mask, GRID, truncation=truncation)
    dense, g_dense = _grads(ellipse_loss_dense, wp, mask, GRID, truncation=truncation)
    loop, g_loop = _grads(_loop_reference, wp, mask, GRID, truncation)
    tol = 1e-6 if truncation is not None else 1e-3
    assert fast.shape == (3, 4)
    assert dense.abs().max() > 0.05  # the case is not trivially zero
    torch.testing.assert_close(dense, loop, atol=1e-10, rtol=1e-8)
    torch.testing.assert_close(g_dense, g_loop, atol=1e-10, rtol=1e-8)
    torch.testing.assert_close(fast, dense, atol=tol, rtol=0)
    torch.testing.assert_close(g_fast, g_dense, atol=tol, rtol=0)


def test_analytic_masses():
    """On an all non-drivable grid the value is the Gaussian mass inside the ellipse:
    1 - exp(-r^2 / 2) in 2-D, and 1 without truncation."""
    grid = Grid(-20.0, 20.0, -20.0, 20.0, 0.05)
    mask = torch.zeros(grid.shape, dtype=torch.float64)
    wp = torch.tensor(
        [[[0.3, -0.2, 4.0, 2.0, 0.7], [1.0, 2.0, 6.0, 3.0, -2.5]]], dtype=torch.float64
    )
    for r in (0.5, 1.0, 2.0):
        want = 1.0 - math.exp(-0.5 * r * r)
        for fn in (ellipse_loss, ellipse_loss_dense):
            got = fn(wp, mask, grid, truncation=r)
            torch.testing.assert_close(got, torch.full_like(got, want), atol=2e-3, rtol=0)
    got = ellipse_loss(wp, mask, grid, truncation=None)
    torch.testing.assert_close(got, torch.ones_like(got), atol=1e-4, rtol=0)
    # All drivable: nothing.
    assert ellipse_loss(wp, torch.ones(grid.shape), grid).abs().max() == 0


def _min_boundary_gap(wp, grid, truncation):
    """Smallest |m - truncation| over all cells: gradcheck needs it away from 0."""
    xs, ys = grid.cell_centers()
    cx, cy = torch.meshgrid(torch.as_tensor(xs), torch.as_tensor(ys), indexing="ij")
    x, y, length, width, theta = wp.reshape(-1, 5).T[..., None, None]
    dl = torch.cos(theta) * (cx - x) + torch.sin(theta) * (cy - y)
    dw = -torch.sin(theta) * (cx - x) + torch.cos(theta) * (cy - y)
    m = torch.sqrt((dl / (K_SIGMA * length)) ** 2 + (dw / (K_SIGMA * width)) ** 2)
    return float((m - truncation).abs().min())


@pytest.mark.parametrize("fn", [ellipse_loss, ellipse_loss_dense])
@pytest.mark.parametrize("truncation", [1.0, None])
def test_gradcheck(fn, truncation, path):
    grid = Grid(-3.0, 3.0, -2.0, 2.0, 0.25)
    wp = _random_waypoints(2, 2, seed=5, grid=grid, spread=0.6)
    mask = _random_mask(grid.shape, seed=6)
    if truncation is not None:
        assert _min_boundary_gap(wp, grid, truncation) > 1e-4  # no cell on the truncation edge
    sizes = wp[..., 2:4].clone()
    fn = _on(fn, path)

    def f(xyt):
        full = torch.cat([xyt[..., :2], sizes, xyt[..., 2:]], dim=-1)
        return fn(full, mask, grid, truncation=truncation)

    xyt = torch.cat([wp[..., :2], wp[..., 4:]], dim=-1).requires_grad_(True)
    assert f(xyt).abs().max() > 1e-3
    assert torch.autograd.gradcheck(f, (xyt,), eps=1e-6, atol=1e-7, rtol=1e-4)


@pytest.mark.parametrize("fn", [ellipse_loss, ellipse_loss_dense, point_dtr])
def test_no_gradient_to_length_and_width(fn):
    wp = _random_waypoints(2, 3, seed=7).requires_grad_(True)
    mask = _random_mask(GRID.shape, seed=8)
    fn(wp, mask, GRID).sum().backward()
    assert torch.all(wp.grad[..., 2:4] == 0)
    assert wp.grad[..., :2].abs().max() > 0


def test_batch_index_and_gt_inside(path):
    wp = _random_waypoints(4, 3, seed=9)
    masks = _random_mask((3, *GRID.shape), seed=10)
    index = torch.tensor([2, 0, 2, 1])
    inside = torch.tensor([[1, 0, 1], [1, 1, 1], [0, 0, 1], [1, 1, 0]], dtype=torch.float64)
    fast = _on(ellipse_loss, path)
    for fn in (fast, ellipse_loss_dense):
        got = fn(wp, masks, GRID, batch_index=index, gt_inside=inside)
        for a in range(4):
            want = fn(wp[a : a + 1], masks[index[a]], GRID) * inside[a]
            torch.testing.assert_close(got[a : a + 1], want, atol=1e-12, rtol=0)
        # Actors on different masks really differ (the test would catch a wrong index).
        other = fn(wp, masks, GRID, batch_index=torch.zeros(4, dtype=torch.long))
        assert (other - fn(wp, masks, GRID, batch_index=index)).abs().max() > 1e-3
    loop = _loop_reference(wp, masks, GRID, 1.0, gt_inside=inside, batch_index=index)
    torch.testing.assert_close(
        fast(wp, masks, GRID, batch_index=index, gt_inside=inside), loop, atol=1e-9, rtol=0
    )
    # A [1, n_x, n_y] mask needs no batch_index.
    torch.testing.assert_close(fast(wp, masks[:1], GRID), fast(wp, masks[0], GRID))


def test_degenerate_inputs_finite_and_equal(path):
    mask = _random_mask(GRID.shape, seed=11)
    wp = torch.tensor(
        [
            [
                [0.3, 0.2, 4.0, 2.0, math.pi],
                [0.3, 0.2, 4.0, 2.0, -math.pi],
                [0.1, -0.7, 0.0, 0.0, 0.3],  # zero-sized box
                [1.1, 0.9, 1e-6, 1e-7, -1.0],  # tiny box
                [1e6, -1e6, 4.0, 2.0, 0.5],  # far outside the grid
                [1e20, 3.0, 4.0, 2.0, 0.5],
                [-6.5, 4.8, 4.0, 2.0, 2.0],  # centre just outside, ellipse reaches in
                [0.0, 0.0, 1e4, 1e3, 0.1],  # larger than the grid
            ]
        ],
        dtype=torch.float64,
    )
    mask[:, :] = 1.0
    mask[:20] = 0.0  # x < -1 m is off-road
    for truncation in (1.0, None):
        fast, g_fast = _grads(_on(ellipse_loss, path), wp, mask, GRID, truncation=truncation)
        dense, g_dense = _grads(ellipse_loss_dense, wp, mask, GRID, truncation=truncation)
        assert torch.isfinite(fast).all() and torch.isfinite(g_fast).all()
        assert torch.isfinite(dense).all() and torch.isfinite(g_dense).all()
        torch.testing.assert_close(fast[0, 0], fast[0, 1])  # theta = pi and -pi
        assert fast[0, 4] == 0 and fast[0, 5] == 0 and torch.all(g_fast[0, 4:6] == 0)
        assert fast[0, 6] > 0
        tol = 1e-6 if truncation is not None else 1e-3
        torch.testing.assert_close(fast, dense, atol=tol, rtol=0)
        torch.testing.assert_close(g_fast[0, :5], g_dense[0, :5], atol=tol, rtol=0)
        torch.testing.assert_close(g_fast[0, 6:], g_dense[0, 6:], atol=tol, rtol=0)
    # Tiny boxes keep a bounded mass (the sigma floor), not an infinite spike.
    assert fast[0, 2] <= 1.0 + 1e-9 and fast[0, 3] <= 1.0 + 1e-9


@pytest.mark.parametrize("fn", [ellipse_loss, ellipse_loss_dense, point_dtr])
def test_empty(fn, path):
    wp = torch.zeros(0, 30, 5, requires_grad=True)
    out = _on(fn, path)(wp, torch.zeros(GRID.shape), GRID)
    assert out.shape == (0, 30)
    out.sum().backward()
    assert wp.grad.shape == (0, 30, 5)


def test_low_precision_dtypes(path):
    wp64 = _random_waypoints(3, 5, seed=12)
    mask = _random_mask(GRID.shape, seed=13)
    fast = _on(ellipse_loss, path)
    ref = fast(wp64, mask, GRID)
    for dtype, tol in ((torch.float32, 1e-5), (torch.bfloat16, 3e-2)):
        wp = wp64.to(dtype).requires_grad_(True)
        out = fast(wp, mask.to(torch.uint8), GRID)
        assert out.dtype == dtype
        out.sum().backward()
        assert wp.grad.dtype == dtype and torch.isfinite(wp.grad.float()).all()
        torch.testing.assert_close(out.double(), ref, atol=tol, rtol=tol)
    boolmask = fast(wp64, mask.bool(), GRID)
    torch.testing.assert_close(boolmask, ref)


def test_point_dtr_is_an_isotropic_untruncated_gaussian():
    wp = _random_waypoints(2, 3, seed=14)
    mask = _random_mask(GRID.shape, seed=15)
    sigma = 0.8
    circle = wp.clone()
    circle[..., 2:4] = sigma / K_SIGMA
    want = ellipse_loss_dense(circle, mask, GRID, truncation=None)
    got, grad = _grads(point_dtr, wp, mask, GRID, sigma=sigma)
    torch.testing.assert_close(got, want, atol=1e-4, rtol=0)
    assert torch.all(grad[..., 2:] == 0)  # box size and heading play no part
    with pytest.raises(ValueError, match="sigma"):
        point_dtr(wp, mask, GRID, sigma=0.0)


def test_bad_inputs():
    wp = _random_waypoints(2, 3, seed=16)
    mask = torch.ones(GRID.shape)
    for fn in (ellipse_loss, ellipse_loss_dense):
        with pytest.raises(ValueError, match="waypoints"):
            fn(wp[..., :4], mask, GRID)
        with pytest.raises(ValueError, match="waypoints"):
            fn(wp[0], mask, GRID)
        with pytest.raises(ValueError, match="drivable"):
            fn(wp, torch.ones(GRID.n_x + 1, GRID.n_y), GRID)  # another grid's shape
        with pytest.raises(ValueError, match="drivable"):
            fn(wp, torch.ones(2, 2, *GRID.shape), GRID)
        with pytest.raises(ValueError, match="truncation"):
            fn(wp, mask, GRID, truncation=-1.0)
        with pytest.raises(ValueError, match="truncation"):
            fn(wp, mask, GRID, truncation=float("nan"))
        with pytest.raises(ValueError, match="gt_inside"):
            fn(wp, mask, GRID, gt_inside=torch.ones(2, 4))
        with pytest.raises(ValueError, match="grid"):
            fn(wp, mask, (GRID.x_min, GRID.x_max))
        masks = torch.ones(3, *GRID.shape)
        with pytest.raises(ValueError, match="batch_index"):
            fn(wp, masks, GRID)  # missing
        with pytest.raises(ValueError, match="batch_index"):
            fn(wp, masks, GRID, batch_index=torch.tensor([0, 1, 2]))  # wrong length
        with pytest.raises(ValueError, match="batch_index"):
            fn(wp, masks, GRID, batch_index=torch.tensor([0, 3]))  # out of range
        with pytest.raises(ValueError, match="batch_index"):
            fn(wp, masks, GRID, batch_index=torch.tensor([0.0, 1.0]))
        with pytest.raises(ValueError, match="batch_index"):
            fn(wp, mask, GRID, batch_index=torch.tensor([0, 0]))  # 2-D mask


def _sl1(d, beta=1.0):
    d = abs(d)
    return 0.5 * d * d / beta if d < beta else d - 0.5 * beta


def test_vanilla_hand_computed_and_masked():
    pred = torch.tensor([[[1.0, 2.0, 4.0, 2.0, 0.5], [0.0, 0.0, 4.0, 2.0, 0.0]]])
    gt = torch.tensor([[[1.5, 0.0, 4.5, 1.8, 0.0], [float("nan")] * 5]])
    pred.requires_grad_(True)
    out = vanilla(pred, gt)
    want = (
        _sl1(-0.5)
        + _sl1(2.0)
        + _sl1(-0.5)
        + _sl1(0.2)
        + _sl1(math.sin(0.5))
        + _sl1(math.cos(0.5) - 1.0)
    )
    assert out[0, 0].item() == pytest.approx(want, rel=1e-6)
    assert out[0, 1].item() == 0.0
    out.sum().backward()
    assert torch.isfinite(pred.grad).all() and torch.all(pred.grad[0, 1] == 0)
    valid = torch.tensor([[False, False]])
    assert vanilla(pred, torch.nan_to_num(gt), valid).abs().sum() == 0
    with pytest.raises(ValueError, match="gt"):
        vanilla(pred, gt[:, :1])
    with pytest.raises(ValueError, match="valid"):
        vanilla(pred, gt, torch.ones(2, 2, dtype=torch.bool))


def test_offroad_upweights_xy_of_offroad_false_positives():
    grid = Grid(0.0, 10.0, 0.0, 10.0, 1.0)
    drivable = torch.ones(grid.shape)
    drivable[7:] = 0  # x >= 7 m is off-road
    gt = torch.tensor([[[3.5, 5.5, 4.0, 2.0, 0.0], [4.5, 5.5, 4.0, 2.0, 0.0], [8.5, 5.5, 4, 2, 0]]])
    pred = gt.clone()
    pred[0, 0, 0] = 5.0  # on-road, off its ground truth: not upweighted
    pred[0, 1, 0] = 7.5  # off-road while the ground truth is on-road: upweighted
    pred[0, 2, 0] = 9.2  # off-road, ground truth off-road too: not upweighted
    base = vanilla(pred, gt)
    up = offroad(pred, gt, drivable, grid)
    assert up[0, 0] == base[0, 0] and up[0, 2] == base[0, 2]
    assert up[0, 1].item() == pytest.approx(base[0, 1].item() + 4.0 * _sl1(3.0), rel=1e-6)
    flagged = offroad(pred, gt, drivable, grid, weight=1.0)
    torch.testing.assert_close(flagged, base)


@pytest.mark.parametrize("truncation", [1.0, 3.0, None])
def test_elongated_tilted_boxes(truncation, path):
    """Thin long boxes at many headings: the sheared windows must still cover each ellipse."""
    grid = Grid(-8.0, 8.0, -7.0, 7.0, 0.2)
    theta = torch.linspace(-math.pi, math.pi, 13, dtype=torch.float64)
    wp = torch.stack(
        [
            1.3 * torch.cos(3 * theta),
            0.9 * torch.sin(2 * theta),
            torch.full_like(theta, 9.0),
            torch.full_like(theta, 0.4),
            theta,
        ],
        dim=-1,
    )[None]
    mask = _random_mask(grid.shape, seed=21)
    fast, g_fast = _grads(_on(ellipse_loss, path), wp, mask, grid, truncation=truncation)
    dense, g_dense = _grads(ellipse_loss_dense, wp, mask, grid, truncation=truncation)
    tol = 1e-6 if truncation is not None else 1e-3
    torch.testing.assert_close(fast, dense, atol=tol, rtol=0)
    torch.testing.assert_close(g_fast, g_dense, atol=tol, rtol=0)
    assert dense.min() > 0.01


def test_window_is_local():
    grid = get_preset("paper").grid
    wp = _random_waypoints(4, 5, seed=22, grid=grid)
    wp[..., 2], wp[..., 3] = 4.5, 2.0
    assert window_cells(wp, grid) < grid.n_x * grid.n_y / 300
    assert window_cells(wp, grid, truncation=None) < grid.n_x * grid.n_y / 10
    assert window_cells(wp[:0], grid) == 0.0


def test_numba_and_torch_paths_agree():
    wp = _random_waypoints(5, 6, seed=23)
    masks = _random_mask((2, *GRID.shape), seed=24)
    index = torch.tensor([0, 1, 1, 0, 1])
    out = {}
    for backend in ("numba", "torch"):
        out[backend] = _grads(
            ellipse_loss, wp, masks, GRID, batch_index=index, truncation=1.5, backend=backend
        )
    torch.testing.assert_close(out["numba"][0], out["torch"][0], atol=1e-12, rtol=1e-10)
    torch.testing.assert_close(out["numba"][1], out["torch"][1], atol=1e-12, rtol=1e-10)


def test_backend_keyword():
    wp = _random_waypoints(2, 3, seed=25)
    mask = _random_mask(GRID.shape, seed=26)
    assert BACKENDS == ("auto", "numba", "torch")
    for fn in (ellipse_loss, point_dtr):
        auto = fn(wp, mask, GRID)  # CPU tensors: the numba kernel
        assert torch.equal(auto, fn(wp, mask, GRID, backend="numba"))
        torch.testing.assert_close(auto, fn(wp, mask, GRID, backend="torch"))
        allowed = re.escape("backend must be one of ['auto', 'numba', 'torch'], got 'cuda'")
        with pytest.raises(ValueError, match=allowed):
            fn(wp, mask, GRID, backend="cuda")
        with pytest.raises(ValueError, match="backend 'numba' needs CPU tensors"):
            fn(wp.to("meta"), mask, GRID, backend="numba")


def test_every_loss_kind_has_one_scene_term():
    assert set(SCENE_TERMS) == set(LOSS_KINDS)
    assert SCENE_TERMS["vanilla"] is None
    assert all(callable(SCENE_TERMS[k]) for k in LOSS_KINDS if k != "vanilla")


@pytest.mark.parametrize("truncation", [1.0, 0.5, 2.0])
def test_cells_exactly_on_the_truncation_ellipse(truncation, path):
    """At 45 degrees the ellipse's tips fall exactly on cell centres (m = truncation in exact
    arithmetic): every implementation must count them as inside, whatever its rounding."""
    grid = Grid(-5.0, 5.0, -5.0, 5.0, 0.1)
    xs, _ = grid.cell_centers()
    mask = torch.as_tensor(xs[:, None] <= 0.0).double().expand(grid.shape).contiguous()
    wp = torch.tensor([[[-0.6, 0.0, 4.5, 2.0, math.pi / 4]]], dtype=torch.float64)
    fast = ellipse_loss(wp, mask, grid, truncation=truncation, backend=path)
    dense = ellipse_loss_dense(wp, mask, grid, truncation=truncation)
    loop = _loop_reference(wp, mask, grid, truncation)
    torch.testing.assert_close(fast, dense, atol=1e-12, rtol=0)
    torch.testing.assert_close(dense, loop, atol=1e-12, rtol=0)
