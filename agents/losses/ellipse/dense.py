"""The dense reference of the ellipse loss: every grid cell for every waypoint, plain autograd
(checkpointed per chunk of waypoints so that its memory stays bounded)."""

from __future__ import annotations

import math

import torch
from torch.utils.checkpoint import checkpoint

from agents.losses.ellipse.common import TRUNCATION_SLACK, compute_dtype, finish, prepare, sigmas
from scenegym.geometry import Grid

__all__ = ["ellipse_loss_dense"]

_DENSE_CHUNK_ELEMENTS = 1 << 23  # grid cells per chunk


def _dense_chunk(
    x: torch.Tensor,
    y: torch.Tensor,
    theta: torch.Tensor,
    sigma_l: torch.Tensor,
    sigma_w: torch.Tensor,
    nondrivable: torch.Tensor,
    xs: torch.Tensor,
    ys: torch.Tensor,
    r2: float | None,
    cell: float,
) -> torch.Tensor:
    """Plain autograd over every cell: inputs ``[P]``, ``nondrivable [P, n_x, n_y]`` -> ``[P]``."""
    dx = xs[None, :, None] - x[:, None, None]  # [P, n_x, 1] m
    dy = ys[None, None, :] - y[:, None, None]  # [P, 1, n_y] m
    c = torch.cos(theta)[:, None, None]
    s = torch.sin(theta)[:, None, None]
    d_long = c * dx + s * dy
    d_lat = -s * dx + c * dy
    sl = sigma_l[:, None, None]
    sw = sigma_w[:, None, None]
    m2 = (d_long / sl) ** 2 + (d_lat / sw) ** 2
    density = torch.exp(-0.5 * m2) / (2.0 * math.pi * sl * sw)
    weight = nondrivable
    if r2 is not None:
        weight = weight * (m2 <= r2).to(density.dtype)
    return (density * weight).sum(dim=(1, 2)) * (cell * cell)


def ellipse_loss_dense(
    waypoints: torch.Tensor,
    drivable: torch.Tensor,
    grid: Grid,
    *,
    truncation: float | None = 1.0,
    gt_inside: torch.Tensor | None = None,
    batch_index: torch.Tensor | None = None,
) -> torch.Tensor:
    """Ellipse loss evaluated on every grid cell (the reference for
    :func:`agents.losses.ellipse_loss`).

    Args:
        waypoints: ``[N, T, 5]`` ``(x, y, l, w, theta)`` in the grid's frame [m, rad].
        drivable: ``[n_x, n_y]`` drivable mask (1 drivable, 0 not), or ``[B, n_x, n_y]``.
        grid: the BEV grid of ``drivable``.
        truncation: Mahalanobis radius of the truncation ellipse; None for no truncation.
        gt_inside: ``[N, T]`` the paper's indicator I*; None means all 1.
        batch_index: ``[N]`` int, each actor's sample in a ``[B, n_x, n_y]`` ``drivable``.

    Returns:
        ``[N, T]`` off-road probability mass per waypoint (dtype of ``waypoints``).

    Raises:
        ValueError: on wrong shapes, a mask of another grid's shape, a negative truncation or a
            bad ``batch_index``; the message names the argument.
    """
    mask, index, gt_inside, truncation = prepare(
        waypoints, drivable, grid, truncation, gt_inside, batch_index, "ellipse_loss_dense"
    )
    n_actors, horizon = waypoints.shape[:2]
    cdt = compute_dtype(waypoints.dtype)
    wp = waypoints.to(cdt).reshape(-1, 5)
    x, y, length, width, theta = wp.unbind(-1)
    sigma_l, sigma_w = sigmas(length, width, grid.cell)
    xs_np, ys_np = grid.cell_centers()
    xs = torch.as_tensor(xs_np, device=wp.device).to(cdt)
    ys = torch.as_tensor(ys_np, device=wp.device).to(cdt)
    sample = index.repeat_interleave(horizon)
    r2 = None if truncation is None else truncation * truncation * (1.0 + TRUNCATION_SLACK)
    per_chunk = max(1, _DENSE_CHUNK_ELEMENTS // (grid.n_x * grid.n_y))
    outputs = []
    for start in range(0, wp.shape[0], per_chunk):
        sl = slice(start, start + per_chunk)
        nondrivable = 1.0 - mask[sample[sl]].to(cdt)
        args = (x[sl], y[sl], theta[sl], sigma_l[sl], sigma_w[sl], nondrivable)
        if torch.is_grad_enabled() and wp.requires_grad:
            out = checkpoint(_dense_chunk, *args, xs, ys, r2, grid.cell, use_reentrant=False)
        else:
            out = _dense_chunk(*args, xs, ys, r2, grid.cell)
        outputs.append(out)
    values = torch.cat(outputs) if outputs else wp.new_zeros(0) + 0.0 * wp.sum()
    return finish(values.reshape(n_actors, horizon), gt_inside, waypoints.dtype)
