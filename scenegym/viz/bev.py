"""BEV tensors as 2D images (``bev/map``, ``bev/drivable``, ``bev/lidar``) with boxes and paths.

Images are drawn with the ego's x axis (forward) up and its y axis (left) to the left, so that
a raster ``[n_x, n_y]`` is flipped on both axes; they are stored PNG-encoded (lossless, a few
kB a frame) unless ``encode=False``. ``bev/gt`` and ``bev/gt_future`` (the ground truth) and
``bev/predictions/<name>/{boxes,trajectories,orfp}`` (a model's detections,
:func:`log_bev_predictions`) are drawn in the same pixel coordinates ``(u = column, v = row)``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
import rerun as rr

from scenegym.bev import BEV_MAP_LAYERS
from scenegym.geometry import box_corners
from scenegym.presets import Preset, get_preset
from scenegym.records import Detections
from scenegym.scene import CLASS_GROUPS
from scenegym.viz.palette import (
    GT_FUTURE_COLOR,
    LAYER_COLORS,
    ORFP_COLOR,
    PREDICTION_COLORS,
    prediction_color,
)
from scenegym.viz.recording import set_frame
from scenegym.viz.shapes import as_numpy, class_colors, class_indices

__all__ = ["bev_pixels", "log_bev", "log_bev_predictions"]

_BACKGROUND = 25.0  # grey level of off-map cells in bev/map
_OTHER_LAYER_COLOR = (200, 200, 200)  # map channels without an entry in LAYER_COLORS


def bev_pixels(xy: np.ndarray, preset: str | Preset) -> np.ndarray:
    """Ego-frame points ``[..., 2]`` (x forward, y left) [m] to BEV image pixels ``(u, v)`` f32."""
    g = get_preset(preset).grid
    xy = np.asarray(xy, dtype=np.float64)
    u = (g.y_max - xy[..., 1]) / g.cell
    v = (g.x_max - xy[..., 0]) / g.cell
    return np.stack([u, v], axis=-1).astype(np.float32)


def _bev_pixels(boxes: np.ndarray, preset: Preset) -> list[np.ndarray]:
    """Closed outlines float32 ``[5, 2]`` of ego-frame boxes ``[N, 5]`` in BEV image pixels."""
    corners = box_corners(np.asarray(boxes, dtype=np.float64).reshape(-1, 5))  # [N, 4, 2]
    px = bev_pixels(corners, preset)
    px = np.concatenate([px, px[:, :1]], axis=1)
    return [p for p in px if np.all(np.isfinite(p))]


def _bev_paths(starts: np.ndarray | None, paths: np.ndarray, preset: Preset) -> list[np.ndarray]:
    """Pixel strips of ego-frame paths ``[N, T, >=2]``, each from its start ``[N, >=2]`` if given,
    cut where it first leaves the image (or is not finite); strips under two points are dropped."""
    xy = np.asarray(paths, dtype=np.float64)[..., :2]
    if starts is not None:
        xy = np.concatenate([np.asarray(starts, dtype=np.float64)[:, None, :2], xy], axis=1)
    px = bev_pixels(xy, preset)
    n_x, n_y = preset.grid.shape
    with np.errstate(invalid="ignore"):
        inside = (px[..., 0] >= 0) & (px[..., 0] <= n_y) & (px[..., 1] >= 0) & (px[..., 1] <= n_x)
    ok = np.cumprod(inside, axis=1).astype(bool)
    n = ok.sum(axis=1)
    return [p[:k] for p, k in zip(px, n) if k >= 2]


def _image(img: np.ndarray, encode: bool, **kwargs: Any) -> rr.Image | rr.EncodedImage:
    """An L8 ``[H, W]`` or RGB8 ``[H, W, 3]`` image, PNG-encoded (fast level) if ``encode``."""
    if not encode:
        return rr.Image(img, color_model="L" if img.ndim == 2 else "RGB", **kwargs)
    bgr = img if img.ndim == 2 else np.ascontiguousarray(img[..., ::-1])
    ok, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError("PNG encoding of a BEV image failed")
    return rr.EncodedImage(contents=png.tobytes(), media_type="image/png", **kwargs)


def _to_image(raster: np.ndarray) -> np.ndarray:
    """``[..., n_x, n_y]`` raster to image rows/cols: x forward = up, y left = left."""
    return np.ascontiguousarray(raster[..., ::-1, ::-1])


def _layer_names(names: Sequence[str] | None, m: int) -> list[str]:
    out = list(BEV_MAP_LAYERS if names is None else names)
    if len(out) != m:
        raise ValueError(f"map_layer_names must name the {m} map channels, got {out}")
    return out


def map_composite_reference(
    drivable: np.ndarray, bev_map: np.ndarray, names: Sequence[str]
) -> np.ndarray:
    """Plain version of :func:`map_composite`: blend the layers pixel set by pixel set."""
    rgb = np.full(drivable.shape + (3,), _BACKGROUND, dtype=np.float32)
    rgb[drivable > 0] = LAYER_COLORS["drivable"]
    for name, channel in zip(names, bev_map):
        color = np.asarray(LAYER_COLORS.get(name, _OTHER_LAYER_COLOR), dtype=np.float32)
        m = channel > 0
        rgb[m] = 0.45 * rgb[m] + 0.55 * color
    return rgb.astype(np.uint8)


@functools.lru_cache(maxsize=8)
def _composite_table(names: tuple[str, ...]) -> np.ndarray:
    """uint8 ``[2^(M+1), 3]``: the blended colour of every set of (drivable, layer 1..M) bits."""
    n = len(names) + 1
    codes = np.arange(1 << n)
    bits = ((codes[:, None] >> np.arange(n)[None, :]) & 1).astype(np.float32)  # [2^n, n]
    return map_composite_reference(bits[:, 0], bits[:, 1:].T, names)


def map_composite(drivable: np.ndarray, bev_map: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """RGB uint8 ``[n_x, n_y, 3]`` of the map channels blended over the drivable mask.

    The colour of a cell depends only on which of its ``M + 1`` masks are set, so it is looked up
    in a table of the ``2^(M+1)`` blends (the same arithmetic as
    :func:`map_composite_reference`, to the bit).
    """
    if len(names) > 15:
        return map_composite_reference(drivable, bev_map, names)
    code = (drivable > 0).astype(np.uint16)
    for i, channel in enumerate(bev_map):
        code |= (channel > 0).astype(np.uint16) << (i + 1)
    return _composite_table(tuple(names))[code]


def log_bev(
    rec: rr.RecordingStream,
    bev_sample: Any,
    *,
    preset: str | Preset = "cpu",
    map_layer_names: Sequence[str] | None = None,
    gt_boxes: np.ndarray | None = None,
    gt_future: np.ndarray | None = None,
    pred_boxes: np.ndarray | None = None,
    frame: int | None = None,
    dt: float = 0.1,
    encode: bool = True,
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
        gt_future: optional ego-frame future boxes or centres ``[N, T, >=2]`` of ``gt_boxes``,
            drawn from the boxes as white strips on ``bev/gt_future`` (a non-finite waypoint ends
            its strip).
        pred_boxes: optional ego-frame boxes ``[K, 5]`` [m, rad] outlined in yellow on
            ``bev/predictions``.
        frame: if given, set the timelines to this frame first.
        dt: time step [s] for the ``time`` timeline.
        encode: store the images PNG-encoded (``EncodedImage``); False stores raw ``Image``s.
    """
    pre = get_preset(preset)
    if frame is not None:
        set_frame(rec, frame, dt)
    lidar = as_numpy(bev_sample.lidar, None)
    bev_map = as_numpy(bev_sample.map, None)
    drivable = as_numpy(bev_sample.drivable, None)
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

    rec.log(
        "bev/map",
        _image(_to_image(map_composite(drivable, bev_map, names)), encode, draw_order=0.0),
    )
    mask = _to_image((drivable > 0).astype(np.uint8) * 255)
    rec.log("bev/drivable", _image(mask, encode, draw_order=-1.0))
    t_h = lidar.shape[0] // pre.n_z
    occ = lidar.reshape(t_h, pre.n_z, *shape).max(axis=1) > 0  # [T_h, n_x, n_y]
    weights = np.linspace(255.0, 255.0 / t_h, t_h, dtype=np.float32)
    img = (occ * weights[:, None, None]).max(axis=0).astype(np.uint8)
    rec.log("bev/lidar", _image(_to_image(img), encode, opacity=0.8, draw_order=1.0))
    if gt_boxes is not None:
        gb = as_numpy(gt_boxes).reshape(-1, 5)
        rec.log(
            "bev/gt", rr.LineStrips2D(_bev_pixels(gb, pre), colors=[GT_FUTURE_COLOR], draw_order=2)
        )
        if gt_future is not None:
            gf = as_numpy(gt_future)
            if gf.ndim != 3 or gf.shape[0] != gb.shape[0] or gf.shape[2] < 2:
                raise ValueError(
                    f"gt_future must be [N={gb.shape[0]}, T, >=2], got {list(gf.shape)}"
                )
            rec.log(
                "bev/gt_future",
                rr.LineStrips2D(
                    _bev_paths(gb, gf, pre), colors=[GT_FUTURE_COLOR], radii=0.3, draw_order=2
                ),
            )
    if pred_boxes is not None:
        rec.log(
            "bev/predictions",
            rr.LineStrips2D(
                _bev_pixels(as_numpy(pred_boxes), pre), colors=[PREDICTION_COLORS[0]], draw_order=3
            ),
        )


def log_bev_predictions(
    rec: rr.RecordingStream,
    detections: Detections,
    *,
    preset: str | Preset = "cpu",
    name: str = "model",
    orfp_flags: Any = None,
    labels: Sequence[str] | None = None,
) -> None:
    """Draw a model's detections over the BEV images, at the current time.

    ``bev/predictions/<name>/boxes`` outlines the boxes (labelled), ``.../trajectories`` the
    paths from each box through its waypoints and ``.../orfp`` marks the off-road false-positive
    waypoints in red; ego frame in, BEV pixels out (:func:`bev_pixels`).

    Args:
        rec: the recording.
        detections: ``K`` detections in the ego frame (numpy or torch); with ``classes``
            (``CLASS_GROUPS`` indices) outlined in their class's colour (as ``log_predictions``).
        preset: gives the grid.
        name: model name (the colour and the entity path, as in ``log_predictions``).
        orfp_flags: bool ``[K, T_f]``, True where a waypoint is an off-road false positive.
        labels: ``K`` box labels; if None, the class name and score (detections with
            classes) or the score.
    """
    pre = get_preset(preset)
    boxes = as_numpy(detections.boxes).reshape(-1, 5)
    traj = as_numpy(detections.trajectories)
    scores = as_numpy(detections.scores).reshape(-1)
    k = boxes.shape[0]
    if traj.ndim != 3 or traj.shape[0] != k:
        raise ValueError(f"detections.trajectories must be [K={k}, T_f, 5], got {list(traj.shape)}")
    given = getattr(detections, "classes", None)
    cls = None if given is None else class_indices(given, k, "detections.classes")
    if labels is None:
        text = [
            f"{v:.2f}" if cls is None or cls[i] < 0 else f"{CLASS_GROUPS[cls[i]]} {v:.2f}"
            for i, v in enumerate(scores)
        ]
    else:
        text = list(labels)
    if len(text) != k:
        raise ValueError(f"labels must name the {k} detections, got {len(text)}")
    color = prediction_color(name)
    base = f"bev/predictions/{name}"
    ok = np.all(np.isfinite(boxes), axis=-1)
    box_colors, _ = class_colors(None if cls is None else cls[ok], color)
    rec.log(
        f"{base}/boxes",
        rr.LineStrips2D(
            _bev_pixels(boxes[ok], pre),
            colors=box_colors,
            labels=[t for t, o in zip(text, ok) if o],
            draw_order=3,
        ),
    )
    rec.log(
        f"{base}/trajectories",
        rr.LineStrips2D(_bev_paths(boxes, traj, pre), colors=[color], radii=0.3, draw_order=3),
    )
    flags = np.zeros(traj.shape[:2], bool) if orfp_flags is None else as_numpy(orfp_flags, bool)
    if flags.shape != traj.shape[:2]:
        raise ValueError(f"orfp_flags must be {list(traj.shape[:2])}, got {list(flags.shape)}")
    off = bev_pixels(traj[flags][:, :2], pre)
    rec.log(f"{base}/orfp", rr.Points2D(off, colors=[ORFP_COLOR], radii=1.0, draw_order=4))
