"""The ellipse loss: a box-aware differentiable trajectory rasterizer (BDTR) times the
non-drivable mask (Cui et al., ICRA 2021; DESIGN.md section 6), and Wang et al.'s point DTR.

Per waypoint ``s = (x, y, l, w, theta)`` and grid cell centre ``c``::

    value(s) = sum_c N(c - mu; 0, Sigma) * 1[m(c) <= truncation] * (1 - D(c)) * cell^2
    Sigma    = R(theta) diag((k l)^2, (k w)^2) R(theta)^T,   k = sqrt(2) / 2
    m(c)^2   = (c - mu)^T Sigma^-1 (c - mu)

so the value is the Gaussian probability mass (inside the truncation ellipse) that falls on
non-drivable cells. Gradients reach ``x``, ``y`` and ``theta`` only: ``l`` and ``w`` are detached,
as in the paper, so the model cannot lower the loss by shrinking its boxes.

Two implementations share this contract:

* :func:`ellipse_loss_dense` evaluates every grid cell for every waypoint with plain autograd
  (checkpointed per chunk of waypoints so that its memory stays bounded). It is the reference.
* :func:`ellipse_loss` evaluates only a local window of cells around each waypoint. Waypoints
  are split into two groups by the axis along which their ellipse is longer (x or y, the
  "primary" axis p; the other is s). A window has ``S_p`` rows of the primary axis around the
  centre and, in each row, ``S_s`` cells centred on the ellipse's centre line in that row, so
  it follows the tilt of the ellipse (about half the cells of its bounding box). ``S_p`` and
  ``S_s`` are fixed per call and group from the largest extent of the truncation ellipse
  (``r sqrt(Sigma_pp)`` and ``r / sqrt(Q_ss)``), and the windows are placed by index arithmetic,
  clamped into the grid, and read as whole rows from an unfolded view of the mask: a handful of
  batched tensor operations with no Python loop over waypoints; memory is
  ``O(N * T * S_p * S_s)``, processed in chunks of waypoints. The backward pass is analytic: the
  forward pass reduces each window to five moments, from which the gradients with respect to
  ``x, y, theta`` follow in closed form, so nothing of window size is kept for the backward.
  (First-order gradients only: a double backward raises.) On CPU a fused numba kernel
  (``USE_NUMBA``) walks the same windows in one pass, skipping drivable and truncated cells
  before the exponential, and the per-waypoint algebra runs in numpy; the torch-op path serves
  other devices. Tests compare the two paths.

Numerical choices (applied identically in both implementations):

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

import dataclasses
import math

import numba
import numpy as np
import torch
from torch.autograd.function import once_differentiable
from torch.utils.checkpoint import checkpoint

from scenegym.geometry import Grid

__all__ = [
    "K_SIGMA",
    "SIGMA_MIN_CELLS",
    "TRUNCATION_SLACK",
    "UNTRUNCATED_RADIUS",
    "POINT_DTR_SIGMA",
    "ellipse_loss",
    "ellipse_loss_dense",
    "point_dtr",
    "window_cells",
]

K_SIGMA = math.sqrt(2.0) / 2.0
"""``k`` in ``(sigma_l, sigma_w) = (k l, k w)``: the unit-Mahalanobis ellipse circumscribes the box."""

SIGMA_MIN_CELLS = 0.1
"""Lower clamp of each standard deviation, as a fraction of the cell size."""

UNTRUNCATED_RADIUS = 5.0
"""Mahalanobis radius beyond which the fast version drops cells when ``truncation is None``."""

TRUNCATION_SLACK = 1e-9
"""Relative slack on ``m^2 <= truncation^2``. A cell centre exactly on the truncation ellipse
(common: a box at 45 degrees whose ellipse tips fall on cell centres) is inside in exact
arithmetic; the slack makes that decision independent of rounding, so that the fast and the
dense versions (and other implementations) agree on it."""

POINT_DTR_SIGMA = 1.0
"""Default standard deviation [m] of the isotropic Gaussian of :func:`point_dtr`."""

USE_NUMBA = True
"""On CPU, evaluate the windows with a fused numba kernel (same arithmetic as the torch path,
which serves other devices; tests compare the two)."""

_CHUNK_ELEMENTS = 1 << 22  # window cells per chunk in the fast version (~16 MiB per float32 tensor)
_DENSE_CHUNK_ELEMENTS = 1 << 23  # grid cells per chunk in the dense version


# ---------------------------------------------------------------------------------------------
# Input validation shared by the implementations
# ---------------------------------------------------------------------------------------------


def _compute_dtype(dtype: torch.dtype) -> torch.dtype:
    return torch.float64 if dtype == torch.float64 else torch.float32


def _prepare(
    waypoints: torch.Tensor,
    drivable: torch.Tensor,
    grid: Grid,
    truncation: float | None,
    gt_inside: torch.Tensor | None,
    batch_index: torch.Tensor | None,
    name: str = "ellipse_loss",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float | None]:
    """Validate the inputs; return (flat non-drivable mask [B*n_x*n_y], sample index [N], ...).

    Returns:
        ``(drivable [B, n_x, n_y] on the waypoints' device, batch_index [N] int64, gt_inside
        [N, T] or an empty tensor, truncation as float or None)``.
    """
    if not isinstance(grid, Grid):
        raise ValueError(
            f"{name}: grid must be a scenegym.geometry.Grid, got {type(grid).__name__}"
        )
    if not isinstance(waypoints, torch.Tensor):
        raise ValueError(
            f"{name}: waypoints must be a torch.Tensor [N, T, 5], got {type(waypoints).__name__}"
        )
    if waypoints.dim() != 3 or waypoints.shape[-1] != 5:
        raise ValueError(
            f"{name}: waypoints must have shape [N, T, 5] (x, y, l, w, theta), "
            f"got {tuple(waypoints.shape)}"
        )
    if not waypoints.is_floating_point():
        raise ValueError(f"{name}: waypoints must be a floating tensor, got {waypoints.dtype}")
    n_actors, horizon = waypoints.shape[0], waypoints.shape[1]
    if not isinstance(drivable, torch.Tensor):
        raise ValueError(
            f"{name}: drivable must be a torch.Tensor [n_x, n_y] or [B, n_x, n_y], "
            f"got {type(drivable).__name__}"
        )
    if drivable.dim() not in (2, 3) or tuple(drivable.shape[-2:]) != grid.shape:
        raise ValueError(
            f"{name}: drivable must have shape {list(grid.shape)} or [B, {grid.n_x}, {grid.n_y}] "
            f"(the grid's (n_x, n_y)), got {tuple(drivable.shape)}"
        )
    if drivable.is_complex():
        raise ValueError(f"{name}: drivable must be a real or bool tensor, got {drivable.dtype}")
    if truncation is not None:
        if isinstance(truncation, bool) or not isinstance(truncation, (int, float)):
            raise ValueError(
                f"{name}: truncation must be a non-negative number or None, got {truncation!r}"
            )
        truncation = float(truncation)
        if not math.isfinite(truncation) or truncation < 0:
            raise ValueError(
                f"{name}: truncation must be a finite non-negative number (a Mahalanobis radius) "
                f"or None, got {truncation!r}"
            )
    device = waypoints.device
    if batch_index is None:
        if drivable.dim() == 3 and drivable.shape[0] != 1:
            raise ValueError(
                f"{name}: batch_index [N] is required when drivable holds B={drivable.shape[0]} "
                "masks [B, n_x, n_y]"
            )
        index = torch.zeros(n_actors, dtype=torch.long, device=device)
    else:
        if drivable.dim() != 3:
            raise ValueError(
                f"{name}: batch_index is given, so drivable must be [B, n_x, n_y], "
                f"got {tuple(drivable.shape)}"
            )
        if not isinstance(batch_index, torch.Tensor) or batch_index.is_floating_point():
            raise ValueError(
                f"{name}: batch_index must be an integer tensor [N], got {batch_index!r}"
            )
        if batch_index.dtype == torch.bool or batch_index.dim() != 1:
            raise ValueError(
                f"{name}: batch_index must be an integer tensor of shape [N]={[n_actors]}, "
                f"got {batch_index.dtype} {tuple(batch_index.shape)}"
            )
        if batch_index.shape[0] != n_actors:
            raise ValueError(
                f"{name}: batch_index must have shape [N]={[n_actors]} (one entry per actor), "
                f"got {tuple(batch_index.shape)}"
            )
        if n_actors and (int(batch_index.min()) < 0 or int(batch_index.max()) >= drivable.shape[0]):
            raise ValueError(
                f"{name}: batch_index values must lie in [0, B={drivable.shape[0]}), "
                f"got range [{int(batch_index.min())}, {int(batch_index.max())}]"
            )
        index = batch_index.to(device=device, dtype=torch.long)
    if gt_inside is not None:
        if not isinstance(gt_inside, torch.Tensor) or tuple(gt_inside.shape) != (
            n_actors,
            horizon,
        ):
            shape = tuple(gt_inside.shape) if isinstance(gt_inside, torch.Tensor) else gt_inside
            raise ValueError(
                f"{name}: gt_inside must be a tensor of shape [N, T]={[n_actors, horizon]}, "
                f"got {shape!r}"
            )
    cdt = _compute_dtype(waypoints.dtype)
    mask = drivable if drivable.dim() == 3 else drivable[None]
    if mask.dtype in (torch.float16, torch.bfloat16):
        mask = mask.to(cdt)
    elif mask.dtype == torch.bool:
        mask = mask.view(torch.uint8)  # zero-copy; numba reads numbers
    return mask.to(device), index, gt_inside, truncation


def _sigmas(length: torch.Tensor, width: torch.Tensor, cell: float) -> tuple[torch.Tensor, ...]:
    """Detached, clamped standard deviations ``(sigma_l, sigma_w)`` [m]."""
    floor = SIGMA_MIN_CELLS * cell
    sigma_l = (K_SIGMA * length.detach()).clamp(min=floor)
    sigma_w = (K_SIGMA * width.detach()).clamp(min=floor)
    return sigma_l, sigma_w


def _finish(
    values: torch.Tensor, gt_inside: torch.Tensor | None, dtype: torch.dtype
) -> torch.Tensor:
    if gt_inside is not None:
        values = values * gt_inside.to(device=values.device, dtype=values.dtype)
    return values.to(dtype)


# ---------------------------------------------------------------------------------------------
# Dense reference
# ---------------------------------------------------------------------------------------------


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
    """Ellipse loss evaluated on every grid cell (the reference for :func:`ellipse_loss`).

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
    mask, index, gt_inside, truncation = _prepare(
        waypoints, drivable, grid, truncation, gt_inside, batch_index, "ellipse_loss_dense"
    )
    n_actors, horizon = waypoints.shape[:2]
    cdt = _compute_dtype(waypoints.dtype)
    wp = waypoints.to(cdt).reshape(-1, 5)
    x, y, length, width, theta = wp.unbind(-1)
    sigma_l, sigma_w = _sigmas(length, width, grid.cell)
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
    return _finish(values.reshape(n_actors, horizon), gt_inside, waypoints.dtype)


# ---------------------------------------------------------------------------------------------
# Fast local-window version
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Axis:
    """One grid axis: ``n`` cells from ``origin`` [m] of size ``cell`` [m]."""

    n: int
    origin: float
    cell: float


def _starts(pos: torch.Tensor, extent_cells: float, side: int, axis: _Axis) -> torch.Tensor:
    """First cell index of windows of ``side`` cells centred on ``pos`` [m] (any shape).

    The window holds every cell whose centre lies within ``extent_cells`` cells of ``pos``,
    clamped into ``[0, n)``: a window that sticks out of the grid slides back in, which only
    adds cells (still inside the grid), never drops one inside the grid.
    """
    with torch.no_grad():
        u = (pos.to(torch.float64) - axis.origin) / axis.cell - 0.5  # continuous index
        u = u.clamp(-extent_cells - 4.0, axis.n + extent_cells + 4.0)
        start = torch.floor(u - extent_cells).to(torch.long) - 1
        return start.clamp(0, axis.n - side)


def _sheared_moments(
    p: torch.Tensor,
    s: torch.Tensor,
    q_pp: torch.Tensor,
    q_ps: torch.Tensor,
    q_ss: torch.Tensor,
    windows: torch.Tensor,
    sample: torch.Tensor,
    ax_p: _Axis,
    ax_s: _Axis,
    ext_p: float,
    ext_s: float,
    r2: float,
    need_moments: bool,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Window sums for waypoints ``[P]`` at ``(p, s)`` [m] with precision ``[[q_pp, q_ps],
    [q_ps, q_ss]]`` [1/m^2], in axes ``(p, s)`` (``(x, y)``, or ``(y, x)`` for waypoints whose
    ellipse is longer along y).

    The window has ``S_p`` rows along the primary axis ``p``; each row holds the ``S_s`` cells
    along ``s`` centred on the ellipse's centre line ``ds = -q_ps / q_ss * dp`` of that row, so
    the window follows the tilt of the ellipse (about half the cells of its bounding box).
    ``windows[b, i, j]`` is the view ``nondrivable[b, i, j:j + S_s]`` (axes ``(p, s)``).

    Returns:
        ``(mass [P], moments [P, 5] or None)``: ``mass = sum_c G`` with
        ``G = exp(-m^2 / 2) * 1[m^2 <= r2] * (1 - D)``, and the moments
        ``sum G * (dp, ds, dp^2, dp ds, ds^2)`` with ``(dp, ds) = c - mu``.
    """
    cdt = p.dtype
    s_p = min(ax_p.n, int(math.ceil(2.0 * ext_p)) + 3)
    s_s = min(ax_s.n, int(math.ceil(2.0 * ext_s)) + 3)
    start_p = _starts(p, ext_p, s_p, ax_p)
    ip = start_p[:, None] + torch.arange(s_p, device=p.device)  # [P, S_p] rows
    # Same arithmetic as Grid.cell_centers (float64), so both versions see identical centres.
    dp = (ax_p.origin + (ip.to(torch.float64) + 0.5) * ax_p.cell).to(cdt) - p[:, None]
    slope = -q_ps / q_ss  # centre line of the ellipse: ds = slope * dp
    centre_s = s[:, None] + slope[:, None] * dp  # [P, S_p] m
    start_s = _starts(centre_s, ext_s, s_s, ax_s)  # [P, S_p]
    ds0 = (ax_s.origin + (start_s.to(torch.float64) + 0.5) * ax_s.cell).to(cdt) - s[:, None]
    # m^2 = q_ss (ds - slope dp)^2 + kappa dp^2 with kappa = q_pp - q_ps^2 / q_ss: scaled by
    # sqrt(q_ss / 2), e = ds - slope dp makes -m^2 / 2 = -(row term) - e^2 in one fused op.
    root = torch.sqrt(0.5 * q_ss)
    kappa = q_pp - q_ps * q_ps / q_ss
    e0 = (ds0 - slope[:, None] * dp) * root[:, None]  # [P, S_p]
    step = torch.arange(s_s, device=p.device, dtype=cdt) * ax_s.cell  # [S_s] m
    e = e0[:, :, None] + root[:, None, None] * step  # [P, S_p, S_s]
    half_m2 = torch.addcmul((-0.5 * kappa[:, None] * dp * dp)[:, :, None], e, e, value=-1.0)
    weight = windows[sample[:, None], ip, start_s]  # [P, S_p, S_s]: whole rows, no big index
    g = torch.exp(half_m2).mul_(weight)
    g.masked_fill_(half_m2 < -0.5 * r2, 0.0)
    if not need_moments:
        return g.sum(dim=(1, 2)), None
    powers = torch.stack([torch.ones_like(step), step, step * step], dim=1)  # [S_s, 3]
    rows = torch.matmul(g, powers)  # [P, S_p, 3]: sum_b G, G b cell, G (b cell)^2
    r0, r1, r2_ = rows.unbind(-1)
    row_s = ds0 * r0 + r1  # sum_b G ds per row
    row_ss = ds0 * ds0 * r0 + 2.0 * ds0 * r1 + r2_
    moments = torch.stack(
        [
            (dp * r0).sum(1),
            row_s.sum(1),
            (dp * dp * r0).sum(1),
            (dp * row_s).sum(1),
            row_ss.sum(1),
        ],
        dim=1,
    )
    return r0.sum(1), moments


@numba.njit(cache=True)
def _window_kernel(
    p, s, q_pp, q_ps, q_ss, sample, drivable, p_origin, s_origin, cell, ext_p, ext_s, s_p,
    s_s, r2, out,
):  # fmt: skip
    """Fused CPU version of :func:`_sheared_moments` on the drivable mask ``[B, n_p, n_s]``
    itself: one pass over each window, skipping drivable and truncated cells; ``out [P, 6]``
    gets ``(mass, moments)`` in float64."""
    n_p = drivable.shape[1]
    n_s = drivable.shape[2]
    for k in range(p.shape[0]):
        u = (p[k] - p_origin) / cell - 0.5
        u = min(max(u, -ext_p - 4.0), n_p + ext_p + 4.0)
        start_p = min(max(int(math.floor(u - ext_p)) - 1, 0), n_p - s_p)
        slope = -q_ps[k] / q_ss[k]
        root = math.sqrt(0.5 * q_ss[k])
        kappa = q_pp[k] - q_ps[k] * q_ps[k] / q_ss[k]
        b_idx = sample[k]
        acc0 = acc1 = acc2 = acc3 = acc4 = acc5 = 0.0
        for a in range(s_p):
            ip = start_p + a
            dp = (p_origin + (ip + 0.5) * cell) - p[k]
            us = (s[k] + slope * dp - s_origin) / cell - 0.5
            us = min(max(us, -ext_s - 4.0), n_s + ext_s + 4.0)
            start_s = min(max(int(math.floor(us - ext_s)) - 1, 0), n_s - s_s)
            ds0 = (s_origin + (start_s + 0.5) * cell) - s[k]
            row = -0.5 * kappa * dp * dp
            e0 = (ds0 - slope * dp) * root
            for b in range(s_s):
                w = 1.0 - float(drivable[b_idx, ip, start_s + b])
                if w == 0.0:
                    continue
                e = e0 + root * (b * cell)
                h = row - e * e
                if h < -0.5 * r2:
                    continue
                g = math.exp(h) * w
                ds = ds0 + b * cell
                acc0 += g
                acc1 += g * dp
                acc2 += g * ds
                acc3 += g * dp * dp
                acc4 += g * dp * ds
                acc5 += g * ds * ds
        out[k, 0] = acc0
        out[k, 1] = acc1
        out[k, 2] = acc2
        out[k, 3] = acc3
        out[k, 4] = acc4
        out[k, 5] = acc5


def _extents(sigma_pp, q_ss, r: float, ax_p: _Axis, ax_s: _Axis, xp) -> tuple[float, float]:
    """Window half-extents [cells] of a group: ``r sqrt(Sigma_pp)`` along p; the ellipse's
    chord along s is at most ``2 r / sqrt(Q_ss)``. Non-finite sizes cover the whole grid."""
    ext_p = float((r * xp.sqrt(sigma_pp) / ax_p.cell).max())
    ext_s = float((r / xp.sqrt(q_ss) / ax_p.cell).max())
    if not math.isfinite(ext_p):
        ext_p = float(ax_p.n)
    if not math.isfinite(ext_s):
        ext_s = float(ax_s.n)
    return ext_p, ext_s


def _clamp_bounds(ext_p: float, ext_s: float, ax_p: _Axis, ax_s: _Axis) -> tuple[float, ...]:
    """Bounds of the centre: beyond them the truncated ellipse cannot reach a cell, so
    clamping there changes no value (all zero) and keeps every squared distance finite."""
    cell = ax_p.cell
    pad_p = (ext_p + 4.0) * cell + ax_p.n * cell
    pad_s = (ext_s + 4.0) * cell + ax_s.n * cell + (ext_p + 4.0) * cell
    return (
        ax_p.origin - pad_p,
        ax_p.origin + ax_p.n * cell + pad_p,
        ax_s.origin - pad_s,
        ax_s.origin + ax_s.n * cell + pad_s,
    )


def _group_torch(
    p, s, q_pp, q_ps, q_ss, sigma_pp, nondrivable_ps, sample, ax_p, ax_s, r, need
) -> tuple[torch.Tensor, torch.Tensor]:
    """Masses ``[P]`` and moments ``[P, 5]`` (in axes ``(p, s)``) of one group, chunked."""
    n = p.shape[0]
    ext_p, ext_s = _extents(sigma_pp, q_ss, r, ax_p, ax_s, torch)
    lo_p, hi_p, lo_s, hi_s = _clamp_bounds(ext_p, ext_s, ax_p, ax_s)
    p = p.clamp(lo_p, hi_p)
    s = s.clamp(lo_s, hi_s)
    s_p = min(ax_p.n, int(math.ceil(2.0 * ext_p)) + 3)
    s_s = min(ax_s.n, int(math.ceil(2.0 * ext_s)) + 3)
    windows = nondrivable_ps.unfold(2, s_s, 1)  # [B, n_p, n_s - S_s + 1, S_s], a view
    per_chunk = max(1, _CHUNK_ELEMENTS // (s_p * s_s))
    masses, moments = [], []
    for a in range(0, n, per_chunk):
        sl = slice(a, a + per_chunk)
        mass, mom = _sheared_moments(
            p[sl], s[sl], q_pp[sl], q_ps[sl], q_ss[sl], windows, sample[sl], ax_p, ax_s,
            ext_p, ext_s, r * r * (1.0 + TRUNCATION_SLACK), need,
        )  # fmt: skip
        masses.append(mass)
        moments.append(mom if need else p.new_zeros(mass.shape[0], 5))
    return torch.cat(masses), torch.cat(moments)


def _group_numba(p, s, q_pp, q_ps, q_ss, sigma_pp, drivable_ps, sample, ax_p, ax_s, r):
    """As :func:`_group_torch` with numpy float64 inputs and the fused kernel."""
    ext_p, ext_s = _extents(sigma_pp, q_ss, r, ax_p, ax_s, np)
    lo_p, hi_p, lo_s, hi_s = _clamp_bounds(ext_p, ext_s, ax_p, ax_s)
    s_p = min(ax_p.n, int(math.ceil(2.0 * ext_p)) + 3)
    s_s = min(ax_s.n, int(math.ceil(2.0 * ext_s)) + 3)
    out = np.empty((p.shape[0], 6))
    _window_kernel(
        np.clip(p, lo_p, hi_p), np.clip(s, lo_s, hi_s), q_pp, q_ps, q_ss, sample, drivable_ps,
        ax_p.origin, ax_s.origin, ax_p.cell, ext_p, ext_s, s_p, s_s,
        r * r * (1.0 + TRUNCATION_SLACK), out,
    )  # fmt: skip
    return out[:, 0], out[:, 1:]


def _precision(theta, sigma_l, sigma_w, xp):
    """Per-waypoint coefficients: precision ``(qa, qb, qc)``, ``Sigma_xx``, ``Sigma_yy``, and
    ``(alpha - beta, sin 2 theta, cos 2 theta)`` for the backward pass."""
    alpha = 1.0 / (sigma_l * sigma_l)  # [1/m^2] along the heading
    beta = 1.0 / (sigma_w * sigma_w)  # across it
    c, s = xp.cos(theta), xp.sin(theta)
    qa = c * c * alpha + s * s * beta
    qb = c * s * (alpha - beta)
    qc = s * s * alpha + c * c * beta
    sxx = (sigma_l * c) ** 2 + (sigma_w * s) ** 2
    syy = (sigma_l * s) ** 2 + (sigma_w * c) ** 2
    back = (alpha - beta, 2.0 * s * c, c * c - s * s)
    return qa, qb, qc, sxx, syy, back


def _forward_numba(x, y, theta, sigma_l, sigma_w, mask, sample, grid, r):
    """CPU forward in numpy + numba (no torch ops on waypoint-sized tensors: on a busy machine
    each small multi-threaded torch op can cost a scheduler time slice)."""

    def arr(t):
        return np.ascontiguousarray(t.detach().numpy(), dtype=np.float64)

    xn, yn, tn, sl, sw = arr(x), arr(y), arr(theta), arr(sigma_l), arr(sigma_w)
    qa, qb, qc, sxx, syy, back = _precision(tn, sl, sw, np)
    norm = (grid.cell * grid.cell) / (2.0 * math.pi * sl * sw)
    d = mask.detach().numpy()
    smp = np.ascontiguousarray(sample.numpy())
    ax_x = _Axis(grid.n_x, grid.x_min, grid.cell)
    ax_y = _Axis(grid.n_y, grid.y_min, grid.cell)
    n = xn.shape[0]
    mass = np.zeros(n)
    mom = np.zeros((n, 5))
    along_y = syy > sxx
    for flip in (False, True):
        idx = np.flatnonzero(along_y == flip)
        if idx.size == 0:
            continue
        if not flip:
            m, mo = _group_numba(
                xn[idx], yn[idx], qa[idx], qb[idx], qc[idx], sxx[idx], d, smp[idx], ax_x, ax_y, r
            )
        else:
            m, mo = _group_numba(
                yn[idx], xn[idx], qc[idx], qb[idx], qa[idx], syy[idx], d.transpose(0, 2, 1),
                smp[idx], ax_y, ax_x, r,
            )  # fmt: skip
            mo = mo[:, [1, 0, 4, 3, 2]]  # (dy, dx, dy^2, dx dy, dx^2) -> x, y order
        mass[idx] = m
        mom[idx] = mo
    coeffs = np.stack([qa, qb, qc, *back], axis=1)
    return mass * norm, mom * norm[:, None], coeffs


def _forward_torch(x, y, theta, sigma_l, sigma_w, mask, sample, grid, r, need):
    """Forward in torch ops (any device)."""
    qa, qb, qc, sxx, syy, back = _precision(theta, sigma_l, sigma_w, torch)
    norm = (grid.cell * grid.cell) / (2.0 * math.pi * sigma_l * sigma_w)
    nondrivable = 1.0 - mask.to(x.dtype)
    ax_x = _Axis(grid.n_x, grid.x_min, grid.cell)
    ax_y = _Axis(grid.n_y, grid.y_min, grid.cell)
    mass = x.new_zeros(x.shape[0])
    mom = x.new_zeros(x.shape[0], 5)
    along_y = syy > sxx  # ellipses longer along y scan rows of y
    for flip in (False, True):
        idx = torch.nonzero(along_y == flip).squeeze(1)
        if idx.numel() == 0:
            continue
        if not flip:
            m, mo = _group_torch(
                x[idx], y[idx], qa[idx], qb[idx], qc[idx], sxx[idx], nondrivable,
                sample[idx], ax_x, ax_y, r, need,
            )  # fmt: skip
        else:
            m, mo = _group_torch(
                y[idx], x[idx], qc[idx], qb[idx], qa[idx], syy[idx],
                nondrivable.transpose(1, 2), sample[idx], ax_y, ax_x, r, need,
            )  # fmt: skip
            mo = mo[:, [1, 0, 4, 3, 2]]  # (dy, dx, dy^2, dx dy, dx^2) -> x, y order
        mass[idx] = m
        mom[idx] = mo
    coeffs = torch.stack([qa, qb, qc, *back], dim=1)
    return mass * norm, mom * norm[:, None], coeffs


class _WindowEllipse(torch.autograd.Function):
    """Window-evaluated ellipse loss with an analytic backward pass (see module docstring)."""

    @staticmethod
    def forward(ctx, x, y, theta, sigma_l, sigma_w, mask, sample, grid, r):
        if USE_NUMBA and x.device.type == "cpu":
            mass, mom, coeffs = _forward_numba(x, y, theta, sigma_l, sigma_w, mask, sample, grid, r)
            mass, mom, coeffs = (torch.from_numpy(a).to(x.dtype) for a in (mass, mom, coeffs))
        else:
            need = any(ctx.needs_input_grad[:3])
            mass, mom, coeffs = _forward_torch(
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
        return grad_out * gx, grad_out * gy, grad_out * gt, None, None, None, None, None, None


def _fast(
    waypoints: torch.Tensor,
    mask: torch.Tensor,
    index: torch.Tensor,
    grid: Grid,
    radius: float,
    sigma_override: float | None = None,
) -> torch.Tensor:
    n_actors, horizon = waypoints.shape[:2]
    cdt = _compute_dtype(waypoints.dtype)
    wp = waypoints.to(cdt).reshape(-1, 5)
    x, y, length, width, theta = wp.unbind(-1)
    if sigma_override is None:
        sigma_l, sigma_w = _sigmas(length, width, grid.cell)
    else:
        sigma = max(float(sigma_override), SIGMA_MIN_CELLS * grid.cell)
        sigma_l = sigma_w = torch.full_like(x, sigma).detach()
        theta = theta.detach() * 0.0
    sample = index.repeat_interleave(horizon)
    values = _WindowEllipse.apply(x, y, theta, sigma_l, sigma_w, mask, sample, grid, float(radius))
    return values.reshape(n_actors, horizon)


def ellipse_loss(
    waypoints: torch.Tensor,
    drivable: torch.Tensor,
    grid: Grid,
    *,
    truncation: float | None = 1.0,
    gt_inside: torch.Tensor | None = None,
    batch_index: torch.Tensor | None = None,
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

    Returns:
        ``[N, T]`` off-road probability mass per waypoint (dtype of ``waypoints``).

    Raises:
        ValueError: on wrong shapes, a mask of another grid's shape, a negative truncation or a
            bad ``batch_index``; the message names the argument.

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
    mask, index, gt_inside, truncation = _prepare(
        waypoints, drivable, grid, truncation, gt_inside, batch_index, "ellipse_loss"
    )
    radius = UNTRUNCATED_RADIUS if truncation is None else truncation
    values = _fast(waypoints, mask, index, grid, radius)
    return _finish(values, gt_inside, waypoints.dtype)


def point_dtr(
    waypoints: torch.Tensor,
    drivable: torch.Tensor,
    grid: Grid,
    *,
    sigma: float = POINT_DTR_SIGMA,
    gt_inside: torch.Tensor | None = None,
    batch_index: torch.Tensor | None = None,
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

    Returns:
        ``[N, T]`` off-road probability mass per waypoint.
    """
    if (
        isinstance(sigma, bool)
        or not isinstance(sigma, (int, float))
        or not (math.isfinite(sigma) and sigma > 0)
    ):
        raise ValueError(f"point_dtr: sigma must be a positive number [m], got {sigma!r}")
    mask, index, gt_inside, _ = _prepare(
        waypoints, drivable, grid, None, gt_inside, batch_index, "point_dtr"
    )
    values = _fast(waypoints, mask, index, grid, UNTRUNCATED_RADIUS, sigma_override=sigma)
    return _finish(values, gt_inside, waypoints.dtype)


def window_cells(waypoints: torch.Tensor, grid: Grid, *, truncation: float | None = 1.0) -> float:
    """Mean number of cells per waypoint that :func:`ellipse_loss` evaluates for this call.

    For benchmarks and reports; the dense version evaluates ``n_x * n_y`` per waypoint.

    Args:
        waypoints: ``[N, T, 5]`` as for :func:`ellipse_loss`.
        grid: the BEV grid.
        truncation: as for :func:`ellipse_loss`.

    Returns:
        Cells per waypoint (0.0 for no waypoint).
    """
    wp = waypoints.detach().to(torch.float64).reshape(-1, 5)
    if wp.shape[0] == 0:
        return 0.0
    r = UNTRUNCATED_RADIUS if truncation is None else float(truncation)
    sl, sw = _sigmas(wp[:, 2], wp[:, 3], grid.cell)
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
        s_p = min(n_p, int(math.ceil(2.0 * ext_p)) + 3)
        s_s = min(n_s, int(math.ceil(2.0 * ext_s)) + 3)
        total += float(sel.sum()) * s_p * s_s
    return total / wp.shape[0]
