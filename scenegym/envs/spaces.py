"""Gymnasium spaces of the env that pickle small (vector envs send them to every worker)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["CompactBox"]


def _compact(bound: np.ndarray) -> np.ndarray:
    """The smallest array that broadcasts to ``bound`` (size 1 along every constant axis)."""
    for axis in range(bound.ndim):
        first = bound.take([0], axis=axis)
        if bound.shape[axis] > 1 and np.array_equal(bound, np.broadcast_to(first, bound.shape)):
            bound = first
    return np.ascontiguousarray(bound)


class CompactBox(spaces.Box):
    """A ``spaces.Box`` that pickles its bounds as the small arrays they broadcast from.

    A plain ``Box`` pickles ``low``, ``high`` and their ``bounded_*`` masks in full: 7.7 MB for
    the observation space of the ``cpu`` preset, whose bounds are all 0 and 1. This one pickles
    to a few hundred bytes and unpickles to an equal space (its ``np_random`` state included).
    """

    def __init__(self, low: Any, high: Any, shape: tuple[int, ...], dtype: Any) -> None:
        shape = tuple(int(n) for n in shape)
        low = np.array(np.broadcast_to(low, shape)) if np.ndim(low) else low
        high = np.array(np.broadcast_to(high, shape)) if np.ndim(high) else high
        super().__init__(low, high, shape, dtype)

    def __reduce__(self) -> tuple[Any, ...]:
        args = (_compact(self.low), _compact(self.high), self.shape, self.dtype)
        return (type(self), args, {"_np_random": self._np_random})
