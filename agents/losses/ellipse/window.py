"""The window-evaluated ellipse loss: backend selection, the autograd function with its
analytic backward pass, and :func:`window_cells`."""

from __future__ import annotations

import typing
from typing import Literal

import torch
from torch.autograd.function import once_differentiable

from agents.losses.ellipse.common import (
    SIGMA_MIN_CELLS,
    UNTRUNCATED_RADIUS,
    compute_dtype,
    sigmas,
    window_sides,
)
from agents.losses.ellipse.window_numba import forward_numba
from agents.losses.ellipse.window_torch import forward_torch
from scenegym.geometry import Grid

__all__ = ["BACKENDS", "Backend", "resolve_backend", "window_cells", "window_values"]

Backend = Literal["auto", "numba", "torch"]
"""Implementation of the window forward pass: ``"numba"`` (the fused CPU kernel), ``"torch"``
(torch ops, any device) or ``"auto"`` (numba for CPU tensors, torch otherwise)."""

BACKENDS: tuple[str, ...] = typing.get_args(Backend)


def resolve_backend(backend: str, device: torch.device, name: str) -> str:
    """``backend`` of a call of ``name`` on ``device`` -> ``"numba"`` or ``"torch"``.

    Raises:
        ValueError: ``backend`` is not one of :data:`BACKENDS`, or ``"numba"`` for tensors
            that are not on the CPU.
    """
    if backend not in BACKENDS:
        raise ValueError(f"{name}: backend must be one of {list(BACKENDS)}, got {backend!r}")
    if backend == "auto":
        return "numba" if device.type == "cpu" else "torch"
    if backend == "numba" and device.type != "cpu":
        raise ValueError(
            f"{name}: backend 'numba' needs CPU tensors, got device {str(device)!r}; "
            "use backend='torch' or 'auto'"
        )
    return backend


class _WindowEllipse(torch.autograd.Function):
    """Window-evaluated ellipse loss with an analytic backward pass: the forward pass reduces
    each window to five moments, from which the gradients with respect to ``x, y, theta``
    follow in closed form, so nothing of window size is kept for the backward."""

    @staticmethod
    def forward(ctx, x, y, theta, sigma_l, sigma_w, mask, sample, grid, r, backend):
        if backend == "numba":
            mass, mom, coeffs = forward_numba(x, y, theta, sigma_l, sigma_w, mask, sample, grid, r)
            mass, mom, coeffs = (torch.from_numpy(a).to(x.dtype) for a in (mass, mom, coeffs))
        else:
            need = any(ctx.needs_input_grad[:3])
            mass, mom, coeffs = forward_torch(
                x, y, theta, sigma_l, sigma_w, mask, sample, grid, r, need
            )
        ctx.save_for_backward(mom, coeffs)
        return mass

    @staticmethod
    @once_differentiable  # the moments are saved without a graph: first order only
    def backward(ctx, grad_out):
        mom, coeffs = ctx.saved_tensors
        sx, sy, sxx, sxy, syy = mom.unbind(-1)
        qa, qb, qc, diff, s2, c2 = coeffs.unbind(-1)
        # value = sum G with G ~ exp(-m^2/2), m^2 = d^T Q d, d = c - mu:
        # dvalue/dmu = sum G Q d ; dvalue/dtheta = -1/2 sum G d^T (dQ/dtheta) d.
        gx = qa * sx + qb * sy
        gy = qb * sx + qc * sy
        gt = -0.5 * diff * (-s2 * sxx + 2.0 * c2 * sxy + s2 * syy)
        return (grad_out * gx, grad_out * gy, grad_out * gt) + (None,) * 7


def window_values(
    waypoints: torch.Tensor,
    mask: torch.Tensor,
    index: torch.Tensor,
    grid: Grid,
    radius: float,
    backend: str,
    sigma_override: float | None = None,
) -> torch.Tensor:
    """``[N, T]`` window sums for validated inputs (:func:`.common.prepare`), truncated at
    Mahalanobis ``radius``; ``backend`` as resolved by :func:`resolve_backend`.

    ``sigma_override``: an isotropic Gaussian of this standard deviation [m] instead of the
    box's, with no gradient to the heading (point DTR).
    """
    n_actors, horizon = waypoints.shape[:2]
    cdt = compute_dtype(waypoints.dtype)
    wp = waypoints.to(cdt).reshape(-1, 5)
    x, y, length, width, theta = wp.unbind(-1)
    if sigma_override is None:
        sigma_l, sigma_w = sigmas(length, width, grid.cell)
    else:
        sigma = max(float(sigma_override), SIGMA_MIN_CELLS * grid.cell)
        sigma_l = sigma_w = torch.full_like(x, sigma).detach()
        theta = theta.detach() * 0.0
    sample = index.repeat_interleave(horizon)
    values = _WindowEllipse.apply(
        x, y, theta, sigma_l, sigma_w, mask, sample, grid, float(radius), backend
    )
    return values.reshape(n_actors, horizon)


def window_cells(waypoints: torch.Tensor, grid: Grid, *, truncation: float | None = 1.0) -> float:
    """Mean number of cells per waypoint that :func:`agents.losses.ellipse_loss` evaluates for
    this call.

    For benchmarks and reports; the dense version evaluates ``n_x * n_y`` per waypoint.

    Args:
        waypoints: ``[N, T, 5]`` as for :func:`agents.losses.ellipse_loss`.
        grid: the BEV grid.
        truncation: as for :func:`agents.losses.ellipse_loss`.

    Returns:
        Cells per waypoint (0.0 for no waypoint).
    """
    wp = waypoints.detach().to(torch.float64).reshape(-1, 5)
    if wp.shape[0] == 0:
        return 0.0
    r = UNTRUNCATED_RADIUS if truncation is None else float(truncation)
    sl, sw = sigmas(wp[:, 2], wp[:, 3], grid.cell)
    c, s = torch.cos(wp[:, 4]), torch.sin(wp[:, 4])
    sxx = (sl * c) ** 2 + (sw * s) ** 2
    syy = (sl * s) ** 2 + (sw * c) ** 2
    det = (sl * sw) ** 2
    total = 0.0
    for along_y, n_p, n_s in ((False, grid.n_x, grid.n_y), (True, grid.n_y, grid.n_x)):
        sel = (syy > sxx) == along_y
        if not bool(sel.any()):
            continue
        pp = (syy if along_y else sxx)[sel]
        ext_p = float((r * torch.sqrt(pp) / grid.cell).max())
        ext_s = float((r * torch.sqrt(det[sel] / pp) / grid.cell).max())
        s_p, s_s = window_sides(ext_p, ext_s, n_p, n_s)
        total += float(sel.sum()) * s_p * s_s
    return total / wp.shape[0]
