"""Recording streams that save to ``.rrd`` files atomically, and the default blueprint.

A recording is written to a hidden temporary file beside its target and renamed onto the target
when it is closed, so that a reader never sees a half-written ``.rrd`` under the final name.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import re
import uuid
import weakref
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

__all__ = [
    "FRAME_TIMELINE",
    "TIME_TIMELINE",
    "Recording",
    "default_blueprint",
    "new_recording",
    "set_frame",
]

#: Sequence timeline: the frame index (10 Hz).
FRAME_TIMELINE = "frame"
#: Duration timeline: seconds since the first frame.
TIME_TIMELINE = "time"

_APP_ID_BAD = re.compile(r"[^A-Za-z0-9_-]")
_OPEN: weakref.WeakSet[Recording] = weakref.WeakSet()


def default_blueprint() -> rrb.Blueprint:
    """The default layout: a 3D view of ``world``, a BEV view of ``bev`` and a metrics time series.

    Returns:
        A ``rerun.blueprint.Blueprint`` (3D view on the left; BEV images above the metrics plots on
        the right).
    """
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="3D", origin="world"),
            rrb.Vertical(
                rrb.Spatial2DView(name="BEV", origin="bev"),
                rrb.TimeSeriesView(name="Metrics", origin="metrics"),
                row_shares=[3, 2],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


class Recording(rr.RecordingStream):
    """A ``rerun.RecordingStream`` saving to one ``.rrd`` file, written atomically.

    Data go to a temporary file beside ``path``; ``close()`` (or leaving a ``with`` block, or the
    end of the process) flushes the stream and renames the file onto ``path``.

    Args:
        application_id: the Rerun application id; characters other than letters, digits, ``_``
            and ``-`` become ``-``.
        path: the target ``.rrd`` file; its parent folder is created if needed.
        recording_id: recording id; a random one if None.
        blueprint: default blueprint stored in the file; None for ``default_blueprint()``, False
            for none.
    """

    def __init__(
        self,
        application_id: str,
        path: str | os.PathLike[str],
        *,
        recording_id: str | None = None,
        blueprint: rrb.Blueprint | bool | None = None,
    ) -> None:
        if not isinstance(application_id, str) or not application_id.strip():
            raise ValueError(f"application_id must be a non-empty string, got {application_id!r}")
        # Rerun turns other ids into entry names with a hash suffix ("a.b" -> "a-b28e4") and a
        # warning; map them to a readable id instead ("agents.evaluate" -> "agents-evaluate").
        application_id = _APP_ID_BAD.sub("-", application_id.strip())
        target = Path(path)
        if target.suffix != ".rrd":
            raise ValueError(f"path must end in '.rrd', got {str(path)!r}")
        super().__init__(application_id, recording_id=recording_id or uuid.uuid4().hex)
        target.parent.mkdir(parents=True, exist_ok=True)
        self.path = target
        self.tmp_path = target.with_name(f".{target.name}.{uuid.uuid4().hex[:8]}.tmp")
        self.closed = False
        # Wall-clock timelines would make every file differ and add a column per row.
        self.set_log_time_enabled(False)
        self.set_log_tick_enabled(False)
        bp = default_blueprint() if blueprint is None else (blueprint or None)
        self.save(self.tmp_path, default_blueprint=bp)  # type: ignore[arg-type]
        _OPEN.add(self)

    def close(self) -> Path:
        """Flush everything, close the file and rename it onto ``path``; idempotent.

        Returns:
            The final path.
        """
        if not self.closed:
            self.closed = True
            _OPEN.discard(self)
            self.flush()
            self.disconnect()
            os.replace(self.tmp_path, self.path)
        return self.path

    def abort(self) -> None:
        """Stop recording and delete the temporary file; ``path`` is left untouched."""
        if not self.closed:
            self.closed = True
            _OPEN.discard(self)
            self.disconnect()
            with contextlib.suppress(FileNotFoundError):
                self.tmp_path.unlink()

    def __enter__(self) -> Recording:
        super().__enter__()
        return self

    def __exit__(self, exc_type: Any, exc_val: Any, exc_tb: Any) -> None:
        super().__exit__(exc_type, exc_val, exc_tb)
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __del__(self) -> None:
        if not getattr(self, "closed", True):
            with contextlib.suppress(Exception):
                self.close()
        if hasattr(self, "inner"):  # absent when __init__ failed before the stream existed
            super().__del__()


@atexit.register
def _close_open_recordings() -> None:
    for rec in list(_OPEN):
        with contextlib.suppress(Exception):
            rec.close()


def new_recording(
    app_id: str,
    path: str | os.PathLike[str],
    *,
    recording_id: str | None = None,
    blueprint: rrb.Blueprint | bool | None = None,
) -> Recording:
    """A new recording stream saving to ``path`` (atomically, on ``close()``).

    Args:
        app_id: the Rerun application id, e.g. ``"scenegym-replay"``.
        path: the target ``.rrd`` file.
        recording_id: recording id; a random one if None.
        blueprint: default blueprint; None for ``default_blueprint()``, False for none.

    Returns:
        A ``Recording`` (a ``rerun.RecordingStream``); call ``close()`` when done or use it as a
        context manager.

    Example:
        >>> with new_recording("demo", "/tmp/demo.rrd") as rec:  # doctest: +SKIP
        ...     rec.log("world/point", rr.Points3D([[0, 0, 0]]))
    """
    return Recording(app_id, path, recording_id=recording_id, blueprint=blueprint)


def set_frame(rec: rr.RecordingStream, frame: int, dt: float = 0.1) -> None:
    """Set both timelines: ``frame`` (sequence) and ``time`` (duration ``frame * dt`` [s])."""
    if int(frame) != frame or frame < 0:
        raise ValueError(f"frame must be a non-negative integer, got {frame!r}")
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    rec.set_time(FRAME_TIMELINE, sequence=int(frame))
    rec.set_time(TIME_TIMELINE, duration=int(frame) * float(dt))
