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
* :func:`ellipse_loss` evaluates only a local window of cells around each waypoint. The window
  is ``S_x x S_y`` cells, fixed per call (from the largest ellipse extent in the call), placed at
  each waypoint by index arithmetic and clamped into the grid, so the whole call is a handful of
  batched tensor operations with no Python loop over waypoints; memory is ``O(N * T * S_x * S_y)``
  (processed in chunks). Its backward pass is analytic: the forward pass reduces the window to
  five moments per waypoint, from which the gradients with respect to ``x, y, theta`` follow in
  closed form, so nothing of window size is kept for the backward pass.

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

import math

import torch
from torch.utils.checkpoint import checkpoint

from scenegym.geometry import Grid

__all__ = [
    "K_SIGMA",
    "SIGMA_MIN_CELLS",
    "UNTRUNCATED_RADIUS",
    "POINT_DTR_SIGMA",
    "ellipse_loss",
    "ellipse_loss_dense",
    "point_dtr",
]

K_SIGMA = math.sqrt(2.0) / 2.0
"""``k`` in ``(sigma_l, sigma_w) = (k l, k w)``: the unit-Mahalanobis ellipse circumscribes the box."""

SIGMA_MIN_CELLS = 0.1
"""Lower clamp of each standard deviation, as a fraction of the cell size."""

UNTRUNCATED_RADIUS = 5.0
"""Mahalanobis radius beyond which the fast version drops cells when ``truncation is None``."""

POINT_DTR_SIGMA = 1.0
"""Default standard deviation [m] of the isotropic Gaussian of :func:`point_dtr`."""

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
        ``(nondrivable [B, n_x, n_y] in the compute dtype, batch_index [N] int64, gt_inside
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
    nondrivable = 1.0 - mask.to(device=device, dtype=cdt)
    return nondrivable, index, gt_inside, truncation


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
    nondrivable, index, gt_inside, truncation = _prepare(
        waypoints, drivable, grid, truncation, gt_inside, batch_index, "ellipse_loss_dense"
    )
    n_actors, horizon = waypoints.shape[:2]
    cdt = nondrivable.dtype
    wp = waypoints.to(cdt).reshape(-1, 5)
    x, y, length, width, theta = wp.unbind(-1)
    sigma_l, sigma_w = _sigmas(length, width, grid.cell)
    xs_np, ys_np = grid.cell_centers()
    xs = torch.as_tensor(xs_np, device=wp.device).to(cdt)
    ys = torch.as_tensor(ys_np, device=wp.device).to(cdt)
    sample = index.repeat_interleave(horizon)
    r2 = None if truncation is None else truncation * truncation
    per_chunk = max(1, _DENSE_CHUNK_ELEMENTS // (grid.n_x * grid.n_y))
    outputs = []
    for start in range(0, wp.shape[0], per_chunk):
        sl = slice(start, start + per_chunk)
        args = (x[sl], y[sl], theta[sl], sigma_l[sl], sigma_w[sl], nondrivable[sample[sl]])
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


def _window(
    pos: torch.Tensor, extent_cells: float, n: int, origin: float, cell: float
) -> tuple[torch.Tensor, int]:
    """Start index ``[P]`` and side ``S`` of the window of cells along one axis.

    The window holds every cell whose centre lies within ``extent_cells`` cells of ``pos``,
    clamped into ``[0, n)``: if the window sticks out of the grid, it slides back in, which
    only adds cells (still inside the grid), never drops one inside the grid.
    """
    side = min(n, int(math.ceil(2.0 * extent_cells)) + 3)
    with torch.no_grad():
        u = (pos.to(torch.float64) - origin) / cell - 0.5  # continuous index of the centre
        u = u.clamp(-extent_cells - 4.0, n + extent_cells + 4.0)
        start = torch.floor(u - extent_cells).to(torch.long) - 1
        start = start.clamp(0, n - side)
    return start, side


def _moments(
    x: torch.Tensor,
    y: torch.Tensor,
    qa: torch.Tensor,
    qb: torch.Tensor,
    qc: torch.Tensor,
    nondrivable_flat: torch.Tensor,
    sample: torch.Tensor,
    grid: Grid,
    ext_x: float,
    ext_y: float,
    r2: float,
    need_moments: bool,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Window sums for waypoints ``[P]`` with precision ``Q = [[qa, qb], [qb, qc]]`` [1/m^2].

    Returns:
        ``(mass [P], moments [P, 5] or None)``: ``mass = sum_c G`` with
        ``G = exp(-m^2 / 2) * 1[m^2 <= r2] * (1 - D)``, and the moments
        ``sum G * (dx, dy, dx^2, dx dy, dy^2)`` with ``(dx, dy) = c - mu``.
    """
    cdt = x.dtype
    n_x, n_y = grid.shape
    start_i, s_x = _window(x, ext_x, n_x, grid.x_min, grid.cell)
    start_j, s_y = _window(y, ext_y, n_y, grid.y_min, grid.cell)
    ar_x = torch.arange(s_x, device=x.device)
    ar_y = torch.arange(s_y, device=x.device)
    ii = start_i[:, None] + ar_x  # [P, S_x] cell rows
    jj = start_j[:, None] + ar_y  # [P, S_y] cell columns
    # Same arithmetic as Grid.cell_centers (float64), so both versions see identical centres.
    xc = (grid.x_min + (ii.to(torch.float64) + 0.5) * grid.cell).to(cdt)
    yc = (grid.y_min + (jj.to(torch.float64) + 0.5) * grid.cell).to(cdt)
    dx = xc - x[:, None]  # [P, S_x] m
    dy = yc - y[:, None]  # [P, S_y] m
    ones_x = torch.ones_like(dx)
    ones_y = torch.ones_like(dy)
    # -m^2 / 2 = -(qa dx^2 + 2 qb dx dy + qc dy^2) / 2 as one batched product with inner dim 3.
    left = torch.stack([-qb[:, None] * dx, -0.5 * qa[:, None] * dx * dx, ones_x], dim=2)
    right = torch.stack([dy, ones_y, -0.5 * qc[:, None] * dy * dy], dim=1)
    half_m2 = torch.bmm(left, right)  # [P, S_x, S_y] = -m^2 / 2
    flat = (sample * (n_x * n_y))[:, None, None] + (ii * n_y)[:, :, None] + jj[:, None, :]
    weight = nondrivable_flat[flat]  # [P, S_x, S_y]
    g = torch.exp(half_m2) * weight
    g = g.masked_fill_(half_m2 < -0.5 * r2, 0.0)
    row = g.sum(dim=2)  # [P, S_x]
    mass = row.sum(dim=1)
    if not need_moments:
        return mass, None
    gv = torch.bmm(g, torch.stack([dy, dy * dy], dim=2))  # [P, S_x, 2]
    moments = torch.stack(
        [
            (row * dx).sum(1),
            gv[..., 0].sum(1),
            (row * dx * dx).sum(1),
            (gv[..., 0] * dx).sum(1),
            gv[..., 1].sum(1),
        ],
        dim=1,
    )
    return mass, moments


class _WindowEllipse(torch.autograd.Function):
    """Window-evaluated ellipse loss with an analytic backward pass (see module docstring)."""

    @staticmethod
    def forward(ctx, x, y, theta, sigma_l, sigma_w, nondrivable_flat, sample, grid, r):
        cdt = x.dtype
        alpha = 1.0 / (sigma_l * sigma_l)  # [1/m^2] along the heading
        beta = 1.0 / (sigma_w * sigma_w)  # across it
        c, s = torch.cos(theta), torch.sin(theta)
        qa = c * c * alpha + s * s * beta
        qb = c * s * (alpha - beta)
        qc = s * s * alpha + c * c * beta
        norm = (grid.cell * grid.cell) / (2.0 * math.pi * sigma_l * sigma_w)
        n = x.shape[0]
        need = any(ctx.needs_input_grad[:3])
        if n == 0:
            ctx.save_for_backward(x.new_zeros(0, 5), qa, qb, qc, alpha - beta, theta, norm)
            return x.new_zeros(0)
        # Extent of the truncation ellipse along x and y: r * sqrt(Sigma_xx), r * sqrt(Sigma_yy).
        sxx = (sigma_l * c) ** 2 + (sigma_w * s) ** 2
        syy = (sigma_l * s) ** 2 + (sigma_w * c) ** 2
        ext_x = float((r * torch.sqrt(sxx) / grid.cell).max())
        ext_y = float((r * torch.sqrt(syy) / grid.cell).max())
        if not math.isfinite(ext_x):
            ext_x = float(grid.n_x)
        if not math.isfinite(ext_y):
            ext_y = float(grid.n_y)
        # Far outside the grid the truncated ellipse cannot reach a cell: clamping the centre
        # there changes no value (all zero) and keeps dx^2 finite.
        pad_x = (ext_x + 4.0) * grid.cell + (grid.x_max - grid.x_min)
        pad_y = (ext_y + 4.0) * grid.cell + (grid.y_max - grid.y_min)
        xq = x.clamp(grid.x_min - pad_x, grid.x_max + pad_x)
        yq = y.clamp(grid.y_min - pad_y, grid.y_max + pad_y)
        s_x = min(grid.n_x, int(math.ceil(2.0 * ext_x)) + 3)
        s_y = min(grid.n_y, int(math.ceil(2.0 * ext_y)) + 3)
        per_chunk = max(1, _CHUNK_ELEMENTS // (s_x * s_y))
        masses, moments = [], []
        for a in range(0, n, per_chunk):
            sl = slice(a, a + per_chunk)
            mass, mom = _moments(
                xq[sl], yq[sl], qa[sl], qb[sl], qc[sl], nondrivable_flat, sample[sl], grid,
                ext_x, ext_y, r * r, need,
            )  # fmt: skip
            masses.append(mass)
            moments.append(mom)
        mass = torch.cat(masses) * norm
        mom = torch.cat(moments) * norm[:, None] if need else x.new_zeros(n, 5)
        ctx.save_for_backward(mom, qa, qb, qc, alpha - beta, theta, norm)
        return mass.to(cdt)

    @staticmethod
    def backward(ctx, grad_out):
        mom, qa, qb, qc, diff, theta, _ = ctx.saved_tensors
        sx, sy, sxx, sxy, syy = mom.unbind(-1) if mom.shape[0] else (mom[:, 0],) * 5
        # value = sum G with G ~ exp(-m^2/2), m^2 = d^T Q d, d = c - mu:
        # dvalue/dmu = sum G Q d ; dvalue/dtheta = -1/2 sum G d^T (dQ/dtheta) d.
        gx = qa * sx + qb * sy
        gy = qb * sx + qc * sy
        s2, c2 = torch.sin(2.0 * theta), torch.cos(2.0 * theta)
        gt = -0.5 * diff * (-s2 * sxx + 2.0 * c2 * sxy + s2 * syy)
        return grad_out * gx, grad_out * gy, grad_out * gt, None, None, None, None, None, None


def _fast(
    waypoints: torch.Tensor,
    nondrivable: torch.Tensor,
    index: torch.Tensor,
    grid: Grid,
    radius: float,
    sigma_override: float | None = None,
) -> torch.Tensor:
    n_actors, horizon = waypoints.shape[:2]
    cdt = nondrivable.dtype
    wp = waypoints.to(cdt).reshape(-1, 5)
    x, y, length, width, theta = wp.unbind(-1)
    if sigma_override is None:
        sigma_l, sigma_w = _sigmas(length, width, grid.cell)
    else:
        sigma = max(float(sigma_override), SIGMA_MIN_CELLS * grid.cell)
        sigma_l = sigma_w = torch.full_like(x, sigma).detach()
        theta = theta.detach() * 0.0
    sample = index.repeat_interleave(horizon)
    values = _WindowEllipse.apply(
        x, y, theta, sigma_l, sigma_w, nondrivable.reshape(-1), sample, grid, float(radius)
    )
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
        >>> bool(wp.grad[0, 0, 0] < 0)  # pushed away from the off-road region
        True
    """
    nondrivable, index, gt_inside, truncation = _prepare(
        waypoints, drivable, grid, truncation, gt_inside, batch_index, "ellipse_loss"
    )
    radius = UNTRUNCATED_RADIUS if truncation is None else truncation
    values = _fast(waypoints, nondrivable, index, grid, radius)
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
    nondrivable, index, gt_inside, _ = _prepare(
        waypoints, drivable, grid, None, gt_inside, batch_index, "point_dtr"
    )
    values = _fast(waypoints, nondrivable, index, grid, UNTRUNCATED_RADIUS, sigma_override=sigma)
    return _finish(values, gt_inside, waypoints.dtype)
