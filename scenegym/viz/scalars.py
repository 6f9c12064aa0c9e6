"""Training curves as Rerun scalars: ``ScalarLogger(path).log(step, {"loss/total": ...})``."""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from scenegym.viz.recording import Recording, new_recording

__all__ = ["STEP_TIMELINE", "ScalarLogger"]

#: Sequence timeline of the optimisation step.
STEP_TIMELINE = "step"


def _entity(key: str) -> str:
    parts = [p for p in key.split("/") if p]
    if not parts:
        raise ValueError(f"values keys must be non-empty names, got {key!r}")
    return "metrics/" + "/".join(rr.escape_entity_path_part(p) for p in parts)


class ScalarLogger:
    """Log named scalars per step to an ``.rrd`` file (entity ``metrics/<key>``, timeline ``step``).

    Keys may hold ``/`` to group curves (``"loss/ellipse"`` -> ``metrics/loss/ellipse``). The
    file is written atomically on ``close()``.

    Args:
        path: the target ``.rrd`` file.
        app_id: the Rerun application id.
        recording_id: recording id; a random one if None.

    Example:
        >>> with ScalarLogger("/tmp/train.rrd") as log:  # doctest: +SKIP
        ...     log.log(0, {"loss/total": 1.5, "lr": 1e-3})
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        app_id: str = "agents-train",
        recording_id: str | None = None,
    ) -> None:
        blueprint = rrb.Blueprint(rrb.TimeSeriesView(name="Metrics", origin="metrics"))
        self.rec: Recording = new_recording(
            app_id, path, recording_id=recording_id, blueprint=blueprint
        )
        self._styled: set[str] = set()
        self.rows = 0

    @property
    def path(self) -> Path:
        return self.rec.path

    def log(self, step: int, values: dict[str, float]) -> None:
        """Log ``values`` at ``step``.

        Args:
            step: non-negative integer step.
            values: name -> real number; non-finite values are logged as NaN (a gap in the curve).
        """
        if self.rec.closed:
            raise ValueError("ScalarLogger.log called after close()")
        if isinstance(step, bool) or not isinstance(step, numbers.Integral) or step < 0:
            raise ValueError(f"step must be a non-negative integer, got {step!r}")
        if not isinstance(values, dict):
            raise ValueError(f"values must be a dict of name -> float, got {type(values).__name__}")
        clean: dict[str, float] = {}
        for key, value in values.items():
            if not isinstance(key, str):
                raise ValueError(f"values keys must be strings, got {key!r}")
            v: Any = value.item() if hasattr(value, "item") else value
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise ValueError(f"values[{key!r}] must be a real number, got {value!r}")
            clean[_entity(key)] = float(v) if math.isfinite(float(v)) else math.nan
        self.rec.set_time(STEP_TIMELINE, sequence=int(step))
        for entity, v in clean.items():
            if entity not in self._styled:
                self._styled.add(entity)
                name = entity.removeprefix("metrics/")
                self.rec.log(entity, rr.SeriesLines(names=[name]), static=True)
            self.rec.log(entity, rr.Scalars(v))
            self.rows += 1

    def close(self) -> Path:
        """Write the file (atomically); idempotent. Returns its path."""
        return self.rec.close()

    def __enter__(self) -> ScalarLogger:
        return self

    def __exit__(self, exc_type: Any, exc_val: Any, exc_tb: Any) -> None:
        self.close()
