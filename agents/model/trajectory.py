"""Second stage: rotated-RoI features -> T_f future waypoints per actor.

The head predicts ``(dx, dy, dtheta)`` per future step in the actor frame of its RoI; they are
then moved to the ego frame. Box length and width stay those of the RoI (the paper keeps the
box size constant over time).
"""

from __future__ import annotations

import torch
from torch import nn

from scenegym.geometry import wrap_angle

__all__ = ["TrajectoryHead", "actor_to_ego", "ego_to_actor"]


def actor_to_ego(rois: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    """Waypoints in the actor frame -> ego-frame boxes.

    Args:
        rois: ``[K, 5]`` actor boxes in the ego frame.
        local: ``[K, T, 3]`` ``(dx, dy, dtheta)`` [m, m, rad] in each actor's frame.

    Returns:
        ``[K, T, 5]`` boxes ``(x, y, l, w, theta)`` in the ego frame.
    """
    x0, y0 = rois[:, None, 0], rois[:, None, 1]
    c, s = rois[:, None, 4].cos(), rois[:, None, 4].sin()
    dx, dy, dth = local.unbind(-1)
    x = x0 + c * dx - s * dy
    y = y0 + s * dx + c * dy
    t = local.shape[1]
    length = rois[:, None, 2].expand(-1, t)
    width = rois[:, None, 3].expand(-1, t)
    theta = wrap_angle(rois[:, None, 4] + dth)
    return torch.stack([x, y, length, width, theta], dim=-1)


def ego_to_actor(rois: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`actor_to_ego`: ego-frame boxes ``[K, T, 5]`` -> ``(dx, dy, dtheta)``
    ``[K, T, 3]`` in the frame of each RoI ``[K, 5]``."""
    dx = boxes[..., 0] - rois[:, None, 0]
    dy = boxes[..., 1] - rois[:, None, 1]
    c, s = rois[:, None, 4].cos(), rois[:, None, 4].sin()
    dth = wrap_angle(boxes[..., 4] - rois[:, None, 4])
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, dth], dim=-1)


class TrajectoryHead(nn.Module):
    """RoI features ``(K, C, S_u, S_v)`` (+ the RoI size) -> local waypoints ``(K, T_f, 3)``.

    With a ``prior`` (the first-stage trajectory at the RoI, ``(K, T_f, 3)`` local waypoints),
    the head also reads it and predicts a residual on top of it (MultiXNet's refinement);
    without one it predicts the waypoints from "stay where you are".

    Args:
        channels: feature channels ``C``.
        samples: ``(S_u, S_v)``.
        t_future: ``T_f``.
        hidden: MLP width.
        scale: output scale [m per unit] of dx, dy.
        prior: whether a prior is read (:meth:`forward` then requires one).
        extra: width of extra per-RoI features ``(K, extra)`` read beside the RoI's (0: none).
    """

    def __init__(
        self,
        channels: int,
        samples: tuple[int, int],
        t_future: int,
        hidden: int,
        scale: float,
        prior: bool = False,
        extra: int = 0,
    ) -> None:
        super().__init__()
        self.t_future = t_future
        self.extra = extra
        self.scale = scale
        self.prior = prior
        self.conv = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
        )
        su, sv = ((samples[0] + 1) // 2, (samples[1] + 1) // 2)
        self.mlp = nn.Sequential(
            nn.Linear(channels * su * sv + 2 + (3 * t_future if prior else 0) + extra, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, t_future * 3),
        )
        # Start from "stay where you are": small outputs, zero bias.
        last = self.mlp[-1]
        assert isinstance(last, nn.Linear)
        nn.init.normal_(last.weight, std=1e-3)
        nn.init.zeros_(last.bias)

    def forward(
        self,
        roi_feats: torch.Tensor,
        rois: torch.Tensor,
        prior: torch.Tensor | None = None,
        extra: torch.Tensor | None = None,
    ) -> torch.Tensor:
        h = self.conv(roi_feats).flatten(1)
        size = rois[:, 2:4].clamp(min=0.1).log().to(h.dtype)
        parts = [h, size]
        if self.extra:
            if extra is None or tuple(extra.shape) != (rois.shape[0], self.extra):
                shape = None if extra is None else tuple(extra.shape)
                raise ValueError(f"extra must be (K, {self.extra}), got {shape}")
            parts.append(extra.to(h.dtype))
        if self.prior:
            if prior is None or tuple(prior.shape) != (rois.shape[0], self.t_future, 3):
                shape = None if prior is None else tuple(prior.shape)
                raise ValueError(f"prior must be (K, {self.t_future}, 3), got {shape}")
            scaled = torch.cat([prior[..., :2] / self.scale, prior[..., 2:]], dim=-1)
            parts.append(scaled.flatten(1).to(h.dtype))
        out = self.mlp(torch.cat(parts, dim=1)).float().view(-1, self.t_future, 3)
        local = torch.cat([out[..., :2] * self.scale, out[..., 2:]], dim=-1)
        return local if prior is None or not self.prior else prior.float() + local
