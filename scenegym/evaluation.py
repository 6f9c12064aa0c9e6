"""The evaluation harness: the paper's protocol plus baselines, compliance metrics and subsets.

:class:`Evaluator` accumulates frames and returns an :class:`EvaluationResult`:

* detection: AP at BEV IoU 0.5 and the score threshold where the model reaches 0.8 recall;
* on the true positives at that threshold (the paper's protocol): l2 Avg / @3s, CtrORFP and
  BoxORFP Avg / @3s (raster, :mod:`scenegym.metrics`), and the vector-map compliance metrics
  ``dac_3s``, ``offroad_traj``, ``edge_dist_3s`` (:mod:`scenegym.compliance`) when a
  :class:`~scenegym.compliance.VectorMap` is given;
* ``baselines``: the kinematic baselines (:mod:`scenegym.baselines`) on the same matched actors;
* ``subsets``: the same metrics on the ``moving`` matched actors (more than 1 m in 3 s), and
  per ground-truth manoeuvre (``by_manoeuvre``: :func:`manoeuvres`);
* ``oracle``: the second stage run on the ground-truth boxes (every actor; isolates prediction
  from detection) when the caller adds oracle trajectories;
* ``ground_truth``: the compliance metrics of the true futures (the floor of the absolute ones).

Every metric is a ratio of sums over actors (``num / den``, :func:`metric_terms`), so a mean
over any set of actors, or over a resample of scenes (:mod:`scenegym.bootstrap`), is exact.
:meth:`Evaluator.records` exports the per-actor terms for that (``agents compare``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from scenegym.baselines import BASELINES
from scenegym.compliance import VectorMap, dac, edge_distance, offroad_trajectory
from scenegym.geometry import Grid, wrap_angle
from scenegym.metrics import (
    _horizon_index,
    _to_numpy,
    average_precision,
    match_detections,
    orfp,
    recall_threshold,
)

__all__ = [
    "FROM_DETECTION",
    "MANOEUVRES",
    "MANOEUVRE_TURN_DEG",
    "METRICS",
    "MOVING_DISTANCE",
    "ActorRows",
    "EvaluationResult",
    "Evaluator",
    "manoeuvres",
    "metric_terms",
    "moving_actors",
    "score_predictions",
    "summarize_rows",
]

#: The baseline key of constant velocity rolled out from each true positive's detected box
#: (its position and heading) with the actor's true velocity: the model's own start, so the
#: model's l2 against it measures the prediction alone (the ``BASELINES`` start from the true box).
FROM_DETECTION = "constant_velocity_from_detection"

#: The prediction metrics of the tables (``results.json`` keys), in order.
METRICS: tuple[str, ...] = (
    "l2_avg",
    "l2_3s",
    "ctr_orfp_avg",
    "ctr_orfp_3s",
    "box_orfp_avg",
    "box_orfp_3s",
    "dac_3s",
    "offroad_traj",
    "edge_dist_3s",
)

#: [m] an actor is ``moving`` when its true centre moves more than this in 3 s.
MOVING_DISTANCE = 1.0

#: Ground-truth manoeuvres over the 3 s horizon (:func:`manoeuvres`; the ``manoeuvre:<name>``
#: subsets of ``agents compare``).
MANOEUVRES: tuple[str, ...] = ("static", "from_off_road", "straight", "curve", "turn", "u_turn")

#: [deg] the heading changes bounding ``straight`` / ``curve`` / ``turn`` / ``u_turn``.
MANOEUVRE_TURN_DEG = (10.0, 45.0, 135.0)


@dataclasses.dataclass(frozen=True)
class ActorRows:
    """Per-actor outcomes of ``N`` predictions with ``T`` waypoints.

    Attributes:
        err: float64 ``[N, T]`` centre error [m], NaN where the ground truth is unknown.
        ctr, box: bool ``[N, T]`` CtrORFP / BoxORFP flags.
        dac: float64 ``[N]`` 1 where the 3 s box complies (nuPlan DAC), 0 where not, NaN
            without a vector map.
        offroad: float64 ``[N]`` 1 where the trajectory leaves the drivable area, NaN without map.
        edge: float64 ``[N]`` signed distance of the 3 s box to the road edge [m], NaN without map.
    """

    err: np.ndarray
    ctr: np.ndarray
    box: np.ndarray
    dac: np.ndarray
    offroad: np.ndarray
    edge: np.ndarray

    @staticmethod
    def concat(rows: list[ActorRows], t: int) -> ActorRows:
        """Rows stacked in order (an empty list gives ``N = 0`` with ``T = t``)."""
        if not rows:
            return ActorRows(
                np.zeros((0, t)),
                np.zeros((0, t), bool),
                np.zeros((0, t), bool),
                np.zeros(0),
                np.zeros(0),
                np.zeros(0),
            )
        return ActorRows(
            *(
                np.concatenate([getattr(r, f.name) for r in rows])
                for f in dataclasses.fields(ActorRows)
            )
        )

    def take(self, index: np.ndarray) -> ActorRows:
        """The rows at ``index`` (int or bool array)."""
        return ActorRows(*(getattr(self, f.name)[index] for f in dataclasses.fields(ActorRows)))

    def __len__(self) -> int:
        return int(self.err.shape[0])


def score_predictions(
    pred: Any,
    gt_future: Any,
    gt_valid: Any,
    drivable: Any,
    grid: Grid,
    *,
    horizon: int,
    vector_map: VectorMap | None = None,
) -> ActorRows:
    """Score ``N`` predicted trajectories against their ground truth.

    Args:
        pred: ``[N, T, 5]`` predicted boxes (the frame's ego frame).
        gt_future: ``[N, T, 5]`` true future boxes.
        gt_valid: bool ``[N, T]`` where the ground truth exists.
        drivable: ``[n_x, n_y]`` drivable raster of the frame (ORFP, the paper's).
        grid: its grid.
        horizon: 1-based waypoint of the "@3s" metrics.
        vector_map: the frame's drivable surface for ``dac``, ``offroad``, ``edge``; None: NaN.
    """
    p = _to_numpy(pred, "pred").reshape(-1, *np.shape(pred)[-2:])
    g = np.where(np.asarray(gt_valid, bool)[..., None], _to_numpy(gt_future, "gt_future"), np.nan)
    n, t = p.shape[:2]
    h = _horizon_index(horizon, t)
    err = np.linalg.norm(p[..., :2] - g[..., :2], axis=-1)
    ctr = np.asarray(orfp(p, g, drivable, grid, policy="center"), bool)
    box = np.asarray(orfp(p, g, drivable, grid, policy="box"), bool)
    if vector_map is None or n == 0:
        nan = np.full(n, np.nan)
        return ActorRows(err, ctr, box, nan, nan.copy(), nan.copy())
    edge = edge_distance(p[:, h], vector_map)
    return ActorRows(
        err,
        ctr,
        box,
        dac(p[:, h], vector_map).astype(np.float64),
        offroad_trajectory(p, vector_map).astype(np.float64),
        edge,
    )


def _score_parts(
    parts: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    drivable: Any,
    grid: Grid,
    horizon: int,
    vector_map: VectorMap | None,
) -> dict[str, ActorRows]:
    """:func:`score_predictions` of several prediction sets ``name -> (pred, gt_future,
    gt_valid)`` of one frame in one call (the rows are independent: the same rows as one call
    per set)."""
    names = list(parts)
    counts = [parts[n][0].shape[0] for n in names]
    pred, gt, valid = (np.concatenate([parts[n][j] for n in names]) for j in range(3))
    mask = np.asarray(_to_numpy(drivable, "drivable") >= 0.5, dtype=np.float64)
    rows = score_predictions(pred, gt, valid, mask, grid, horizon=horizon, vector_map=vector_map)
    out: dict[str, ActorRows] = {}
    start = 0
    for name, k in zip(names, counts):
        out[name] = rows.take(np.arange(start, start + k))
        start += k
    return out


def metric_terms(rows: ActorRows, key: str, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-actor numerator and denominator ``([N], [N])`` of metric ``key`` (one of
    :data:`METRICS`): its mean over any set of actors is ``sum(num) / sum(den)``."""
    h = horizon - 1
    if key == "l2_avg":
        ok = np.isfinite(rows.err)
        return np.where(ok, rows.err, 0.0).sum(axis=1), ok.sum(axis=1).astype(np.float64)
    if key == "l2_3s":
        ok = np.isfinite(rows.err[:, h])
        return np.where(ok, rows.err[:, h], 0.0), ok.astype(np.float64)
    if key in ("ctr_orfp_avg", "box_orfp_avg"):
        flags = rows.ctr if key.startswith("ctr") else rows.box
        return flags.sum(axis=1).astype(np.float64), np.full(len(rows), float(flags.shape[1]))
    if key in ("ctr_orfp_3s", "box_orfp_3s"):
        flags = rows.ctr if key.startswith("ctr") else rows.box
        return flags[:, h].astype(np.float64), np.ones(len(rows))
    field = {"dac_3s": rows.dac, "offroad_traj": rows.offroad, "edge_dist_3s": rows.edge}.get(key)
    if field is None:
        raise ValueError(f"metric must be one of {list(METRICS)}, got {key!r}")
    ok = np.isfinite(field)
    return np.where(ok, field, 0.0), ok.astype(np.float64)


def summarize_rows(rows: ActorRows, horizon: int) -> dict[str, float | None]:
    """Every metric of :data:`METRICS` over ``rows`` (None where it has no actor)."""
    out: dict[str, float | None] = {}
    for key in METRICS:
        num, den = metric_terms(rows, key, horizon)
        out[key] = float(num.sum() / den.sum()) if den.sum() > 0 else None
    return out


def by_horizon(rows: ActorRows) -> dict[str, list[float | None]]:
    """l2 [m] (over the known ground truth), CtrORFP and BoxORFP at each of the ``T``
    waypoints of ``rows`` (None for l2 where no ground truth is known)."""
    ok = np.isfinite(rows.err)
    n = ok.sum(axis=0)
    l2 = np.where(ok, rows.err, 0.0).sum(axis=0)
    count = max(len(rows), 1)
    return {
        "l2": [float(v / k) if k else None for v, k in zip(l2, n)],
        "ctr_orfp": [float(v) for v in rows.ctr.sum(axis=0) / count],
        "box_orfp": [float(v) for v in rows.box.sum(axis=0) / count],
    }


def _last_known(gt_valid: np.ndarray, h: int) -> np.ndarray:
    """int64 ``[A]``: each row's last valid waypoint index up to ``h`` (-1: none)."""
    known = gt_valid[:, : h + 1]
    return np.where(known.any(axis=1), h - np.argmax(known[:, ::-1], axis=1), -1)


def moving_actors(gt_boxes: Any, gt_future: Any, gt_valid: Any, horizon: int) -> np.ndarray:
    """bool ``[A]``: the true centre is more than :data:`MOVING_DISTANCE` from its current one at
    ``horizon`` (at the last known waypoint before it when the track ends earlier)."""
    b = _to_numpy(gt_boxes, "gt_boxes").reshape(-1, 5)
    f = _to_numpy(gt_future, "gt_future")
    v = np.asarray(gt_valid, bool)
    h = _horizon_index(horizon, f.shape[1])
    if b.shape[0] == 0:
        return np.zeros(0, bool)
    last = _last_known(v, h)
    at = f[np.arange(b.shape[0]), np.maximum(last, 0), :2]
    moved = np.hypot(*(at - b[:, :2]).T)
    return (last >= 0) & (moved > MOVING_DISTANCE)


def manoeuvres(
    gt_boxes: Any, gt_future: Any, gt_valid: Any, horizon: int, on_road: Any
) -> np.ndarray:
    """int64 ``[A]``: each actor's manoeuvre over the horizon, an index into
    :data:`MANOEUVRES`.

    ``static``: not :func:`moving_actors`; ``from_off_road``: moving, with its current centre
    off the drivable surface (``on_road`` False: pulling out of a parking space, a driveway or
    a lot); else by the absolute heading change from now to ``horizon`` (the last known
    waypoint before it when the track ends earlier): ``straight`` below
    :data:`MANOEUVRE_TURN_DEG` [0] degrees, ``curve`` below [1], ``turn`` below [2],
    ``u_turn`` from there on.

    Args:
        gt_boxes: ``[A, 5]`` current boxes; gt_future: ``[A, T, 5]``; gt_valid: ``[A, T]``.
        horizon: 1-based waypoint (30: 3 s at 10 Hz).
        on_road: bool ``[A]``: the current centre lies on the drivable surface.
    """
    b = _to_numpy(gt_boxes, "gt_boxes").reshape(-1, 5)
    f = _to_numpy(gt_future, "gt_future")
    v = np.asarray(gt_valid, bool)
    road = np.asarray(on_road, bool).reshape(-1)
    if road.shape != (b.shape[0],):
        raise ValueError(f"on_road must have shape [A]={[b.shape[0]]}, got {road.shape}")
    moving = moving_actors(b, f, v, horizon)
    if b.shape[0] == 0:
        return np.zeros(0, np.int64)
    last = _last_known(v, _horizon_index(horizon, f.shape[1]))
    turned = np.abs(wrap_angle(f[np.arange(b.shape[0]), np.maximum(last, 0), 4] - b[:, 4]))
    out = np.digitize(np.degrees(turned), MANOEUVRE_TURN_DEG).astype(np.int64) + 2
    out[moving & ~road] = MANOEUVRES.index("from_off_road")
    out[~moving] = MANOEUVRES.index("static")
    return out


@dataclasses.dataclass(frozen=True)
class EvaluationResult:
    """Detection and prediction metrics of a model on a data set.

    Attributes:
        ap: average precision at IoU ``iou_threshold`` (NaN without ground truth).
        num_gt: ground-truth objects; num_detections: detections.
        reached_recall: whether some score threshold reaches ``target_recall``.
        max_recall: the highest recall over all thresholds.
        score_threshold: the threshold of ``target_recall`` (None if not reached).
        num_tp: true positives at that threshold (0 if not reached).
        l2_avg, l2_3s: centre error [m] over all waypoints / at the horizon (None if not reached).
        ctr_orfp_avg, ctr_orfp_3s, box_orfp_avg, box_orfp_3s: ORFP ratios in [0, 1].
        dac_3s, offroad_traj, edge_dist_3s: vector-map compliance (None without a vector map).
        baselines: name -> metrics of that baseline on the same true positives.
        subsets: ``{"moving": {"model": metrics, "<baseline>": metrics, "num_tp": n},
            "by_manoeuvre": {<manoeuvre>: the same}}``.
        oracle: metrics of the second stage on every ground-truth actor (None if not run).
        ground_truth: the compliance metrics of the true futures on the true positives.
        by_horizon: ``{"l2", "ctr_orfp", "box_orfp"}`` -> ``[T]`` the metric at each waypoint
            over the true positives (``l2`` over the known ground truth; empty if not reached).
    """

    ap: float
    num_gt: int
    num_detections: int
    iou_threshold: float
    target_recall: float
    reached_recall: bool
    max_recall: float
    score_threshold: float | None
    num_tp: int
    l2_avg: float | None
    l2_3s: float | None
    ctr_orfp_avg: float | None
    ctr_orfp_3s: float | None
    box_orfp_avg: float | None
    box_orfp_3s: float | None
    dac_3s: float | None = None
    offroad_traj: float | None = None
    edge_dist_3s: float | None = None
    baselines: dict[str, dict[str, float | None]] = dataclasses.field(default_factory=dict)
    subsets: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    oracle: dict[str, float | None] | None = None
    by_horizon: dict[str, list[float | None]] = dataclasses.field(default_factory=dict)
    ground_truth: dict[str, float | None] = dataclasses.field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (JSON-friendly)."""
        return dataclasses.asdict(self)


class Evaluator:
    """Accumulates frames; :meth:`result` computes the metrics at the recall threshold.

    Matching (greedy by score, per frame) does not depend on the threshold, so each frame is
    matched once when added; the outcomes of its matched detections are stored with their
    scores and filtered by the threshold at the end. Ground-truth actors are numbered in the
    order they are added (``gt`` rows): the baselines, the oracle and the ``moving`` flag are
    per ground-truth row, and each true positive points at its row.

    Args:
        grid: the BEV grid of the drivable masks.
        iou_threshold: BEV IoU of a match (0.5 in the paper).
        target_recall: recall that fixes the score threshold (0.8 in the paper).
        horizon: 1-based waypoint of the "@3s" metrics (30 at 10 Hz).
        dt: [s] between waypoints (the baselines' rollout step).
    """

    def __init__(
        self,
        grid: Grid,
        *,
        iou_threshold: float = 0.5,
        target_recall: float = 0.8,
        horizon: int = 30,
        dt: float = 0.1,
    ) -> None:
        if not isinstance(grid, Grid):
            raise ValueError(f"grid must be a scenegym.geometry.Grid, got {type(grid).__name__}")
        if not 0.0 < iou_threshold <= 1.0:
            raise ValueError(f"iou_threshold must be in (0, 1], got {iou_threshold}")
        if not 0.0 < target_recall <= 1.0:
            raise ValueError(f"target_recall must be in (0, 1], got {target_recall}")
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if not dt > 0:
            raise ValueError(f"dt must be positive [s], got {dt!r}")
        self.grid = grid
        self.iou_threshold = float(iou_threshold)
        self.target_recall = float(target_recall)
        self.horizon = horizon
        self.dt = float(dt)
        self._t: int | None = None
        self._scores: list[np.ndarray] = []
        self._tp: list[np.ndarray] = []
        self._tp_scores: list[np.ndarray] = []
        self._tp_gt: list[np.ndarray] = []
        self._tp_rows: list[ActorRows] = []
        self._gt_scene: list[np.ndarray] = []
        self._gt_moving: list[np.ndarray] = []
        self._gt_manoeuvre: list[np.ndarray] = []
        self._gt_rows: list[ActorRows] = []
        self._baseline_rows: dict[str, list[ActorRows]] = {name: [] for name in BASELINES}
        self._tp_cv_rows: list[ActorRows] = []
        self._oracle_rows: list[ActorRows] = []
        self._num_gt = 0

    def add(
        self,
        det_boxes: Any,
        scores: Any,
        pred_traj: Any,
        gt_boxes: Any,
        gt_future: Any,
        drivable: Any,
        gt_future_valid: Any = None,
        *,
        gt_velocity: Any = None,
        gt_yaw_rate: Any = None,
        vector_map: VectorMap | None = None,
        oracle_traj: Any = None,
        scene: int = 0,
    ) -> None:
        """Add one frame.

        Args:
            det_boxes: ``[K, 5]`` detections (current boxes) in the frame's ego frame.
            scores: ``[K]`` detection scores.
            pred_traj: ``[K, T, 5]`` predicted future waypoints of the detections.
            gt_boxes: ``[A, 5]`` ground-truth current boxes (only the objects to evaluate).
            gt_future: ``[A, T, 5]`` their future boxes (NaN where unknown).
            drivable: ``[n_x, n_y]`` drivable mask of the frame.
            gt_future_valid: ``[A, T]`` bool; None: where ``gt_future`` is finite.
            gt_velocity: ``[A, 2]`` true velocity [m/s] (``Targets.velocity``); None: zeros.
            gt_yaw_rate: ``[A]`` true yaw rate [rad/s]; None: zeros.
            vector_map: the frame's drivable surface (vector-map compliance metrics).
            oracle_traj: ``[A, T, 5]`` the model's trajectories from the ground-truth boxes.
            scene: the frame's scene (the unit of the bootstrap).
        """
        d = _to_numpy(det_boxes, "det_boxes").reshape(-1, 5)
        s = _to_numpy(scores, "scores").reshape(-1)
        p = _to_numpy(pred_traj, "pred_traj")
        g = _to_numpy(gt_boxes, "gt_boxes").reshape(-1, 5)
        gf = _to_numpy(gt_future, "gt_future")
        k, a = d.shape[0], g.shape[0]
        if s.shape != (k,):
            raise ValueError(f"scores must have shape [K]={[k]}, got {s.shape}")
        if p.ndim != 3 or p.shape[0] != k or p.shape[2] != 5:
            raise ValueError(f"pred_traj must have shape [K={k}, T, 5], got {p.shape}")
        t = p.shape[1]
        if self._t is not None and t != self._t:
            raise ValueError(
                f"pred_traj must have T={self._t} waypoints like earlier frames, got {t}"
            )
        self._t = t
        if gf.shape != (a, t, 5):
            raise ValueError(f"gt_future must have shape [A={a}, T={t}, 5], got {gf.shape}")
        _horizon_index(self.horizon, t)
        if gt_future_valid is None:
            fv = np.isfinite(gf).all(axis=-1)
        else:
            fv = _to_numpy(gt_future_valid, "gt_future_valid", dtype=bool)
            if fv.shape != (a, t):
                raise ValueError(f"gt_future_valid must have shape [{a}, {t}], got {fv.shape}")
        vel = np.zeros((a, 2)) if gt_velocity is None else _to_numpy(gt_velocity, "gt_velocity")
        rate = np.zeros(a) if gt_yaw_rate is None else _to_numpy(gt_yaw_rate, "gt_yaw_rate")
        if vel.shape != (a, 2) or rate.shape != (a,):
            raise ValueError(
                f"gt_velocity must be [A={a}, 2] and gt_yaw_rate [A={a}], got {vel.shape}, "
                f"{rate.shape}"
            )
        o = None
        if oracle_traj is not None:
            o = _to_numpy(oracle_traj, "oracle_traj")
            if o.shape != (a, t, 5):
                raise ValueError(f"oracle_traj must have shape [A={a}, T={t}, 5], got {o.shape}")
        elif self._oracle_rows:
            raise ValueError("oracle_traj must be given for every frame or for none")
        first_gt = self._num_gt
        match = match_detections(d, s, g, iou_threshold=self.iou_threshold)
        tp = match >= 0
        self._num_gt += a
        self._scores.append(s)
        self._tp.append(tp)
        det = np.flatnonzero(tp)
        gt_idx = match[det]
        self._tp_scores.append(s[det])
        self._tp_gt.append(first_gt + gt_idx)
        self._gt_scene.append(np.full(a, int(scene), dtype=np.int64))
        self._gt_moving.append(moving_actors(g, gf, fv, self.horizon))
        self._gt_manoeuvre.append(self.gt_manoeuvres(g, gf, fv, drivable, vector_map))
        # Every prediction set of the frame is scored in one call (rows are independent).
        parts: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {
            "tp": (p[det], gf[gt_idx], fv[gt_idx]),
            "gt": (np.where(fv[..., None], gf, np.repeat(g[:, None], t, axis=1)), gf, fv),
        }
        for name, baseline in BASELINES.items():
            parts[name] = (baseline(g, vel, rate, t, self.dt), gf, fv)
        # Constant velocity from each true positive's detected box (the model's own start, the
        # true velocity): what the model's prediction adds beyond where it detected the actor.
        rollout = BASELINES["constant_velocity"](d[det], vel[gt_idx], rate[gt_idx], t, self.dt)
        parts["tp_cv"] = (rollout, gf[gt_idx], fv[gt_idx])
        if o is not None:
            parts["oracle"] = (o, gf, fv)
        rows = _score_parts(parts, drivable, self.grid, self.horizon, vector_map)
        self._tp_rows.append(rows["tp"])
        self._gt_rows.append(rows["gt"])
        for name in BASELINES:
            self._baseline_rows[name].append(rows[name])
        self._tp_cv_rows.append(rows["tp_cv"])
        if "oracle" in rows:
            self._oracle_rows.append(rows["oracle"])

    def gt_manoeuvres(
        self,
        gt_boxes: Any,
        gt_future: Any,
        gt_future_valid: Any,
        drivable: Any,
        vector_map: VectorMap | None = None,
    ) -> np.ndarray:
        """:func:`manoeuvres` of one frame's ground truth (the arguments of :meth:`add`), as
        :meth:`add` records them: a centre is on the road where ``vector_map`` holds it, else
        where the drivable raster ``[n_x, n_y]`` does."""
        g = _to_numpy(gt_boxes, "gt_boxes").reshape(-1, 5)
        gf = _to_numpy(gt_future, "gt_future")
        if gt_future_valid is None:
            fv = np.isfinite(gf).all(axis=-1)
        else:
            fv = _to_numpy(gt_future_valid, "gt_future_valid", dtype=bool)
        if vector_map is not None:
            road = np.asarray(vector_map.contains(g[:, :2]), bool)
        else:
            i, j, inside = self.grid.cell_index(g[:, 0], g[:, 1])
            road = inside & (_to_numpy(drivable, "drivable")[i, j] > 0)
        return manoeuvres(g, gf, fv, self.horizon, road)

    def _selection(self) -> tuple[dict[str, Any], np.ndarray | None]:
        scores = np.concatenate(self._scores) if self._scores else np.zeros(0)
        tp = np.concatenate(self._tp) if self._tp else np.zeros(0, dtype=bool)
        ap = average_precision(scores, tp, self._num_gt)
        threshold, max_recall = recall_threshold(
            scores, tp, self._num_gt, target_recall=self.target_recall
        )
        common: dict[str, Any] = dict(
            ap=ap,
            num_gt=self._num_gt,
            num_detections=int(scores.size),
            iou_threshold=self.iou_threshold,
            target_recall=self.target_recall,
            max_recall=max_recall,
            score_threshold=threshold,
            reached_recall=threshold is not None,
        )
        if threshold is None:
            return common, None
        return common, np.concatenate(self._tp_scores) >= threshold

    def _rows(self) -> tuple[ActorRows, np.ndarray, ActorRows, dict[str, ActorRows]]:
        t = self._t or self.horizon
        tp_rows = ActorRows.concat(self._tp_rows, t)
        tp_gt = np.concatenate(self._tp_gt) if self._tp_gt else np.zeros(0, np.int64)
        gt_rows = ActorRows.concat(self._gt_rows, t)
        base = {n: ActorRows.concat(r, t) for n, r in self._baseline_rows.items()}
        return tp_rows, tp_gt, gt_rows, base

    def result(self) -> EvaluationResult:
        """Compute the metrics over all frames added so far."""
        common, sel = self._selection()
        oracle = None
        if self._oracle_rows:
            oracle = summarize_rows(ActorRows.concat(self._oracle_rows, self._t or 1), self.horizon)
        if sel is None:
            none = dict.fromkeys(METRICS)
            return EvaluationResult(**common, num_tp=0, **none, oracle=oracle)  # type: ignore[arg-type]
        tp_rows, tp_gt, gt_rows, base = self._rows()
        rows, gt = tp_rows.take(sel), tp_gt[sel]
        moving = np.concatenate(self._gt_moving)[gt]
        baselines = {n: summarize_rows(r.take(gt), self.horizon) for n, r in base.items()}
        from_det = ActorRows.concat(self._tp_cv_rows, self._t or self.horizon).take(sel)
        baselines[FROM_DETECTION] = summarize_rows(from_det, self.horizon)
        subsets = {
            "moving": {
                "num_tp": int(moving.sum()),
                "model": summarize_rows(rows.take(moving), self.horizon),
                **{n: summarize_rows(r.take(gt[moving]), self.horizon) for n, r in base.items()},
                FROM_DETECTION: summarize_rows(from_det.take(moving), self.horizon),
            }
        }
        manoeuvre = np.concatenate(self._gt_manoeuvre)[gt]
        subsets["by_manoeuvre"] = {}
        for c, name in enumerate(MANOEUVRES):
            mask = manoeuvre == c
            subsets["by_manoeuvre"][name] = {
                "num_tp": int(mask.sum()),
                "model": summarize_rows(rows.take(mask), self.horizon),
                **{n: summarize_rows(r.take(gt[mask]), self.horizon) for n, r in base.items()},
            }
        gt_summary = summarize_rows(gt_rows.take(gt), self.horizon)
        ground_truth = {k: gt_summary[k] for k in ("dac_3s", "offroad_traj", "edge_dist_3s")}
        return EvaluationResult(
            **common,
            num_tp=int(sel.sum()),
            **summarize_rows(rows, self.horizon),  # type: ignore[arg-type]
            baselines=baselines,
            subsets=subsets,
            oracle=oracle,
            ground_truth=ground_truth,
            by_horizon=by_horizon(rows),
        )

    def records(self) -> dict[str, np.ndarray]:
        """Per-actor metric terms at the recall threshold, for pooling and the bootstrap.

        Keys (numpy arrays, ``np.savez``-ready): ``gt_scene [G]``, ``gt_moving [G]`` and
        ``gt_manoeuvre [G]`` (indices into :data:`MANOEUVRES`) per ground-truth row; ``tp_gt
        [n]`` the row of each selected true positive (empty when the recall is not reached); ``tp/<metric>/num|den [n]``; ``tp_from_detection/<metric>/num|den
        [n]``, constant velocity rolled out with the true velocity from each of those true
        positives' detected box (:data:`FROM_DETECTION`); ``<baseline>/<metric>/num|den [G]``
        and ``oracle/<metric>/num|den [G]`` (when run) per ground-truth row.
        """
        _, sel = self._selection()
        tp_rows, tp_gt, gt_rows, base = self._rows()
        if sel is None:
            sel = np.zeros(len(tp_rows), bool)
        out: dict[str, np.ndarray] = {
            "gt_scene": np.concatenate(self._gt_scene) if self._gt_scene else np.zeros(0, np.int64),
            "gt_moving": np.concatenate(self._gt_moving) if self._gt_moving else np.zeros(0, bool),
            "gt_manoeuvre": (
                np.concatenate(self._gt_manoeuvre) if self._gt_manoeuvre else np.zeros(0, np.int64)
            ),
            "tp_gt": tp_gt[sel],
        }
        from_det = ActorRows.concat(self._tp_cv_rows, self._t or self.horizon)
        groups = {"tp": tp_rows.take(sel), "tp_from_detection": from_det.take(sel), **base}
        if self._oracle_rows:
            groups["oracle"] = ActorRows.concat(self._oracle_rows, self._t or 1)
        for name, rows in groups.items():
            for key in METRICS:
                num, den = metric_terms(rows, key, self.horizon)
                out[f"{name}/{key}/num"], out[f"{name}/{key}/den"] = num, den
        return out
