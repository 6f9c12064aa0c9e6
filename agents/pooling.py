"""Pool the per-actor records of several evaluations (``Evaluator.records``): seeds, subsets,
baselines, the oracle and the paired scene bootstrap of ratios.

A run's records hold, for its true positives at 0.8 recall, the terms ``num / den`` of every
metric and the ground-truth row each one matched; for every ground-truth row its scene, whether
it moves and the baselines' and the oracle's terms. Two runs on the same test set number the
ground-truth rows alike, so "matched by both" is an intersection of rows, and seeds pool by
adding their per-scene totals.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from scenegym.baselines import BASELINES
from scenegym.bootstrap import ratio_interval, scene_totals
from scenegym.evaluation import FROM_DETECTION, MANOEUVRES, METRICS

__all__ = [
    "EVENT_KEYS",
    "Records",
    "event_counts",
    "mean_std",
    "pooled_baselines",
    "pooled_ratio",
    "pooled_value",
    "seed_table",
    "load_records",
]

Records = dict[str, np.ndarray]
"""One evaluation's ``Evaluator.records()`` (or the ``.npz`` it was saved to)."""


def load_records(path: str | Path) -> Records:
    """Read a records ``.npz`` written by ``agents.evaluate.evaluate_model(records=...)``."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def mean_std(values: Sequence[float | None]) -> dict[str, float | None]:
    """``{"mean", "std"}`` of the defined values (sample std; 0 for one; None for none)."""
    vals = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if not vals:
        return {"mean": None, "std": None}
    arr = np.asarray(vals, dtype=np.float64)
    return {"mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0}


def _check_same_test_set(a: Records, b: Records) -> None:
    if a["gt_scene"].shape != b["gt_scene"].shape or not np.array_equal(
        a["gt_scene"], b["gt_scene"]
    ):
        raise ValueError(
            "records of different test sets cannot be paired (their ground truth differs)"
        )


def _rows(rec: Records, subset: str, other: Records | None) -> np.ndarray:
    """bool mask over ``rec``'s true positives in ``subset`` (``all``, ``moving``, ``static``
    (the others), ``both_matched`` with ``other``, ``manoeuvre:<name>``: the ground-truth
    manoeuvre ``<name>`` of ``scenegym.evaluation.MANOEUVRES`` (``manoeuvre:static`` holds
    the actors of ``static``))."""
    tp_gt = rec["tp_gt"]
    if subset == "all":
        return np.ones(tp_gt.shape, bool)
    if subset in ("moving", "static"):
        moving = rec["gt_moving"][tp_gt].astype(bool)
        return moving if subset == "moving" else ~moving
    if subset == "both_matched":
        if other is None:
            raise ValueError("subset 'both_matched' needs the other model's records")
        _check_same_test_set(rec, other)
        return np.isin(tp_gt, other["tp_gt"])
    if subset.startswith("manoeuvre:") and subset[len("manoeuvre:") :] in MANOEUVRES:
        if "gt_manoeuvre" not in rec:
            raise ValueError(
                f"subset {subset!r} needs records with gt_manoeuvre (agents.evaluate.gt_manoeuvres)"
            )
        return rec["gt_manoeuvre"][tp_gt] == MANOEUVRES.index(subset[len("manoeuvre:") :])
    allowed = ["all", "moving", "static", "both_matched"] + [f"manoeuvre:{m}" for m in MANOEUVRES]
    raise ValueError(f"subset must be one of {allowed}, got {subset!r}")


def _value(rec: Records, group: str, key: str, index: np.ndarray) -> float | None:
    num = rec[f"{group}/{key}/num"][index].sum()
    den = rec[f"{group}/{key}/den"][index].sum()
    return float(num / den) if den > 0 else None


def seed_table(
    runs: Sequence[Records | None],
    *,
    subset: str = "all",
    others: Sequence[Records | None] | None = None,
    group: str = "tp",
) -> dict[str, dict[str, float | None]]:
    """``{metric: {"mean", "std"}}`` over seeds of one model's records.

    Args:
        runs: the model's records per seed (None: a seed without records, left out).
        subset: ``all``, ``moving``, ``static`` or ``both_matched`` (with ``others``, the paired model's
            records per seed).
        group: ``tp`` (the model on its true positives) or ``oracle`` (its second stage on
            every ground-truth row; ``subset`` must be ``all``).
    """
    per_metric: dict[str, list[float | None]] = {k: [] for k in METRICS}
    for s, rec in enumerate(runs):
        if rec is None or (group == "oracle" and f"oracle/{METRICS[0]}/num" not in rec):
            continue
        if group == "oracle":
            index = np.ones(rec["gt_scene"].shape, bool)
        else:
            other = others[s] if others is not None else None
            index = _rows(rec, subset, other)
        for key in METRICS:
            per_metric[key].append(_value(rec, group, key, index))
    return {k: mean_std(v) for k, v in per_metric.items()}


def _pooled_totals(
    runs: Sequence[Records], key: str, subset: str, others: Sequence[Records] | None, n_scenes: int
) -> tuple[np.ndarray, np.ndarray]:
    num = np.zeros(n_scenes)
    den = np.zeros(n_scenes)
    for s, rec in enumerate(runs):
        index = _rows(rec, subset, others[s] if others is not None else None)
        scenes = rec["gt_scene"][rec["tp_gt"][index]]
        n, d = scene_totals(
            scenes, rec[f"tp/{key}/num"][index], rec[f"tp/{key}/den"][index], n_scenes
        )
        num += n
        den += d
    return num, den


def pooled_ratio(
    model: Sequence[Records],
    reference: Sequence[Records],
    key: str,
    *,
    subset: str = "all",
    resamples: int = 1000,
    seed: int = 0,
) -> dict[str, Any]:
    """The ratio of ``model``'s metric ``key`` to ``reference``'s with its paired 95% bootstrap
    interval over test scenes, seeds pooled (``model[s]`` pairs with ``reference[s]``).

    With ``subset="both_matched"`` each seed keeps the ground-truth actors matched by both.

    Returns:
        ``scenegym.bootstrap.RatioInterval`` (``mean``, ``ci95``, ``resamples``, ``dropped``).
    """
    if len(model) != len(reference) or not model:
        raise ValueError(
            f"model and reference need records of the same seeds, got {len(model)} and {len(reference)}"
        )
    for a, b in zip(model, reference):
        _check_same_test_set(a, b)
    n_scenes = int(max(int(r["gt_scene"].max(initial=-1)) for r in model)) + 1
    pair = subset == "both_matched"
    totals_a = _pooled_totals(model, key, subset, reference if pair else None, n_scenes)
    totals_b = _pooled_totals(reference, key, subset, model if pair else None, n_scenes)
    return ratio_interval(totals_a, totals_b, resamples=resamples, seed=seed)


def pooled_value(runs: Sequence[Records], key: str, *, subset: str = "all") -> dict[str, Any]:
    """A model's metric ``key`` on its true positives in ``subset``, seeds pooled (the sum of
    the terms over every seed's true positives): ``{"value" (None without any), "tp"}``."""
    num = den = 0.0
    tp = 0
    for rec in runs:
        index = _rows(rec, subset, None)
        tp += int(index.sum())
        num += float(rec[f"tp/{key}/num"][index].sum())
        den += float(rec[f"tp/{key}/den"][index].sum())
    return {"value": num / den if den > 0 else None, "tp": tp}


def pooled_baselines(
    runs: Sequence[Records], *, subset: str = "all"
) -> dict[str, dict[str, float | None]]:
    """The kinematic baselines on the ground-truth actors the model matched (seeds pooled):
    ``{baseline: {metric: value}}`` (``subset`` ``all`` or ``moving``; ``every_actor``: on every
    ground-truth actor, matched or not).

    Beside the baselines from the true track (``scenegym.baselines.BASELINES``), on the model's
    true positives: ``constant_velocity_from_detection``, the true velocity rolled out from each
    one's detected box (records with ``tp_from_detection/...``; left out for older records and
    for ``every_actor``), which pays the detector's localisation as the model does.
    """
    out: dict[str, dict[str, float | None]] = {}
    for name in BASELINES:
        values: dict[str, float | None] = {}
        for key in METRICS:
            num = den = 0.0
            for rec in runs:
                if subset == "every_actor":
                    gt = np.arange(rec["gt_scene"].shape[0])
                else:
                    gt = rec["tp_gt"][_rows(rec, subset, None)]
                num += float(rec[f"{name}/{key}/num"][gt].sum())
                den += float(rec[f"{name}/{key}/den"][gt].sum())
            values[key] = num / den if den > 0 else None
        out[name] = values
    group = "tp_from_detection"
    if subset != "every_actor" and runs and all(f"{group}/{METRICS[0]}/num" in r for r in runs):
        values = {}
        for key in METRICS:
            num = den = 0.0
            for rec in runs:
                index = _rows(rec, subset, None)
                num += float(rec[f"{group}/{key}/num"][index].sum())
                den += float(rec[f"{group}/{key}/den"][index].sum())
            values[key] = num / den if den > 0 else None
        out[FROM_DETECTION] = values
    return out


#: The metrics :func:`event_counts` counts (one event per actor-frame at 3 s).
EVENT_KEYS = ("box_orfp_3s", "ctr_orfp_3s")


def event_counts(runs: Sequence[Records | None]) -> dict[str, dict[str, int]]:
    """Where a model's off-road events at 3 s are, summed over seeds (None: left out).

    Returns:
        ``{metric: {"static", "moving", "scenes"}}`` for ``EVENT_KEYS``: the true positives
        (actor-frames) with the event among the static and the moving actors, and how many
        distinct test scenes hold one (a ratio over a handful of scenes is one or two actors).
    """
    out: dict[str, dict[str, int]] = {}
    for key in EVENT_KEYS:
        static = moving = 0
        scenes: set[int] = set()
        for rec in runs:
            if rec is None:
                continue
            hit = rec[f"tp/{key}/num"] > 0
            is_moving = _rows(rec, "moving", None)
            moving += int((hit & is_moving).sum())
            static += int((hit & ~is_moving).sum())
            scenes.update(np.unique(rec["gt_scene"][rec["tp_gt"][hit]]).tolist())
        out[key] = {"static": static, "moving": moving, "scenes": len(scenes)}
    return out
