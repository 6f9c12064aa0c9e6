"""BEV backbone: a stride-2 stem, three residual stages and a feature-pyramid fusion.

The input is the concatenation of the LiDAR occupancy voxels ``[V*T_h]`` and the map raster
``[M]`` on one BEV grid; the output is one feature map at stride 2 or 4.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["BEVBackbone", "ConvBNReLU", "ResBlock"]


class ConvBNReLU(nn.Sequential):
    """3x3 (or k x k) convolution, batch norm, ReLU."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1, kernel: int = 3) -> None:
        super().__init__(
            nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True),
        )


class ResBlock(nn.Module):
    """Basic residual block (two 3x3 convolutions)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = ConvBNReLU(channels, channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.bn2(self.conv2(self.conv1(x))))


class BEVBackbone(nn.Module):
    """Multi-scale convolutional backbone with FPN fusion.

    Args:
        in_channels: ``V*T_h + M``.
        widths: channels of the stages at strides 2, 4, 8.
        blocks: residual blocks per stage.
        fpn_channels: channels of the fused output.
        output_stride: 2 or 4.

    Shapes:
        ``x`` ``(B, in_channels, n_x, n_y)`` -> ``(B, fpn_channels, ceil(n_x / s), ceil(n_y / s))``.
    """

    def __init__(
        self,
        in_channels: int,
        widths: tuple[int, ...] = (24, 48, 64),
        blocks: tuple[int, ...] = (1, 1, 1),
        fpn_channels: int = 48,
        output_stride: int = 4,
    ) -> None:
        super().__init__()
        if output_stride not in (2, 4):
            raise ValueError(f"output_stride must be one of [2, 4], got {output_stride}")
        self.output_stride = output_stride
        w1, w2, w3 = widths
        self.stem = ConvBNReLU(in_channels, w1, stride=2)  # stride 2
        self.stage1 = nn.Sequential(*[ResBlock(w1) for _ in range(blocks[0])])
        self.down2 = ConvBNReLU(w1, w2, stride=2)  # stride 4
        self.stage2 = nn.Sequential(*[ResBlock(w2) for _ in range(blocks[1])])
        self.down3 = ConvBNReLU(w2, w3, stride=2)  # stride 8
        self.stage3 = nn.Sequential(*[ResBlock(w3) for _ in range(blocks[2])])
        self.lat3 = nn.Conv2d(w3, fpn_channels, 1)
        self.lat2 = nn.Conv2d(w2, fpn_channels, 1)
        self.lat1 = nn.Conv2d(w1, fpn_channels, 1) if output_stride == 2 else None
        self.out = ConvBNReLU(fpn_channels, fpn_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c1 = self.stage1(self.stem(x))
        c2 = self.stage2(self.down2(c1))
        c3 = self.stage3(self.down3(c2))
        p = self.lat2(c2) + F.interpolate(self.lat3(c3), size=c2.shape[-2:], mode="nearest")
        if self.lat1 is not None:
            p = self.lat1(c1) + F.interpolate(p, size=c1.shape[-2:], mode="nearest")
        return self.out(p)
