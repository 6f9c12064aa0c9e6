"""The CPU forward pass of the window-evaluated ellipse loss: a fused numba kernel walks the
same windows as :mod:`.window_torch` in one pass, skipping drivable and truncated cells
before the exponential, and the per-waypoint algebra runs in numpy (no torch ops on
waypoint-sized tensors: on a busy machine each small multi-threaded torch op can cost a
scheduler time slice)."""

from __future__ import annotations

import math

import numba
import numpy as np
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

__all__ = ["forward_numba"]


@numba.njit(cache=True)
def _window_kernel(
    p, s, q_pp, q_ps, q_ss, sample, drivable, p_origin, s_origin, cell, ext_p, ext_s, s_p,
    s_s, r2, out,
):  # fmt: skip
    """Fused CPU version of ``window_torch._sheared_moments`` on the drivable mask
    ``[B, n_p, n_s]`` itself: one pass over each window, skipping drivable and truncated cells;
    ``out [P, 6]`` gets ``(mass, moments)`` in float64."""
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


def _group_numba(p, s, q_pp, q_ps, q_ss, sigma_pp, drivable_ps, sample, ax_p, ax_s, r):
    """Masses ``[P]`` and moments ``[P, 5]`` (in axes ``(p, s)``) of one group, from numpy
    float64 inputs."""
    ext_p, ext_s = extents(sigma_pp, q_ss, r, ax_p, ax_s, np)
    lo_p, hi_p, lo_s, hi_s = clamp_bounds(ext_p, ext_s, ax_p, ax_s)
    s_p, s_s = window_sides(ext_p, ext_s, ax_p.n, ax_s.n)
    out = np.empty((p.shape[0], 6))
    _window_kernel(
        np.clip(p, lo_p, hi_p), np.clip(s, lo_s, hi_s), q_pp, q_ps, q_ss, sample, drivable_ps,
        ax_p.origin, ax_s.origin, ax_p.cell, ext_p, ext_s, s_p, s_s,
        r * r * (1.0 + TRUNCATION_SLACK), out,
    )  # fmt: skip
    return out[:, 0], out[:, 1:]


def forward_numba(
    x: torch.Tensor,
    y: torch.Tensor,
    theta: torch.Tensor,
    sigma_l: torch.Tensor,
    sigma_w: torch.Tensor,
    mask: torch.Tensor,
    sample: torch.Tensor,
    grid: Grid,
    r: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward of CPU tensors in numpy + numba: float64 ``(value [P], moments [P, 5],
    coefficients [P, 6])`` for the analytic backward pass."""

    def arr(t):
        return np.ascontiguousarray(t.detach().numpy(), dtype=np.float64)

    xn, yn, tn, sl, sw = arr(x), arr(y), arr(theta), arr(sigma_l), arr(sigma_w)
    qa, qb, qc, sxx, syy, back = precision(tn, sl, sw, np)
    norm = (grid.cell * grid.cell) / (2.0 * math.pi * sl * sw)
    d = mask.detach().numpy()
    smp = np.ascontiguousarray(sample.numpy())
    ax_x = Axis(grid.n_x, grid.x_min, grid.cell)
    ax_y = Axis(grid.n_y, grid.y_min, grid.cell)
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
