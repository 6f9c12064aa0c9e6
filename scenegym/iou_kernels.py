"""Compiled (numba) exact IoU of rotated BEV boxes and greedy rotated NMS.

A box is ``(x, y, l, w, theta)``. The intersection of two boxes is one box's corner polygon
clipped by the other's four edges (Sutherland-Hodgman; convex quadrilaterals meet in at most
eight vertices), its area by the shoelace formula. The plain reference is shapely's polygon
intersection (``tests/test_geometry.py``, ``agents.model.nms_rotated_reference``).

:func:`nms_kernel` computes an IoU only when it is needed (a kept box against a box not yet
suppressed whose circumscribed circle meets its own), and stops after ``max_keep`` kept boxes:
the same kept boxes as suppressing with every pair's IoU, far fewer IoUs.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["iou_matrix", "iou_pairs", "nms_kernel"]

_SX = (0.5, -0.5, -0.5, 0.5)
_SY = (0.5, 0.5, -0.5, -0.5)


@numba.njit(cache=True)
def _corners(box, out):  # pragma: no cover - compiled
    """Counter-clockwise corners ``out [4, 2]`` of ``box [5]`` (front-left first, as
    ``scenegym.geometry.box_corners``; reversed when ``l * w < 0`` to stay counter-clockwise)."""
    c = math.cos(box[4])
    s = math.sin(box[4])
    flip = box[2] * box[3] < 0.0
    for k in range(4):
        m = 3 - k if flip else k
        dx = box[2] * _SX[m]
        dy = box[3] * _SY[m]
        out[k, 0] = box[0] + c * dx - s * dy
        out[k, 1] = box[1] + s * dx + c * dy


@numba.njit(cache=True)
def _polygon_area(px, py, n):  # pragma: no cover - compiled
    area = 0.0
    for k in range(n):
        j = k + 1 if k + 1 < n else 0
        area += px[k] * py[j] - py[k] * px[j]
    return abs(0.5 * area)


@numba.njit(cache=True)
def _intersection(ca, cb, bx, by, tx, ty):  # pragma: no cover - compiled
    """Area of the intersection of CCW quadrilaterals ``ca, cb [4, 2]`` (scratch buffers
    ``bx, by, tx, ty [16]``)."""
    n = 4
    for k in range(4):
        bx[k] = ca[k, 0]
        by[k] = ca[k, 1]
    for e in range(4):
        x1, y1 = cb[e, 0], cb[e, 1]
        f = e + 1 if e < 3 else 0
        ex, ey = cb[f, 0] - x1, cb[f, 1] - y1
        m = 0
        for k in range(n):
            j = k + 1 if k + 1 < n else 0
            sk = ex * (by[k] - y1) - ey * (bx[k] - x1)  # >= 0: left of (inside) the edge
            sj = ex * (by[j] - y1) - ey * (bx[j] - x1)
            if sk >= 0.0:
                tx[m] = bx[k]
                ty[m] = by[k]
                m += 1
            if (sk >= 0.0) != (sj >= 0.0):
                t = sk / (sk - sj)
                tx[m] = bx[k] + t * (bx[j] - bx[k])
                ty[m] = by[k] + t * (by[j] - by[k])
                m += 1
        n = m
        if n < 3:
            return 0.0
        for k in range(n):
            bx[k] = tx[k]
            by[k] = ty[k]
    return _polygon_area(bx, by, n)


@numba.njit(cache=True)
def _iou(ca, cb, area_a, area_b, bx, by, tx, ty):  # pragma: no cover - compiled
    inter = _intersection(ca, cb, bx, by, tx, ty)
    union = area_a + area_b - inter
    if union <= 0.0:
        return 0.0
    return min(max(inter / union, 0.0), 1.0)


@numba.njit(cache=True)
def _all_corners(boxes):  # pragma: no cover - compiled
    n = boxes.shape[0]
    corners = np.empty((n, 4, 2))
    area = np.empty(n)
    radius = np.empty(n)
    for i in range(n):
        _corners(boxes[i], corners[i])
        area[i] = abs(boxes[i, 2] * boxes[i, 3])
        radius[i] = 0.5 * math.hypot(boxes[i, 2], boxes[i, 3])
    return corners, area, radius


@numba.njit(cache=True)
def iou_pairs(a, b):  # pragma: no cover - compiled
    """IoU ``[P]`` of aligned float64 box pairs ``a, b [P, 5]``."""
    ca, aa, _ = _all_corners(a)
    cb, ab, _ = _all_corners(b)
    bx, by, tx, ty = np.empty(16), np.empty(16), np.empty(16), np.empty(16)
    out = np.empty(a.shape[0])
    for p in range(a.shape[0]):
        out[p] = _iou(ca[p], cb[p], aa[p], ab[p], bx, by, tx, ty)
    return out


@numba.njit(cache=True)
def iou_matrix(a, b, eps):  # pragma: no cover - compiled
    """``[N, M]`` IoU of every pair of float64 boxes ``a [N, 5]``, ``b [M, 5]`` (0 without a
    computation where the circumscribed circles are more than ``eps`` apart)."""
    ca, aa, ra = _all_corners(a)
    cb, ab, rb = _all_corners(b)
    bx, by, tx, ty = np.empty(16), np.empty(16), np.empty(16), np.empty(16)
    out = np.zeros((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            d = math.hypot(a[i, 0] - b[j, 0], a[i, 1] - b[j, 1])
            if d <= ra[i] + rb[j] + eps:
                out[i, j] = _iou(ca[i], cb[j], aa[i], ab[j], bx, by, tx, ty)
    return out


@numba.njit(cache=True)
def nms_kernel(boxes, iou_threshold, max_keep):  # pragma: no cover - compiled
    """Greedy NMS of float64 boxes ``[K, 5]`` already in decreasing score order: indices
    (int64, ascending) of the kept boxes, at most ``max_keep`` of them."""
    n = boxes.shape[0]
    corners, area, radius = _all_corners(boxes)
    bx, by, tx, ty = np.empty(16), np.empty(16), np.empty(16), np.empty(16)
    suppressed = np.zeros(n, dtype=np.bool_)
    kept = np.empty(n, dtype=np.int64)
    count = 0
    for i in range(n):
        if suppressed[i]:
            continue
        kept[count] = i
        count += 1
        if count >= max_keep:
            break
        for j in range(i + 1, n):
            if suppressed[j]:
                continue
            d = math.hypot(boxes[i, 0] - boxes[j, 0], boxes[i, 1] - boxes[j, 1])
            if d >= radius[i] + radius[j]:
                continue
            iou = _iou(corners[i], corners[j], area[i], area[j], bx, by, tx, ty)
            if iou > iou_threshold:
                suppressed[j] = True
    return kept[:count]
