"""Constants, input validation and the per-waypoint math shared by the ellipse-loss
implementations (:mod:`.dense`, :mod:`.window_torch`, :mod:`.window_numba`) and by
:func:`agents.losses.point_dtr`."""

from __future__ import annotations

import dataclasses
import math

import torch

from scenegym.geometry import Grid

__all__ = [
    "K_SIGMA",
    "SIGMA_MIN_CELLS",
    "TRUNCATION_SLACK",
    "UNTRUNCATED_RADIUS",
    "Axis",
    "clamp_bounds",
    "compute_dtype",
    "extents",
    "finish",
    "precision",
    "prepare",
    "sigmas",
    "window_sides",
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


def compute_dtype(dtype: torch.dtype) -> torch.dtype:
    """float64 stays float64; everything else (float32, float16, bfloat16) runs in float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


def prepare(
    waypoints: torch.Tensor,
    drivable: torch.Tensor,
    grid: Grid,
    truncation: float | None,
    gt_inside: torch.Tensor | None,
    batch_index: torch.Tensor | None,
    name: str = "ellipse_loss",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, float | None]:
    """Validate the inputs of a loss called ``name``.

    Returns:
        ``(drivable [B, n_x, n_y] on the waypoints' device, batch_index [N] int64, gt_inside
        [N, T] or None, truncation as float or None)``.

    Raises:
        ValueError: naming the argument that is wrong.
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
    cdt = compute_dtype(waypoints.dtype)
    mask = drivable if drivable.dim() == 3 else drivable[None]
    if mask.dtype in (torch.float16, torch.bfloat16):
        mask = mask.to(cdt)
    elif mask.dtype == torch.bool:
        mask = mask.view(torch.uint8)  # zero-copy; numba reads numbers
    return mask.to(device), index, gt_inside, truncation


def sigmas(
    length: torch.Tensor, width: torch.Tensor, cell: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Detached, clamped standard deviations ``(sigma_l, sigma_w)`` [m]."""
    floor = SIGMA_MIN_CELLS * cell
    sigma_l = (K_SIGMA * length.detach()).clamp(min=floor)
    sigma_w = (K_SIGMA * width.detach()).clamp(min=floor)
    return sigma_l, sigma_w


def finish(
    values: torch.Tensor, gt_inside: torch.Tensor | None, dtype: torch.dtype
) -> torch.Tensor:
    """Multiply by the indicator ``gt_inside`` (when given) and cast back to ``dtype``."""
    if gt_inside is not None:
        values = values * gt_inside.to(device=values.device, dtype=values.dtype)
    return values.to(dtype)


@dataclasses.dataclass(frozen=True)
class Axis:
    """One grid axis: ``n`` cells from ``origin`` [m] of size ``cell`` [m]."""

    n: int
    origin: float
    cell: float


def extents(sigma_pp, q_ss, r: float, ax_p: Axis, ax_s: Axis, xp) -> tuple[float, float]:
    """Window half-extents [cells] of a group: ``r sqrt(Sigma_pp)`` along p; the ellipse's
    chord along s is at most ``2 r / sqrt(Q_ss)``. Non-finite sizes cover the whole grid.
    ``xp`` is the array module of the inputs (``torch`` or ``numpy``)."""
    ext_p = float((r * xp.sqrt(sigma_pp) / ax_p.cell).max())
    ext_s = float((r / xp.sqrt(q_ss) / ax_p.cell).max())
    if not math.isfinite(ext_p):
        ext_p = float(ax_p.n)
    if not math.isfinite(ext_s):
        ext_s = float(ax_s.n)
    return ext_p, ext_s


def window_sides(ext_p: float, ext_s: float, n_p: int, n_s: int) -> tuple[int, int]:
    """Window size ``(S_p, S_s)`` [cells] for half-extents ``ext_p, ext_s`` [cells] on axes of
    ``n_p, n_s`` cells."""
    s_p = min(n_p, int(math.ceil(2.0 * ext_p)) + 3)
    s_s = min(n_s, int(math.ceil(2.0 * ext_s)) + 3)
    return s_p, s_s


def clamp_bounds(ext_p: float, ext_s: float, ax_p: Axis, ax_s: Axis) -> tuple[float, ...]:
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


def precision(theta, sigma_l, sigma_w, xp):
    """Per-waypoint coefficients: precision ``(qa, qb, qc)``, ``Sigma_xx``, ``Sigma_yy``, and
    ``(alpha - beta, sin 2 theta, cos 2 theta)`` for the backward pass (``xp``: ``torch`` or
    ``numpy``)."""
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
