"""Colours of the replays: per actor class, map layer and material, fixed roles, and a colour ramp.

Colours are RGB ``uint8`` triples. :func:`colormap` maps values onto a blue-green-red ramp, as
RGB or as Rerun's packed ``0xRRGGBBAA`` (the fast form for large point clouds).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CLASS_COLORS",
    "EGO_COLOR",
    "GT_FUTURE_COLOR",
    "LAYER_COLORS",
    "LIGHT_COLORS",
    "MATERIAL_COLORS",
    "ORFP_COLOR",
    "PARKED_COLOR",
    "PREDICTION_COLORS",
    "colormap",
    "prediction_color",
]

RGB = tuple[int, int, int]

#: RGB per actor class (``scenegym.scene.ACTOR_CLASSES`` order: car, suv, truck, bus,
#: pedestrian, cyclist).
CLASS_COLORS: tuple[RGB, ...] = (
    (70, 140, 255),
    (0, 200, 200),
    (255, 165, 0),
    (200, 90, 255),
    (255, 105, 180),
    (255, 235, 60),
)
#: The SDV's box.
EGO_COLOR: RGB = (40, 230, 80)
#: Parked actors' boxes, whatever their class.
PARKED_COLOR: RGB = (150, 150, 150)
#: Ground-truth futures and boxes drawn against predictions.
GT_FUTURE_COLOR: RGB = (255, 255, 255)
#: Off-road false-positive waypoints.
ORFP_COLOR: RGB = (255, 30, 30)
#: Predictions, one colour per model name (:func:`prediction_color`).
PREDICTION_COLORS: tuple[RGB, ...] = (
    (255, 220, 0),
    (255, 80, 200),
    (0, 255, 200),
    (255, 120, 40),
)

#: RGB per map layer, in 3D and in the BEV composite.
LAYER_COLORS: dict[str, RGB] = {
    "drivable": (85, 85, 90),
    "lane_surfaces": (110, 110, 120),
    "lane_boundaries": (230, 230, 230),
    "markings": (250, 220, 60),
    "centerlines": (90, 160, 255),
    "junctions": (200, 120, 60),
    "parking": (60, 120, 200),
    "sidewalks": (170, 150, 120),
    "crosswalks": (245, 245, 245),
    "traffic_lights": (235, 30, 30),
}

#: Traffic lights by state (``scenegym.traffic.signals``: 0 green, 1 yellow, 2 red).
LIGHT_COLORS: tuple[RGB, ...] = ((40, 220, 60), (255, 200, 0), (235, 30, 30))

#: RGB per structure material (``scenegym.scene.MATERIALS``).
MATERIAL_COLORS: dict[str, RGB] = {
    "asphalt": (80, 80, 80),
    "lane_paint": (240, 240, 240),
    "concrete": (180, 180, 170),
    "grass": (60, 170, 60),
    "vehicle_body": (70, 140, 255),
    "building": (190, 120, 90),
    "pole": (200, 200, 200),
    "vegetation": (40, 130, 40),
    "pedestrian": (255, 105, 180),
    "cyclist": (255, 235, 60),
}


def prediction_color(name: str) -> RGB:
    """The colour of a model's predictions: stable per name."""
    return PREDICTION_COLORS[sum(map(ord, name)) % len(PREDICTION_COLORS)]


_CMAP_ANCHORS = np.array(
    [[48, 18, 59], [40, 120, 240], [30, 220, 170], [160, 250, 50], [250, 180, 40], [200, 30, 10]],
    dtype=np.float64,
)
_CMAP_LUT: np.ndarray = np.stack(
    [
        np.interp(
            np.linspace(0, 1, 256), np.linspace(0, 1, len(_CMAP_ANCHORS)), _CMAP_ANCHORS[:, c]
        )
        for c in range(3)
    ],
    axis=-1,
).astype(np.uint8)
_CMAP_PACKED: np.ndarray = (
    (_CMAP_LUT[:, 0].astype(np.uint32) << 24)
    | (_CMAP_LUT[:, 1].astype(np.uint32) << 16)
    | (_CMAP_LUT[:, 2].astype(np.uint32) << 8)
    | np.uint32(255)
)


def colormap(values: np.ndarray, lo: float, hi: float, *, packed: bool = False) -> np.ndarray:
    """Map values to colours with a blue-green-red ramp (256 steps, clamped at both ends).

    Args:
        values: float array ``[N]``; NaN maps to the ``lo`` end.
        lo, hi: the values mapped to the two ends of the ramp (``hi > lo``).
        packed: return Rerun's packed ``0xRRGGBBAA`` uint32 (much faster to log).

    Returns:
        uint8 ``[N, 3]`` RGB, or uint32 ``[N]`` if ``packed``.
    """
    if not hi > lo:
        raise ValueError(f"colormap needs hi > lo, got lo={lo}, hi={hi}")
    t = (np.asarray(values, dtype=np.float32) - lo) * (255.0 / (hi - lo))
    idx = np.clip(np.nan_to_num(t, nan=0.0), 0, 255).astype(np.uint8)
    return _CMAP_PACKED[idx] if packed else _CMAP_LUT[idx]
