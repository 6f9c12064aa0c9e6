"""Progress bars of long work (tqdm), throttled when they are written to a file or a pipe.

On a terminal a bar redraws in place several times a second. Written to a log (CI, ``demo.sh >
log``) every redraw is a new line, so there :func:`progress` redraws at most every
``LOG_INTERVAL`` seconds (and at the end): a long job adds a few lines, not thousands.
``SCENEGYM_PROGRESS_INTERVAL`` (seconds) overrides that interval.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import IO, Any

__all__ = ["LOG_INTERVAL", "progress", "redraw_interval"]

#: Seconds between redraws of a bar that does not go to a terminal.
LOG_INTERVAL = 30.0
_TERMINAL_INTERVAL = 0.1


def redraw_interval(stream: IO[str] | None = None) -> float:
    """Seconds between redraws of a bar written to ``stream`` (default: stderr)."""
    env = os.environ.get("SCENEGYM_PROGRESS_INTERVAL")
    if env:
        try:
            value = float(env)
        except ValueError:
            raise ValueError(
                f"SCENEGYM_PROGRESS_INTERVAL must be a number of seconds, got {env!r}"
            ) from None
        if value >= 0:
            return value
        raise ValueError(f"SCENEGYM_PROGRESS_INTERVAL must be >= 0 seconds, got {env!r}")
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return _TERMINAL_INTERVAL if callable(isatty) and isatty() else LOG_INTERVAL


def progress(iterable: Iterable[Any] | None = None, *, desc: str, **kwargs: Any) -> Any:
    """A ``tqdm`` bar over ``iterable`` (or a manual one), throttled off a terminal.

    Args:
        iterable: what to iterate; None for a bar updated with ``.update(n)``.
        desc: the label of the bar.
        kwargs: passed to ``tqdm`` (``total``, ``unit``, ``disable``, ``file``, ``leave``...);
            ``mininterval`` defaults to :func:`redraw_interval` of the bar's stream.
    """
    from tqdm import tqdm

    stream = kwargs.get("file")
    interval = redraw_interval(stream)
    kwargs.setdefault("mininterval", interval)
    if interval >= LOG_INTERVAL:
        # Off a terminal (no width: tqdm prints the counts without a bar); the monitor thread
        # must not redraw sooner.
        kwargs.setdefault("maxinterval", max(interval, 10.0))
    else:
        kwargs.setdefault("dynamic_ncols", True)
    return tqdm(iterable, desc=desc, **kwargs)
