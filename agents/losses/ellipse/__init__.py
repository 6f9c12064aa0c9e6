"""The ellipse loss: a box-aware differentiable trajectory rasterizer (BDTR) times the
non-drivable mask (Cui et al., ICRA 2021; DESIGN.md section 6).

Per waypoint ``s = (x, y, l, w, theta)`` and grid cell centre ``c``::

    value(s) = sum_c N(c - mu; 0, Sigma) * 1[m(c) <= truncation] * (1 - D(c)) * cell^2
    Sigma    = R(theta) diag((k l)^2, (k w)^2) R(theta)^T,   k = sqrt(2) / 2
    m(c)^2   = (c - mu)^T Sigma^-1 (c - mu)

so the value is the Gaussian probability mass (inside the truncation ellipse) that falls on
non-drivable cells. Gradients reach ``x``, ``y`` and ``theta`` only: ``l`` and ``w`` are detached,
as in the paper, so the model cannot lower the loss by shrinking its boxes.

Two implementations share this contract:

* :func:`ellipse_loss_dense` (:mod:`.dense`) evaluates every grid cell for every waypoint with
  plain autograd (checkpointed per chunk of waypoints so that its memory stays bounded). It is
  the reference.
* :func:`ellipse_loss` (:mod:`.window`) evaluates only a local window of cells around each
  waypoint. Waypoints are split into two groups by the axis along which their ellipse is longer
  (x or y, the "primary" axis p; the other is s). A window has ``S_p`` rows of the primary axis
  around the centre and, in each row, ``S_s`` cells centred on the ellipse's centre line in that
  row, so it follows the tilt of the ellipse (about half the cells of its bounding box). ``S_p``
  and ``S_s`` are fixed per call and group from the largest extent of the truncation ellipse
  (``r sqrt(Sigma_pp)`` and ``r / sqrt(Q_ss)``). The backward pass is analytic: the forward
  pass reduces each window to five moments, from which the gradients with respect to
  ``x, y, theta`` follow in closed form, so nothing of window size is kept for the backward.
  (First-order gradients only: a double backward raises.) Two backends compute the forward
  pass, chosen by ``backend=``: ``"numba"`` (:mod:`.window_numba`, a fused CPU kernel that
  walks the windows in one pass, skipping drivable and truncated cells before the exponential)
  and ``"torch"`` (:mod:`.window_torch`, batched torch ops on any device); ``"auto"`` picks
  numba for CPU tensors. Tests compare the two.

Numerical choices (applied identically in all implementations):

* Each standard deviation is clamped from below at ``SIGMA_MIN_CELLS * cell`` (a tenth of a
  cell), so that a tiny or zero-sized box keeps a finite density and finite gradients instead of
  an infinite spike inside one cell. Real boxes (tens of centimetres and more) are unaffected.
* ``truncation=None`` (no truncation): the dense version sums over the whole grid; the fast
  version drops cells beyond Mahalanobis radius ``UNTRUNCATED_RADIUS`` (5), which loses at most
  ``exp(-12.5) ~ 4e-6`` of the mass for boxes larger than a cell.
* Half-precision inputs (float16, bfloat16) are computed in float32 and the result is cast back:
  cell coordinates of a 150 m grid are not representable to a cell in half precision.
"""

from __future__ import annotations

import torch

from agents.losses.ellipse.common import (
    K_SIGMA,
    SIGMA_MIN_CELLS,
    TRUNCATION_SLACK,
    UNTRUNCATED_RADIUS,
    finish,
    prepare,
)
from agents.losses.ellipse.dense import ellipse_loss_dense
from agents.losses.ellipse.window import (
    BACKENDS,
    Backend,
    resolve_backend,
    window_cells,
    window_values,
)
from scenegym.geometry import Grid

__all__ = [
    "BACKENDS",
    "K_SIGMA",
    "SIGMA_MIN_CELLS",
    "TRUNCATION_SLACK",
    "UNTRUNCATED_RADIUS",
    "Backend",
    "ellipse_loss",
    "ellipse_loss_dense",
    "window_cells",
]


def ellipse_loss(
    waypoints: torch.Tensor,
    drivable: torch.Tensor,
    grid: Grid,
    *,
    truncation: float | None = 1.0,
    gt_inside: torch.Tensor | None = None,
    batch_index: torch.Tensor | None = None,
    backend: Backend = "auto",
) -> torch.Tensor:
    """Ellipse loss per waypoint (DESIGN.md section 6), evaluated on a local window of cells.

    Equal to :func:`ellipse_loss_dense` (to rounding for a truncated loss; within ``4e-6`` of
    the mass for ``truncation=None``), with the same gradients, at a cost proportional to
    ``N * T * window`` instead of ``N * T * n_x * n_y``.

    Args:
        waypoints: ``[N, T, 5]`` ``(x, y, l, w, theta)`` in the grid's frame [m, rad].
        drivable: ``[n_x, n_y]`` drivable mask (1 drivable, 0 not; any real or bool dtype), or
            ``[B, n_x, n_y]`` with ``batch_index``.
        grid: the BEV grid of ``drivable``.
        truncation: Mahalanobis radius of the truncation ellipse (1.0: the ellipse that
            circumscribes the box); None for no truncation.
        gt_inside: ``[N, T]`` the paper's indicator I* (1 where the ground-truth box is inside
            the drivable region); None means all 1.
        batch_index: ``[N]`` int in ``[0, B)``, each actor's sample in a ``[B, n_x, n_y]``
            ``drivable``.
        backend: ``"auto"`` (numba for CPU tensors, torch otherwise), ``"numba"`` (CPU only) or
            ``"torch"``; the results agree to rounding.

    Returns:
        ``[N, T]`` off-road probability mass per waypoint (dtype of ``waypoints``).

    Raises:
        ValueError: on wrong shapes, a mask of another grid's shape, a negative truncation, a
            bad ``batch_index`` or an unknown ``backend``; the message names the argument.

    Example:
        >>> import torch
        >>> from scenegym.geometry import Grid
        >>> grid = Grid(-10.0, 10.0, -10.0, 10.0, 0.2)
        >>> drivable = torch.ones(grid.shape)
        >>> drivable[60:] = 0  # x >= 2 m is off-road
        >>> wp = torch.tensor([[[1.0, 0.0, 4.0, 2.0, 0.0]]], requires_grad=True)
        >>> loss = ellipse_loss(wp, drivable, grid)
        >>> loss.sum().backward()
        >>> bool(wp.grad[0, 0, 0] > 0)  # the loss grows toward the off-road side
        True
    """
    mask, index, gt_inside, truncation = prepare(
        waypoints, drivable, grid, truncation, gt_inside, batch_index, "ellipse_loss"
    )
    resolved = resolve_backend(backend, waypoints.device, "ellipse_loss")
    radius = UNTRUNCATED_RADIUS if truncation is None else truncation
    values = window_values(waypoints, mask, index, grid, radius, resolved)
    return finish(values, gt_inside, waypoints.dtype)
