"""Wang et al.'s differentiable trajectory rasterizer (point DTR) used as a supervised loss:
the box-unaware baseline of the ellipse loss, evaluated by the ellipse loss's window code."""

from __future__ import annotations

import math

import torch

from agents.losses.ellipse.common import UNTRUNCATED_RADIUS, finish, prepare
from agents.losses.ellipse.window import Backend, resolve_backend, window_values
from scenegym.geometry import Grid

__all__ = ["POINT_DTR_SIGMA", "point_dtr"]

POINT_DTR_SIGMA = 1.0
"""Default standard deviation [m] of the isotropic Gaussian of :func:`point_dtr`."""


def point_dtr(
    waypoints: torch.Tensor,
    drivable: torch.Tensor,
    grid: Grid,
    *,
    sigma: float = POINT_DTR_SIGMA,
    gt_inside: torch.Tensor | None = None,
    batch_index: torch.Tensor | None = None,
    backend: Backend = "auto",
) -> torch.Tensor:
    """Wang et al.'s differentiable trajectory rasterizer used as a supervised loss.

    Each waypoint is a point ``(x, y)`` with an isotropic Gaussian of fixed ``sigma``, not
    truncated, times the non-drivable mask: the box-unaware baseline of the ellipse loss. Cells
    beyond ``UNTRUNCATED_RADIUS`` standard deviations are dropped. Box size and heading are
    ignored (no gradient reaches them).

    Args:
        waypoints: ``[N, T, 5]`` ``(x, y, l, w, theta)`` (only ``x, y`` are used) [m].
        drivable: ``[n_x, n_y]`` or ``[B, n_x, n_y]`` drivable mask.
        grid: the BEV grid of ``drivable``.
        sigma: standard deviation of the Gaussian [m], positive.
        gt_inside: ``[N, T]`` multiplier (the paper's I*); None means all 1.
        batch_index: ``[N]`` int, each actor's sample in a ``[B, n_x, n_y]`` ``drivable``.
        backend: as for :func:`agents.losses.ellipse_loss`.

    Returns:
        ``[N, T]`` off-road probability mass per waypoint.
    """
    if (
        isinstance(sigma, bool)
        or not isinstance(sigma, (int, float))
        or not (math.isfinite(sigma) and sigma > 0)
    ):
        raise ValueError(f"point_dtr: sigma must be a positive number [m], got {sigma!r}")
    mask, index, gt_inside, _ = prepare(
        waypoints, drivable, grid, None, gt_inside, batch_index, "point_dtr"
    )
    resolved = resolve_backend(backend, waypoints.device, "point_dtr")
    values = window_values(
        waypoints, mask, index, grid, UNTRUNCATED_RADIUS, resolved, sigma_override=sigma
    )
    return finish(values, gt_inside, waypoints.dtype)
