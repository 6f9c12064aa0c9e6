"""The actor's own LiDAR history at the grid's resolution, for the second stage.

The FPN features the RoI head reads are at the output stride (1.6 m cells on the cpu preset),
which blurs how far an actor's points moved between sweeps: at 0.4 s of history that is the
whole velocity signal. :func:`history_occupancy` collapses each sweep's height bins (all, or
those above the ground's: ``ModelConfig.history_skip_bins``),
:func:`history_roi` samples a rotated window of them around each RoI (behind the actor, where its
past sweeps lie) and :class:`HistoryEncoder` turns that into a feature vector per RoI.

With ``ModelConfig.history_correlation`` the encoder also reads :func:`shift_correlation`: how
well each past sweep's window matches the current one moved back along the heading by each shift
(a one-dimensional cost volume, as optical-flow and scene-flow networks build), and the
displacement at its soft maximum. That is the actor's travel per sweep, read directly rather than
learned from the occupancy by two strided convolutions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from agents.model.roi import rotated_roi_features
from scenegym.geometry import Grid

__all__ = [
    "HistoryEncoder",
    "correlation_shifts",
    "history_occupancy",
    "history_roi",
    "shift_correlation",
    "shift_correlation_reference",
]

#: Reversing travel the correlation covers [m] (shifts ahead of the current sweep's window).
REVERSE_REACH = 2.0
#: Sharpness of the soft maximum over the shifts' correlations (a cosine similarity in [0, 1]).
SOFTMAX_SHARPNESS = 20.0


def history_occupancy(lidar: torch.Tensor, t_history: int, skip_bins: int = 0) -> torch.Tensor:
    """``(B, V * T_h, n_x, n_y)`` occupancy (channel ``t * V + v``) -> ``(B, T_h, n_x, n_y)``,
    1 where sweep ``t`` has a point in a height bin ``v >= skip_bins`` (0: at any height; 1:
    not in the lowest bin, the ground's)."""
    b, c, nx, ny = lidar.shape
    if c % t_history:
        raise ValueError(f"lidar channels {c} are not a multiple of T_h = {t_history}")
    bins = c // t_history
    if not 0 <= skip_bins < bins:
        raise ValueError(
            f"skip_bins must be in [0, {bins - 1}] ({bins} height bins), got {skip_bins}"
        )
    return lidar.reshape(b, t_history, bins, nx, ny)[:, :, skip_bins:].amax(dim=2)


def history_roi(
    occupancy: torch.Tensor,
    rois: torch.Tensor,
    batch_index: torch.Tensor,
    grid: Grid,
    samples: tuple[int, int],
    *,
    front: float,
    back: float,
    half_width: float,
) -> torch.Tensor:
    """``(K, T_h, S_u, S_v)``: each RoI's window of ``occupancy (B, T_h, n_x, n_y)`` (at the
    grid's own cells), bilinearly sampled in the actor frame."""
    return rotated_roi_features(
        occupancy, rois, batch_index, grid, 1, samples,
        front=front, back=back, half_width=half_width,
    )  # fmt: skip


def correlation_shifts(samples: tuple[int, int], front: float, back: float) -> tuple[int, ...]:
    """The shifts [samples along the heading] of :func:`shift_correlation` for a window of
    ``samples`` over ``[-back, front]``: from ``REVERSE_REACH`` metres of reversing to the
    window's back edge (``back`` metres of forward travel)."""
    spacing = (front + back) / samples[0]
    return tuple(range(-int(math.ceil(REVERSE_REACH / spacing)), int(back / spacing) + 1))


def shift_correlation(windows: torch.Tensor, shifts: Sequence[int]) -> torch.Tensor:
    """``(K, T_h, S_u, S_v)`` history windows -> ``(K, T_h - 1, len(shifts))``: for each past
    sweep ``t >= 1`` and shift ``s`` (samples along the heading), the cosine similarity of the
    current sweep moved back by ``s`` and sweep ``t``,
    ``sum_uv w_0[u + s, v] w_t[u, v] / sqrt(sum_uv w_0^2 sum_uv w_t^2)`` (0 for an empty sweep).
    An actor that travelled ``d`` samples since sweep ``t`` peaks at ``s = d``."""
    k, t, su, _ = windows.shape
    cur, past = windows[:, :1], windows[:, 1:]
    out = windows.new_zeros((k, t - 1, len(shifts)))
    for i, s in enumerate(shifts):
        if abs(s) >= su:
            continue
        if s >= 0:
            prod = cur[:, :, s:] * past[:, :, : su - s]
        else:
            prod = cur[:, :, : su + s] * past[:, :, -s:]
        out[:, :, i] = prod.sum(dim=(-2, -1))
    norm = (cur.square().sum(dim=(-2, -1)) * past.square().sum(dim=(-2, -1))).sqrt()
    return out / norm.clamp(min=1e-6)[..., None]


def shift_correlation_reference(windows: torch.Tensor, shifts: Sequence[int]) -> torch.Tensor:
    """Plain-loop reference of :func:`shift_correlation` (float64)."""
    w = windows.double().tolist()
    k, t, su, sv = windows.shape
    out = torch.zeros((k, t - 1, len(shifts)), dtype=torch.float64)
    for a in range(k):
        e0 = sum(x * x for row in w[a][0] for x in row)
        for b in range(1, t):
            eb = sum(x * x for row in w[a][b] for x in row)
            norm = max(math.sqrt(e0 * eb), 1e-6)
            for i, s in enumerate(shifts):
                acc = 0.0
                for u in range(su):
                    if 0 <= u + s < su:
                        acc += sum(w[a][0][u + s][v] * w[a][b][u][v] for v in range(sv))
                out[a, b - 1, i] = acc / norm
    return out


class HistoryEncoder(nn.Module):
    """``(K, T_h, S_u, S_v)`` history windows -> ``(K, out_features)``.

    Two strided convolutions over the window with the sweeps as channels (so the first layer
    compares the sweeps at each place), then a flatten; with ``shifts``, beside them the
    :func:`shift_correlation` of every past sweep and its soft-argmax displacement [samples].
    """

    shift_values: torch.Tensor

    def __init__(
        self,
        t_history: int,
        samples: tuple[int, int],
        channels: int = 16,
        shifts: Sequence[int] = (),
    ) -> None:
        super().__init__()
        self.shifts = tuple(int(s) for s in shifts)
        self.net = nn.Sequential(
            nn.Conv2d(t_history, channels, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, 2 * channels, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(2 * channels, 2 * channels, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
        )
        su, sv = samples
        for _ in range(2):
            su, sv = (su + 1) // 2, (sv + 1) // 2
        self.out_features = 2 * channels * su * sv
        if self.shifts:
            self.out_features += (t_history - 1) * (len(self.shifts) + 1)
        self.register_buffer(
            "shift_values", torch.tensor(self.shifts, dtype=torch.float32), persistent=False
        )

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        h = self.net(windows).flatten(1)
        if not self.shifts:
            return h
        corr = shift_correlation(windows.float(), self.shifts)  # (K, T_h - 1, S)
        weights = torch.softmax(SOFTMAX_SHARPNESS * corr, dim=-1)
        # Travel per sweep at the soft maximum, in units of the largest shift (near 1 at most).
        scale = float(max(abs(s) for s in self.shifts) or 1)
        step = torch.arange(1, windows.shape[1], device=windows.device, dtype=torch.float32)
        travel = (weights * self.shift_values).sum(-1) / step / scale
        return torch.cat([h, corr.flatten(1).to(h.dtype), travel.to(h.dtype)], dim=1)
