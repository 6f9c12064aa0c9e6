"""Recycled output arrays for the LiDAR kernels.

A sweep's arrays are a few megabytes (``[B, Az]`` ranges, hits, labels). Fresh arrays that size
come straight from the operating system (glibc maps them on their own and unmaps them when
freed), so every sweep paid a page fault per 4 kB page on first touch: about 2.5 ms of a paper
sweep's 3 MB of caster outputs, more under load. :func:`empty` hands out arrays backed by
buffers that are reused once nothing refers to them any more (every view of a buffer holds a
reference to it, so a buffer in use is never handed out twice).

The contents of an array from :func:`empty` are arbitrary, as ``np.empty``'s: the kernels
write every element.
"""

from __future__ import annotations

import math
import sys
import threading

import numpy as np

__all__ = ["empty"]

# Buffers kept for reuse, in all (bytes): beyond this, arrays are plain np.empty.
_MAX_BYTES = 32 << 20
# Smaller arrays cost no page faults worth avoiding (glibc serves them from its heap).
_MIN_BYTES = 128 << 10

_lock = threading.Lock()
_buffers: list[np.ndarray] = []
_held = [0]


def empty(shape: tuple[int, ...], dtype: type | np.dtype) -> np.ndarray:
    """An uninitialised C-contiguous array of ``shape`` and ``dtype``, as ``np.empty``'s, backed
    by a recycled buffer of the same size when one is free (no page faults)."""
    dtype = np.dtype(dtype)
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes < _MIN_BYTES:
        return np.empty(shape, dtype)
    with _lock:
        for buf in _buffers:
            # Free: referenced only by the list, this loop and getrefcount's argument.
            if buf.nbytes == nbytes and sys.getrefcount(buf) == 3:
                return buf.view(dtype).reshape(shape)
        if _held[0] + nbytes > _MAX_BYTES:
            return np.empty(shape, dtype)
        buf = np.empty(nbytes, np.uint8)
        _buffers.append(buf)
        _held[0] += nbytes
        return buf.view(dtype).reshape(shape)
