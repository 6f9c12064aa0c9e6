"""Recording streams that save to ``.rrd`` files atomically, and the default blueprint.

A recording is written to a hidden temporary file beside its target and renamed onto the target
when it is closed, so that a reader never sees a half-written ``.rrd`` under the final name.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import re
import uuid
import weakref
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

__all__ = [
    "FRAME_TIMELINE",
    "TIME_TIMELINE",
    "MetricPlot",
    "Recording",
    "default_blueprint",
    "env_plots",
    "eye_controls",
    "new_recording",
    "blueprint_views",
    "empty_views",
    "entity_rows",
    "prediction_plots",
    "scene_plots",
    "set_frame",
]

#: Sequence timeline: the frame index (10 Hz).
FRAME_TIMELINE = "frame"
#: Duration timeline: seconds since the first frame.
TIME_TIMELINE = "time"

_APP_ID_BAD = re.compile(r"[^A-Za-z0-9_-]")
_OPEN: weakref.WeakSet[Recording] = weakref.WeakSet()


#: A metrics plot: its title and the entity paths (absolute, ``/metrics/...``) it shows.
MetricPlot = tuple[str, tuple[str, ...]]

#: Eye of the 3D view relative to the SDV [m]: this far behind it, this high, looking this far
#: ahead (about 60 m from the SDV).
_EYE_BEHIND, _EYE_HEIGHT, _EYE_AHEAD = 35.0, 45.0, 10.0


def scene_plots(with_lidar: bool = True) -> list[MetricPlot]:
    """The plots of ``metrics/scene/*`` (``scenegym.viz.scene.log_frame``), one per unit."""
    plots: list[MetricPlot] = [
        ("Ego speed [m/s]", ("/metrics/scene/ego_speed",)),
        ("Actors [count]", ("/metrics/scene/actors",)),
    ]
    if with_lidar:
        plots.append(("LiDAR returns [count]", ("/metrics/scene/lidar_points",)))
    return plots


def prediction_plots(names: Sequence[str]) -> list[MetricPlot]:
    """The plots of ``metrics/<name>/*`` (``scenegym.viz.predictions.log_predictions``)."""
    return [
        ("Detections [count]", tuple(f"/metrics/{n}/detections" for n in names)),
        ("Off-road waypoints [fraction]", tuple(f"/metrics/{n}/orfp_rate" for n in names)),
    ]


def env_plots() -> list[MetricPlot]:
    """The plots of ``metrics/env/*`` (``scenegym.viz.RerunRecorder``), one per unit."""
    env = "/metrics/env"
    return [
        ("Reward", (f"{env}/reward", f"{env}/l2_term", f"{env}/fp_term")),
        ("Env l2 [m]", (f"{env}/l2", f"{env}/l2_3s")),
        ("Env rates [fraction]", (f"{env}/recall", f"{env}/precision", f"{env}/orfp_box")),
        (
            "Env counts",
            (f"{env}/n_gt", f"{env}/n_detections", f"{env}/n_matched", f"{env}/n_false_positives"),
        ),
    ]


def eye_controls(focus: Iterable[float] | None = None) -> rrb.EyeControls3D:
    """An orbital eye that follows ``world/ego``, about 60 m behind and above the SDV.

    Args:
        focus: ``(x, y, theta)`` world pose of the SDV at the first frame [m, rad]; without it
            the eye only tracks the SDV, at the viewer's default distance.
    """
    if focus is None:
        return rrb.EyeControls3D(kind="Orbital", tracking_entity="world/ego")
    x, y, theta = (float(v) for v in list(focus)[:3])
    c, s = math.cos(theta), math.sin(theta)
    return rrb.EyeControls3D(
        kind="Orbital",
        tracking_entity="world/ego",
        position=[x - _EYE_BEHIND * c, y - _EYE_BEHIND * s, _EYE_HEIGHT],
        look_target=[x + _EYE_AHEAD * c, y + _EYE_AHEAD * s, 0.0],
        eye_up=[0.0, 0.0, 1.0],
    )


def default_blueprint(
    *,
    focus: Iterable[float] | None = None,
    plots: Sequence[MetricPlot] | None = None,
    bev: bool = True,
) -> rrb.Blueprint:
    """The default layout: a 3D view following the SDV, the BEV inputs and one plot per unit.

    Args:
        focus: ``(x, y, theta)`` of the SDV at the first frame, where the 3D eye starts
            (:func:`eye_controls`).
        plots: the metrics plots; :func:`scene_plots` if None. Each is a ``TimeSeriesView`` of
            its entities only, so that values of different units never share an axis.
        bev: include the BEV view (a recording without ``bev/*`` leaves it out).

    Returns:
        A ``rerun.blueprint.Blueprint``: the 3D view of ``world`` on the left; on the right the
        BEV view of ``bev`` above the metrics plots (origin ``metrics``).
    """
    plot_views = [
        rrb.TimeSeriesView(name=name, origin="metrics", contents=list(paths))
        for name, paths in (scene_plots() if plots is None else plots)
    ]
    right: rrb.Container = rrb.Vertical(*plot_views)
    if bev:
        right = rrb.Vertical(rrb.Spatial2DView(name="BEV", origin="bev"), right, row_shares=[3, 2])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="3D", origin="world", eye_controls=eye_controls(focus)),
            right,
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


def entity_rows(path: str | os.PathLike[str]) -> dict[str, tuple[int, int]]:
    """Per entity of a recording file: ``(temporal rows, static rows)``."""
    rows: dict[str, tuple[int, int]] = {}
    for chunk in RrdReader(Path(path)).stream():
        t, st = rows.get(chunk.entity_path, (0, 0))
        n = int(chunk.num_rows)
        rows[chunk.entity_path] = (t, st + n) if chunk.is_static else (t + n, st)
    return rows


def blueprint_views(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """Per view of a file's blueprint, by display name: ``origin``, ``queries`` (its contents)
    and, for a 3D view, ``eye`` (the ``EyeControls3D`` components)."""
    stores = RrdReader(Path(path)).blueprints()
    if not stores:
        return {}
    by_id: dict[str, dict[str, Any]] = {}
    for chunk in RrdReader(Path(path)).stream(store=stores[0]):
        parts = chunk.entity_path.strip("/").split("/")
        if parts[0] != "view" or len(parts) < 2:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names

        def last(column: str, names: list[str] = names, batch: Any = batch) -> Any:
            return batch.column(names.index(column)).to_pylist()[-1]

        view = by_id.setdefault(parts[1], {"queries": ["$origin/**"]})
        if "ViewBlueprint:display_name" in names:
            view["name"] = last("ViewBlueprint:display_name")[0]
            view["origin"] = last("ViewBlueprint:space_origin")[0]
        if "ViewContents:query" in names:
            view["queries"] = last("ViewContents:query")
        eye = [n for n in names if n.startswith("EyeControls3D:")]
        if eye:
            view["eye"] = {n: last(n) for n in eye}
    return {str(v["name"]): v for v in by_id.values() if "name" in v}


def _matches(entity: str, query: str, origin: str) -> bool:
    query = query.replace("$origin", "/" + origin.strip("/"))
    if query.endswith("/**"):
        return entity == query[:-3] or entity.startswith(query[:-2])
    return entity == query


def empty_views(path: str | os.PathLike[str]) -> list[str]:
    """Names of the views of a file's blueprint that no logged entity of the file fills."""
    filled = [e for e, (t, st) in entity_rows(path).items() if t or st]
    return [
        name
        for name, view in blueprint_views(path).items()
        if not any(
            _matches(e, str(q), str(view["origin"])) for e in filled for q in view["queries"]
        )
    ]
