"""BEV tensors as 2D images (``bev/map``, ``bev/drivable``, ``bev/lidar``) and box outlines.

Images are drawn with the ego's x axis (forward) up and its y axis (left) to the left, so that
a raster ``[n_x, n_y]`` is flipped on both axes; ``bev/gt`` and ``bev/predictions`` outline
ego-frame boxes in the same pixel coordinates ``(u = column, v = row)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import rerun as rr

from scenegym.bev import BEV_MAP_LAYERS
from scenegym.geometry import box_corners
from scenegym.presets import Preset, get_preset
from scenegym.viz.palette import GT_FUTURE_COLOR, LAYER_COLORS, PREDICTION_COLORS
from scenegym.viz.recording import set_frame
from scenegym.viz.shapes import as_numpy

__all__ = ["log_bev"]

_BACKGROUND = 25.0  # grey level of off-map cells in bev/map
_OTHER_LAYER_COLOR = (200, 200, 200)  # map channels without an entry in LAYER_COLORS


def _bev_pixels(boxes: np.ndarray, preset: Preset) -> list[np.ndarray]:
    """Closed outlines float32 ``[5, 2]`` of ego-frame boxes ``[N, 5]`` in BEV image pixels."""
    g = preset.grid
    corners = box_corners(np.asarray(boxes, dtype=np.float64).reshape(-1, 5))  # [N, 4, 2]
    u = (g.y_max - corners[..., 1]) / g.cell
    v = (g.x_max - corners[..., 0]) / g.cell
    px = np.stack([u, v], axis=-1).astype(np.float32)
    px = np.concatenate([px, px[:, :1]], axis=1)
    return [p for p in px if np.all(np.isfinite(p))]


def _to_image(raster: np.ndarray) -> np.ndarray:
    """``[..., n_x, n_y]`` raster to image rows/cols: x forward = up, y left = left."""
    return np.ascontiguousarray(raster[..., ::-1, ::-1])


def _layer_names(names: Sequence[str] | None, m: int) -> list[str]:
    out = list(BEV_MAP_LAYERS if names is None else names)
    if len(out) != m:
        raise ValueError(f"map_layer_names must name the {m} map channels, got {out}")
    return out


def log_bev(
    rec: rr.RecordingStream,
    bev_sample: Any,
    *,
    preset: str | Preset = "cpu",
    map_layer_names: Sequence[str] | None = None,
    gt_boxes: np.ndarray | None = None,
    pred_boxes: np.ndarray | None = None,
    frame: int | None = None,
    dt: float = 0.1,
) -> None:
    """Log the BEV tensors of one sample as 2D images.

    ``bev/map``: RGB composite of the map channels over the drivable mask; ``bev/drivable``: the
    mask (L8, 255 = drivable); ``bev/lidar``: L8 occupancy of the ``T_h`` sweeps, brighter = more
    recent, drawn over the map. Images have the ego's x axis up and y axis left.

    Args:
        rec: the recording.
        bev_sample: a ``scenegym.bev.BevSample`` or anything with ``lidar [V*T_h, n_x, n_y]``,
            ``map [M, n_x, n_y]`` and ``drivable [n_x, n_y]`` (numpy or torch).
        preset: gives ``V`` (height bins) and the grid.
        map_layer_names: names of the ``M`` map channels; ``scenegym.bev.BEV_MAP_LAYERS`` if None.
        gt_boxes: optional ego-frame boxes ``[N, 5]`` [m, rad] outlined in white on ``bev/gt``.
        pred_boxes: optional ego-frame boxes ``[K, 5]`` [m, rad] outlined in yellow on
            ``bev/predictions``.
        frame: if given, set the timelines to this frame first.
        dt: time step [s] for the ``time`` timeline.
    """
    pre = get_preset(preset)
    if frame is not None:
        set_frame(rec, frame, dt)
    lidar = as_numpy(bev_sample.lidar, np.float32)
    bev_map = as_numpy(bev_sample.map, np.float32)
    drivable = as_numpy(bev_sample.drivable, np.float32)
    shape = pre.grid.shape
    if drivable.shape != shape:
        raise ValueError(f"bev_sample.drivable must be {list(shape)}, got {list(drivable.shape)}")
    if lidar.ndim != 3 or lidar.shape[1:] != shape or lidar.shape[0] % pre.n_z:
        raise ValueError(
            f"bev_sample.lidar must be [V*T_h, {shape[0]}, {shape[1]}] with V = {pre.n_z}, "
            f"got {list(lidar.shape)}"
        )
    if bev_map.ndim != 3 or bev_map.shape[1:] != shape:
        raise ValueError(
            f"bev_sample.map must be [M, {shape[0]}, {shape[1]}], got {list(bev_map.shape)}"
        )
    names = _layer_names(map_layer_names, bev_map.shape[0])

    rgb = np.full(shape + (3,), _BACKGROUND, dtype=np.float32)
    rgb[drivable > 0] = LAYER_COLORS["drivable"]
    for name, channel in zip(names, bev_map):
        color = np.asarray(LAYER_COLORS.get(name, _OTHER_LAYER_COLOR), dtype=np.float32)
        m = channel > 0
        rgb[m] = 0.45 * rgb[m] + 0.55 * color
    rec.log("bev/map", rr.Image(_to_image(rgb.astype(np.uint8)), color_model="RGB", draw_order=0.0))
    rec.log(
        "bev/drivable",
        rr.Image(
            _to_image((drivable > 0).astype(np.uint8) * 255), color_model="L", draw_order=-1.0
        ),
    )
    t_h = lidar.shape[0] // pre.n_z
    occ = lidar.reshape(t_h, pre.n_z, *shape).max(axis=1) > 0  # [T_h, n_x, n_y]
    weights = np.linspace(255.0, 255.0 / t_h, t_h, dtype=np.float32)
    img = (occ * weights[:, None, None]).max(axis=0).astype(np.uint8)
    rec.log("bev/lidar", rr.Image(_to_image(img), color_model="L", opacity=0.8, draw_order=1.0))
    if gt_boxes is not None:
        rec.log(
            "bev/gt",
            rr.LineStrips2D(
                _bev_pixels(as_numpy(gt_boxes), pre), colors=[GT_FUTURE_COLOR], draw_order=2
            ),
        )
    if pred_boxes is not None:
        rec.log(
            "bev/predictions",
            rr.LineStrips2D(
                _bev_pixels(as_numpy(pred_boxes), pre), colors=[PREDICTION_COLORS[0]], draw_order=3
            ),
        )
