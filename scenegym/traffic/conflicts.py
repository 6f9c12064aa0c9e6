"""Oriented-box overlap tests (separating axes), vectorized, with a shapely reference."""

from __future__ import annotations

import numpy as np
import shapely

from scenegym.geometry import box_corners

__all__ = ["boxes_overlap", "boxes_overlap_reference", "overlapping_pairs"]


def boxes_overlap(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Whether boxes ``a[i]`` and ``b[i]`` overlap with positive area.

    Args:
        a, b: float ``[..., 5]`` boxes ``(x, y, l, w, theta)``, broadcastable.
        tol: boxes closer than touching by less than ``tol`` [m] count as separate.

    Returns:
        bool ``[...]``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    ca = box_corners(a)  # [..., 4, 2]
    cb = box_corners(b)
    overlap = np.ones(a.shape[:-1], dtype=bool)
    for theta in (a[..., 4], b[..., 4]):
        for ang in (theta, theta + np.pi / 2):
            axis = np.stack([np.cos(ang), np.sin(ang)], axis=-1)[..., None, :]
            pa = (ca * axis).sum(-1)
            pb = (cb * axis).sum(-1)
            sep = (pa.max(-1) <= pb.min(-1) + tol) | (pb.max(-1) <= pa.min(-1) + tol)
            overlap &= ~sep
    return overlap


def corners_overlap(
    ca: np.ndarray, cb: np.ndarray, ha: np.ndarray, hb: np.ndarray, tol: float = 1e-9
) -> np.ndarray:
    """Separating-axis overlap test on precomputed corners.

    Args:
        ca, cb: float ``[..., 4, 2]`` corners (broadcastable).
        ha, hb: float ``[...]`` headings of the boxes [rad] (their edge directions).

    Returns:
        bool ``[...]``: positive-area overlap.
    """
    overlap = None
    for theta in (ha, hb):
        c, s = np.cos(theta), np.sin(theta)
        for ax, ay in ((c, s), (-s, c)):
            pa = ca[..., 0] * ax[..., None] + ca[..., 1] * ay[..., None]
            pb = cb[..., 0] * ax[..., None] + cb[..., 1] * ay[..., None]
            sep = (pa.max(-1) <= pb.min(-1) + tol) | (pb.max(-1) <= pa.min(-1) + tol)
            overlap = ~sep if overlap is None else overlap & ~sep
    return overlap


def boxes_overlap_reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Plain shapely loop: the reference for :func:`boxes_overlap` (``[N, 5]`` inputs)."""
    out = []
    for ba, bb in zip(np.asarray(a), np.asarray(b)):
        pa = shapely.Polygon(box_corners(ba))
        pb = shapely.Polygon(box_corners(bb))
        out.append(pa.intersection(pb).area > 1e-9)
    return np.array(out, dtype=bool)


def overlapping_pairs(boxes: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Index pairs ``(i, j)``, ``i < j``, of overlapping boxes among ``boxes [A, 5]``.

    A bounding-circle test prunes the pairs before the exact test. Returns int64 ``[P, 2]``.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    n = boxes.shape[0]
    if valid is None:
        valid = np.isfinite(boxes).all(-1)
    idx = np.flatnonzero(valid)
    if len(idx) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    bx = boxes[idx]
    rad = 0.5 * np.hypot(bx[:, 2], bx[:, 3])
    d = np.linalg.norm(bx[:, None, :2] - bx[None, :, :2], axis=-1)
    near = d < rad[:, None] + rad[None, :]
    ii, jj = np.nonzero(np.triu(near, 1))
    if len(ii) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    hit = boxes_overlap(bx[ii], bx[jj])
    out = np.stack([idx[ii[hit]], idx[jj[hit]]], axis=-1).astype(np.int64)
    assert out.size == 0 or out.max() < n
    return out
