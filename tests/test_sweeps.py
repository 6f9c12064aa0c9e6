"""Range image to points (fast projector against the plain reference) and the sweep history."""

from __future__ import annotations

import numpy as np
import pytest

from scenegym.sweeps import SweepHistory, SweepProjector, points_from_range_image_reference


def test_projector_matches_reference() -> None:
    rng = np.random.default_rng(0)
    beams = np.deg2rad(np.linspace(3.0, -25.0, 16))
    az = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    offset = np.array([1.2, 0.0, 1.8])
    r = rng.uniform(1.0, 90.0, (16, 90)).astype(np.float32)
    r[rng.random(r.shape) < 0.3] = 0.0  # no return
    inten = rng.integers(0, 256, r.shape).astype(np.uint8)
    fast = SweepProjector(beams, az, offset)(r, inten)
    ref = points_from_range_image_reference(r, inten, beams, az, offset)
    assert fast.dtype == np.float32 and fast.shape == ref.shape == (int((r > 0).sum()), 4)
    np.testing.assert_allclose(fast, ref, atol=1e-4)  # float32 arithmetic, up to 90 m
    with pytest.raises(ValueError, match="range and intensity must be"):
        SweepProjector(beams, az, offset)(r[:, :10], inten[:, :10])


class _Counting:
    """A scene-like source whose sweep ``f`` is ``[[f]]``; counts the calls."""

    def __init__(self) -> None:
        self.calls: list[int] = []

    def lidar(self, frame: int) -> np.ndarray:
        self.calls.append(frame)
        return np.full((1, 4), frame, np.float32)


def test_history_computes_each_sweep_once_and_evicts_the_oldest() -> None:
    scene = _Counting()
    hist = SweepHistory(3)
    assert list(hist.window(scene, 0)) == [0]
    assert list(hist.window(scene, 4)) == [2, 3, 4]
    assert list(hist.window(scene, 5)) == [3, 4, 5]
    assert scene.calls == [0, 2, 3, 4, 5] and len(hist) == 3
    assert float(hist.window(scene, 5)[4][0, 0]) == 4.0 and scene.calls[-1] == 5
    other = _Counting()  # another scene: its own entries
    hist.window(other, 5)
    assert other.calls == [3, 4, 5]
    shared = SweepHistory(2, capacity=4)
    shared.window(scene, 9, key="a")
    shared.window(other, 9, key="b")
    shared.window(scene, 9, key="a")
    assert len(shared) == 4 and scene.calls[-2:] == [8, 9]
    hist.clear()
    assert len(hist) == 0
    with pytest.raises(ValueError, match="capacity"):
        SweepHistory(3, capacity=2)
    with pytest.raises(ValueError, match="t_history"):
        SweepHistory(0)
