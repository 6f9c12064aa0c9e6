"""LiDAR sweeps as points: range image to ego-frame points, and the history of recent sweeps.

A sweep is stored as a range image (``range [B, Az]`` float32 metres, 0 for no return, and
``intensity [B, Az]`` uint8) with the sensor's beam and azimuth tables. :class:`SweepProjector`
turns it into float32 ``[P, 4]`` points ``(x, y, z, intensity in [0, 1])`` in the ego frame, in
row-major order of the hits; :func:`points_from_range_image_reference` is the plain float64
version it is tested against. :class:`SweepHistory` keeps the point clouds of the last frames of a
scene so that consecutive BEV featurizations (env steps, dataset samples, replays) project each
sweep once.
"""

from __future__ import annotations

import collections
from collections.abc import Hashable
from typing import Protocol

import numpy as np

__all__ = [
    "SweepProjector",
    "points_from_range_image_reference",
    "SweepSource",
    "SweepHistory",
]


class SweepProjector:
    """Range image -> ego-frame points for one sensor (direction table precomputed, float32).

    Args:
        beam_angles: float ``[B]`` vertical beam angles [rad].
        azimuths: float ``[Az]`` column azimuths [rad], ego frame.
        sensor_offset: float ``[3]`` sensor position in the ego frame [m].
    """

    def __init__(
        self, beam_angles: np.ndarray, azimuths: np.ndarray, sensor_offset: np.ndarray
    ) -> None:
        el = np.asarray(beam_angles, dtype=np.float64)[:, None]
        az = np.asarray(azimuths, dtype=np.float64)[None, :]
        self.offset = np.asarray(sensor_offset, dtype=np.float32).reshape(3)
        shape = (el.shape[0], az.shape[1])
        self.dirs = np.stack(
            [
                np.cos(el) * np.cos(az),
                np.cos(el) * np.sin(az),
                np.broadcast_to(np.sin(el), shape),
            ]
        ).astype(np.float32)  # [3, B, Az]

    def __call__(self, rng: np.ndarray, intensity: np.ndarray) -> np.ndarray:
        """``(range [B, Az] m, intensity uint8 [B, Az])`` -> float32 ``[P, 4]`` (x, y, z, i in [0, 1])."""
        if rng.shape != self.dirs.shape[1:] or intensity.shape != rng.shape:
            raise ValueError(
                f"range and intensity must be {list(self.dirs.shape[1:])}, "
                f"got {list(rng.shape)} and {list(intensity.shape)}"
            )
        hit = rng > 0
        r = rng[hit].astype(np.float32)
        pts = np.empty((r.shape[0], 4), dtype=np.float32)
        for c in range(3):
            pts[:, c] = self.offset[c] + r * self.dirs[c][hit]
        pts[:, 3] = intensity[hit].astype(np.float32) * np.float32(1 / 255)
        return pts


def points_from_range_image_reference(
    rng: np.ndarray,
    intensity: np.ndarray,
    beam_angles: np.ndarray,
    azimuths: np.ndarray,
    sensor_offset: np.ndarray,
) -> np.ndarray:
    """Plain float64 version of :class:`SweepProjector` (the reference of its tests).

    Returns:
        float32 ``[P, 4]`` ``(x, y, z, intensity in [0, 1])``, hits in row-major order.
    """
    b_idx, a_idx = np.nonzero(rng > 0)
    r = rng[b_idx, a_idx].astype(np.float64)
    el = np.asarray(beam_angles, dtype=np.float64)[b_idx]
    az = np.asarray(azimuths, dtype=np.float64)[a_idx]
    off = np.asarray(sensor_offset, dtype=np.float64)
    pts = np.empty((r.shape[0], 4), dtype=np.float32)
    pts[:, 0] = off[0] + r * np.cos(el) * np.cos(az)
    pts[:, 1] = off[1] + r * np.cos(el) * np.sin(az)
    pts[:, 2] = off[2] + r * np.sin(el)
    pts[:, 3] = intensity[b_idx, a_idx].astype(np.float32) / 255.0
    return pts


class SweepSource(Protocol):
    """Anything with ``lidar(frame) -> float32 [P, 4]`` ego-frame points (a ``Scene``)."""

    def lidar(self, frame: int) -> np.ndarray: ...


class SweepHistory:
    """The ego-frame point clouds of recent frames, each computed once (an LRU cache).

    ``window(scene, frame)`` returns the sweeps of frames ``frame - T_h + 1 .. frame`` (those
    >= 0) as ``{frame: float32 [P, 4]}``, ready for ``scenegym.bev.featurize(..., sweeps=...)``.
    Entries are keyed by ``(key, frame)``; ``key`` names the scene (default: the scene object's
    identity), so one history can serve samples of several scenes. At most ``capacity`` sweeps are
    kept (default ``t_history``: exactly one window).

    Args:
        t_history: ``T_h``, sweeps per window (current included).
        capacity: sweeps kept; at least ``t_history``.
    """

    def __init__(self, t_history: int, capacity: int | None = None) -> None:
        if isinstance(t_history, bool) or int(t_history) != t_history or t_history < 1:
            raise ValueError(f"t_history must be a positive integer, got {t_history!r}")
        self.t_history = int(t_history)
        cap = self.t_history if capacity is None else int(capacity)
        if cap < self.t_history:
            raise ValueError(f"capacity must be >= t_history = {t_history}, got {capacity!r}")
        self.capacity = cap
        self._sweeps: collections.OrderedDict[tuple[Hashable, int], np.ndarray] = (
            collections.OrderedDict()
        )

    def __len__(self) -> int:
        return len(self._sweeps)

    def clear(self) -> None:
        """Forget every sweep."""
        self._sweeps.clear()

    def window(
        self, scene: SweepSource, frame: int, key: Hashable | None = None
    ) -> dict[int, np.ndarray]:
        """The sweeps of the history window ending at ``frame``: ``{f: float32 [P, 4]}``."""
        scene_key: Hashable = id(scene) if key is None else key
        out: dict[int, np.ndarray] = {}
        for f in range(max(0, frame - self.t_history + 1), frame + 1):
            entry = (scene_key, f)
            pts = self._sweeps.get(entry)
            if pts is None:
                pts = scene.lidar(f)
                self._sweeps[entry] = pts
            else:
                self._sweeps.move_to_end(entry)
            out[f] = pts
        while len(self._sweeps) > self.capacity:
            self._sweeps.popitem(last=False)
        return out

    def __getstate__(self) -> dict[str, object]:
        # Sweeps are a cache: a pickled history (a DataLoader worker's copy) starts empty.
        state = dict(self.__dict__)
        state["_sweeps"] = collections.OrderedDict()
        return state
