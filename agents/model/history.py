"""The actor's own LiDAR history at the grid's resolution, for the second stage.

The FPN features the RoI head reads are at the output stride (1.6 m cells on the cpu preset),
which blurs how far an actor's points moved between sweeps: at 0.4 s of history that is the
whole velocity signal. :func:`history_occupancy` collapses each sweep's height bins (all, or
those above the ground's: ``ModelConfig.history_skip_bins``),
:func:`history_roi` samples a rotated window of them around each RoI (behind the actor, where its
past sweeps lie) and :class:`HistoryEncoder` turns that into a feature vector per RoI.
"""

from __future__ import annotations

import torch
from torch import nn

from agents.model.roi import rotated_roi_features
from scenegym.geometry import Grid

__all__ = ["HistoryEncoder", "history_occupancy", "history_roi"]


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


class HistoryEncoder(nn.Module):
    """``(K, T_h, S_u, S_v)`` history windows -> ``(K, out_features)``.

    Two strided convolutions over the window with the sweeps as channels (so the first layer
    compares the sweeps at each place), then a flatten.
    """

    def __init__(self, t_history: int, samples: tuple[int, int], channels: int = 16) -> None:
        super().__init__()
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

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        return self.net(windows).flatten(1)
