"""The torch-op forward pass of the window-evaluated ellipse loss (any device).

Per group of waypoints (see :mod:`agents.losses.ellipse`), the windows are placed by index
arithmetic, clamped into the grid, and read as whole rows from an unfolded view of the mask: a
handful of batched tensor operations with no Python loop over waypoints; memory is
``O(N * T * S_p * S_s)``, processed in chunks of waypoints.
"""

from __future__ import annotations

import math

import torch

from agents.losses.ellipse.common import (
    TRUNCATION_SLACK,
    Axis,
    clamp_bounds,
    extents,
    precision,
    window_sides,
)
from scenegym.geometry import Grid

__all__ = ["forward_torch"]

_CHUNK_ELEMENTS = 1 << 22  # window cells per chunk (~16 MiB per float32 tensor)


def _starts(pos: torch.Tensor, extent_cells: float, side: int, axis: Axis) -> torch.Tensor:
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
    ax_p: Axis,
    ax_s: Axis,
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
    s_p, s_s = window_sides(ext_p, ext_s, ax_p.n, ax_s.n)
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


def _group_torch(
    p, s, q_pp, q_ps, q_ss, sigma_pp, nondrivable_ps, sample, ax_p, ax_s, r, need
) -> tuple[torch.Tensor, torch.Tensor]:
    """Masses ``[P]`` and moments ``[P, 5]`` (in axes ``(p, s)``) of one group, chunked."""
    n = p.shape[0]
    ext_p, ext_s = extents(sigma_pp, q_ss, r, ax_p, ax_s, torch)
    lo_p, hi_p, lo_s, hi_s = clamp_bounds(ext_p, ext_s, ax_p, ax_s)
    p = p.clamp(lo_p, hi_p)
    s = s.clamp(lo_s, hi_s)
    s_p, s_s = window_sides(ext_p, ext_s, ax_p.n, ax_s.n)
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
        moments.append(mom if mom is not None else p.new_zeros(mass.shape[0], 5))
    return torch.cat(masses), torch.cat(moments)


def forward_torch(
    x: torch.Tensor,
    y: torch.Tensor,
    theta: torch.Tensor,
    sigma_l: torch.Tensor,
    sigma_w: torch.Tensor,
    mask: torch.Tensor,
    sample: torch.Tensor,
    grid: Grid,
    r: float,
    need: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Forward in torch ops: ``(value [P], moments [P, 5], coefficients [P, 6])`` for the
    analytic backward pass; the moments are zero unless ``need``."""
    qa, qb, qc, sxx, syy, back = precision(theta, sigma_l, sigma_w, torch)
    norm = (grid.cell * grid.cell) / (2.0 * math.pi * sigma_l * sigma_w)
    nondrivable = 1.0 - mask.to(x.dtype)
    ax_x = Axis(grid.n_x, grid.x_min, grid.cell)
    ax_y = Axis(grid.n_y, grid.y_min, grid.cell)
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
