"""The comparison's pictures, drawn from ``results.json`` (and, for the cases, the seed-0 models
on the test set): nothing in them is typed by hand.

- ``ratios.png``: every metric's ellipse/vanilla and off-road/vanilla ratio with its paired
  bootstrap 95% interval over test scenes, the paper's Table 1 ratios marked;
- ``orfp_by_horizon.png``: BoxORFP and CtrORFP against the horizon (0.1-3 s) per model;
- ``truncation.png``: Table 2, BoxORFP@3s against l2@3s per truncation, the paper's beside;
- ``manoeuvres.png``: the ellipse/vanilla and off-road/vanilla ratios per ground-truth
  manoeuvre (static, from off-road, straight, curve, turn, U-turn) with their intervals;
- ``cases.png``: three test scenes like the paper's Figure 4 (a car merging from roadside
  parking, a U-turn, a turn): vanilla and ellipse predictions over the drivable raster.

    agents figures --results docs/results.json --out docs \\
        --test-data data/urban_test --vanilla runs/compare/vanilla_.../checkpoint.pt \\
        --ellipse runs/compare/ellipse_.../checkpoint.pt
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.patches import Polygon as PatchPolygon  # noqa: E402

from agents.evaluate import METRIC_KEYS, load_model  # noqa: E402
from agents.train import open_dataset  # noqa: E402
from scenegym import cli_support  # noqa: E402
from scenegym.geometry import box_corners  # noqa: E402
from scenegym.scene import CLASS_GROUPS, class_group  # noqa: E402

__all__ = [
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "Case",
    "find_cases",
    "plot_cases",
    "plot_manoeuvres",
    "plot_orfp_by_horizon",
    "plot_ratios",
    "plot_truncation",
    "write_figures",
]

#: The paper's Table 1 (Cui et al. 2021): l2 [m], CtrORFP and BoxORFP [%], Avg and @3s.
PAPER_TABLE1: dict[str, dict[str, float]] = {
    "vanilla": dict(l2_avg=0.465, l2_3s=0.836, ctr_orfp_avg=0.061, ctr_orfp_3s=0.094,
                    box_orfp_avg=0.624, box_orfp_3s=0.850),
    "offroad": dict(l2_avg=0.465, l2_3s=0.837, ctr_orfp_avg=0.058, ctr_orfp_3s=0.086,
                    box_orfp_avg=0.616, box_orfp_3s=0.853),
    "ellipse": dict(l2_avg=0.472, l2_3s=0.846, ctr_orfp_avg=0.031, ctr_orfp_3s=0.043,
                    box_orfp_avg=0.445, box_orfp_3s=0.485),
}  # fmt: skip
#: The paper's Table 2: truncation -> (l2@3s [m], BoxORFP@3s [%]).
PAPER_TABLE2: dict[str, tuple[float, float]] = {
    "0.5": (0.845, 0.738),
    "1": (0.846, 0.485),
    "2": (0.899, 0.348),
    "none": (1.719, 0.139),
}
_COLORS = {"vanilla": "#1f77b4", "offroad": "#ff7f0e", "ellipse": "#d62728", "point_dtr": "#2ca02c"}
_LABELS = {
    "vanilla": "vanilla",
    "offroad": "off-road",
    "ellipse": "ellipse",
    "point_dtr": "point DTR",
}


_SHORT = {"ctr_orfp_3s": "CtrORFP@3s", "box_orfp_3s": "BoxORFP@3s", "l2_3s": "l2@3s"}


def _paper_ratio(model: str, key: str) -> float | None:
    p, v = PAPER_TABLE1.get(model, {}), PAPER_TABLE1["vanilla"]
    return p[key] / v[key] if key in p else None


def plot_ratios(results: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Ellipse/vanilla and off-road/vanilla of every metric with 95% intervals."""
    by_model = results.get("ratios_by_model", {})
    keys = [k for k in results.get("ratios", {}) if k != "ap"]
    fig, ax = plt.subplots(figsize=(7.5, 0.45 * len(keys) + 1.4))
    for shift, model in ((-0.17, "ellipse"), (0.17, "offroad")):
        rows = by_model.get(model, {}).get("all", {})
        for i, key in enumerate(keys):
            r = rows.get(key) or {}
            mean, (lo, hi) = r.get("mean"), (r.get("ci95") or [None, None])
            y = i + shift
            if mean is not None:
                err = None
                if lo is not None and hi is not None:
                    err = [[max(mean - lo, 0.0)], [max(hi - mean, 0.0)]]
                ax.errorbar(mean, y, xerr=err, fmt="o", color=_COLORS[model], capsize=3,
                            label=f"{_LABELS[model]} / vanilla" if i == 0 else None)  # fmt: skip
            paper = _paper_ratio(model, key)
            if paper is not None:
                ax.plot(paper, y, marker="x", color=_COLORS[model], ms=8, mew=2,
                        label=f"paper: {_LABELS[model]} / vanilla" if key == "l2_avg" else None)  # fmt: skip
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_yticks(range(len(keys)), [METRIC_KEYS.get(k, k) for k in keys])
    ax.invert_yaxis()
    ax.set_xlabel("ratio over vanilla (mean, paired bootstrap 95% interval over test scenes)")
    seeds = results.get("seeds")
    test = results.get("test", {})
    ax.set_title(f"{seeds} seeds, {test.get('scenes')} test scenes: < 1 is better", fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")
    _save(fig, path)


def plot_manoeuvres(results: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Ellipse/vanilla and off-road/vanilla CtrORFP@3s, BoxORFP@3s and l2@3s per ground-truth
    manoeuvre (``results["by_manoeuvre"]``) with their 95% intervals; manoeuvres where vanilla
    has no true positive are left out."""
    by_man = results.get("by_manoeuvre") or {}
    names = [m for m, row in by_man.items() if row["models"].get("vanilla", {}).get("tp")]
    keys = ("ctr_orfp_3s", "box_orfp_3s", "l2_3s")
    fig, axes = plt.subplots(
        1, len(keys), figsize=(11, 0.5 * max(len(names), 1) + 1.6), sharey=True
    )
    for ax, key in zip(axes, keys):
        for shift, model in ((-0.15, "ellipse"), (0.15, "offroad")):
            label: str | None = f"{_LABELS[model]} / vanilla"
            for i, man in enumerate(names):
                r = by_man[man]["ratios"].get(model, {}).get(key) or {}
                mean, (lo, hi) = r.get("mean"), (r.get("ci95") or [None, None])
                if mean is None:
                    continue
                err = None
                if lo is not None and hi is not None:
                    err = [[max(mean - lo, 0.0)], [max(hi - mean, 0.0)]]
                ax.errorbar(mean, i + shift, xerr=err, fmt="o", color=_COLORS[model], capsize=3,
                            label=label)  # fmt: skip
                label = None
        ax.axvline(1.0, color="k", lw=0.8)
        ax.set_xlabel(f"{_SHORT[key]}: ratio over vanilla")
    labels = [f"{m} ({by_man[m]['models']['vanilla']['tp']} TPs)" for m in names]
    axes[0].set_yticks(range(len(names)), labels)
    axes[0].invert_yaxis()
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(
        "By what the actor does over the next 3 s (vanilla's true positives, seeds summed); "
        "paired bootstrap 95% intervals over test scenes",
        fontsize=9,
    )
    _save(fig, path)


def plot_orfp_by_horizon(results: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """BoxORFP and CtrORFP [%] at each waypoint per Table 1 model (and Table 2's)."""
    curves = results.get("by_horizon", {})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, title in zip(axes, ("box_orfp", "ctr_orfp"), ("BoxORFP", "CtrORFP")):
        for name, c in curves.items():
            values = c.get(key) or []
            if not values or name == "ellipse_t1":  # Table 2's truncation 1 is "ellipse"
                continue
            t = 3.0 * (np.arange(len(values)) + 1) / len(values)  # the last waypoint is @3s
            base = name.split("_t")[0] if name.startswith("ellipse_t") else name
            style = ":" if name.startswith("ellipse_t") else "-"
            label = (
                f"ellipse, truncation {name.split('_t', 1)[1]}"
                if name.startswith("ellipse_t")
                else _LABELS.get(name, name)
            )
            color = _COLORS.get(base, None) if style == "-" else None
            ax.plot(t, 100 * np.asarray(values, float), style, color=color, label=label)
        ax.set_xlabel("horizon [s]")
        ax.set_ylabel(f"{title} [%]")
        ax.set_title(f"{title} against the horizon (true positives at 0.8 recall)", fontsize=10)
        ax.grid(alpha=0.3)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=8)
    else:
        axes[0].text(
            0.5, 0.5, "no model reached 0.8 recall", ha="center", transform=axes[0].transAxes
        )
    _save(fig, path)


def plot_truncation(results: dict[str, Any], path: str | os.PathLike[str]) -> None:
    """Table 2: BoxORFP@3s [%] against l2@3s [m] per truncation (mean, std over seeds), the
    paper's points beside."""
    table2 = results.get("table2", {})
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for trunc, row in table2.items():
        l2, box = row.get("l2_3s", {}), row.get("box_orfp_3s", {})
        if l2.get("mean") is None or box.get("mean") is None:
            continue
        ax.errorbar(l2["mean"], 100 * box["mean"], xerr=l2.get("std"),
                    yerr=100 * (box.get("std") or 0.0), fmt="o", color="#d62728", capsize=3,
                    label="scenegym" if trunc == "0.5" else None)  # fmt: skip
        ax.annotate(trunc, (l2["mean"], 100 * box["mean"]), xytext=(5, 5),
                    textcoords="offset points", color="#d62728")  # fmt: skip
    ours = [
        (r["l2_3s"]["mean"], 100 * r["box_orfp_3s"]["mean"])
        for t in ("0.5", "1", "2", "none")
        if (r := table2.get(t))
        and r.get("l2_3s", {}).get("mean") is not None
        and r.get("box_orfp_3s", {}).get("mean") is not None
    ]
    if len(ours) > 1:
        ax.plot(*zip(*ours), "-", color="#d62728", alpha=0.4)
    ax.plot(*zip(*PAPER_TABLE2.values()), "-", color="#555555", alpha=0.4)
    for trunc, (l2, box) in PAPER_TABLE2.items():
        ax.plot(l2, box, "s", color="#555555", label="paper" if trunc == "0.5" else None)
        ax.annotate(trunc, (l2, box), xytext=(5, -12), textcoords="offset points", color="#555555")
    ax.set_xlabel("l2 @3s [m]")
    ax.set_ylabel("BoxORFP @3s [%]")
    ax.set_title("Table 2: truncation of the Gaussian raster (Mahalanobis distance)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)  # the paper's points are always there
    _save(fig, path)


@dataclasses.dataclass(frozen=True)
class Case:
    """One qualitative case: sample ``index`` of the test set, its ground-truth actor ``actor``."""

    kind: str
    index: int
    actor: int
    scene: int
    frame: int


#: The cases of the paper's Figure 4, each a rule on a vehicle's ground-truth future alone.
CASE_KINDS = ("merge from parking", "U-turn", "turn")
#: Heading change within the horizon [rad] of a "turn" (the maps' junctions meet at 60-120
#: degrees: a turn there changes the heading by 52-149 degrees) and of a "U-turn" (above).
TURN_BAND = (0.9, 2.6)


def _case_kind(box: np.ndarray, future: np.ndarray, valid: np.ndarray, speed: float) -> str | None:
    """Which of :data:`CASE_KINDS` the true track ``box [5]``, ``future [T, 5]`` is (None)."""
    if not valid[-1]:
        return None
    d = future[-1, :2] - box[:2]
    c, s = math.cos(box[4]), math.sin(box[4])
    along, across = c * d[0] + s * d[1], -s * d[0] + c * d[1]
    turn = abs(math.remainder(float(future[-1, 4] - box[4]), 2 * math.pi))
    if speed < 1.0 and math.hypot(along, across) > 4.0 and 1.2 < abs(across) < 4.0 and turn < 0.6:
        return "merge from parking"  # starts (nearly) still and moves sideways into the road
    if turn > TURN_BAND[1] and speed > 1.0:
        return "U-turn"
    if TURN_BAND[0] < turn <= TURN_BAND[1] and speed > 2.0:
        return "turn"
    return None


#: A U-turn takes longer than the 3 s horizon (a turnaround of radius 9-13 m at 4-8 m/s: 5-8 s),
#: so a "turn" whose true track turns round (more than ``TURN_BAND[1]``) within this many seconds
#: of the sample, within ``U_TURN_REACH`` metres of where it was, is the start of a U-turn
#: (two turns round a city block reach farther).
U_TURN_WINDOW = 8.0
U_TURN_REACH = 40.0


def turns_round(boxes: np.ndarray, valid: np.ndarray, frame: int, dt: float) -> bool:
    """Whether the track ``boxes [F, 5]`` (``valid [F]``) turns round within
    :data:`U_TURN_WINDOW` seconds of ``frame`` (its heading more than ``TURN_BAND[1]`` from the
    one at ``frame``, unwrapped over the valid frames) while within :data:`U_TURN_REACH` metres
    of its position at ``frame``."""
    end = min(len(valid), frame + int(round(U_TURN_WINDOW / dt)) + 1)
    if not 0 <= frame < end or not valid[frame]:
        return False
    run = valid[frame:end]
    n = int(np.argmin(run)) if not run.all() else run.size  # the track's valid stretch
    seg = boxes[frame : frame + n]
    if n < 2:
        return False
    heading = np.unwrap(seg[:, 4])
    turned = np.abs(heading - heading[0]) > TURN_BAND[1]
    if not turned.any():
        return False
    k = int(np.argmax(turned))
    return bool(np.hypot(*(seg[k, :2] - seg[0, :2])) < U_TURN_REACH)


def _track_turns_round(dataset: Any, item: dict[str, Any], actor: int) -> bool:
    """:func:`turns_round` on the scene track of sample ``item``'s actor slot ``actor`` (False
    where the dataset holds no scenes or the sample no actor ids)."""
    if not hasattr(dataset, "scene") or "gt_ids" not in item:
        return False
    scene = dataset.scene(int(item["scene_index"]))
    column = np.flatnonzero(scene.actor_ids == int(item["gt_ids"][actor]))
    if column.size != 1:
        return False
    a = int(column[0])
    return turns_round(scene.boxes[:, a], scene.valid[:, a], int(item["frame"]), scene.dt)


def find_cases(dataset: Any, accept: Callable[[Case], bool] | None = None) -> list[Case]:
    """The first test sample (in dataset order) of each of :data:`CASE_KINDS`, by the rule of
    :func:`_case_kind` on a vehicle's ground truth (never on the models' predictions), a "turn"
    whose scene track turns round (:func:`turns_round`, where the dataset holds its scenes)
    being a "U-turn"; with ``accept``, the first one it accepts (:func:`write_figures`: one the
    models detected)."""
    found: dict[str, Case] = {}
    keys = (
        "gt_valid",
        "gt_boxes",
        "gt_future",
        "gt_future_valid",
        "gt_velocity",
        "gt_classes",
        "gt_ids",
        "scene_index",
        "frame",
    )
    for i in range(len(dataset)):
        # a CachedDataset unpacks only these keys (not the LiDAR and map rasters)
        item = dataset.item(i, keys) if hasattr(dataset, "item") else dataset[i]
        valid = item["gt_valid"].bool().numpy()
        boxes = item["gt_boxes"].numpy()
        future = np.nan_to_num(item["gt_future"].numpy())
        fvalid = item["gt_future_valid"].bool().numpy()
        vel = item["gt_velocity"].numpy()
        vehicle = np.ones(len(valid), bool)
        if "gt_classes" in item:
            vehicle = class_group(item["gt_classes"].numpy()) == CLASS_GROUPS.index("vehicle")
        for a in np.flatnonzero(valid & vehicle):
            if abs(boxes[a, 0]) > 30 or abs(boxes[a, 1]) > 30:
                continue  # well inside the grid: the whole future is seen
            kind = _case_kind(boxes[a], future[a], fvalid[a], float(np.hypot(*vel[a])))
            if (
                kind == "turn"
                and "U-turn" not in found
                and _track_turns_round(dataset, item, int(a))
            ):
                kind = "U-turn"
            if kind and kind not in found:
                scene, frame = int(item["scene_index"]), int(item["frame"])
                case = Case(kind, i, int(a), scene, frame)
                if accept is None or accept(case):
                    found[kind] = case
        if len(found) == len(CASE_KINDS):
            break
    return [found[k] for k in CASE_KINDS if k in found]


def _prediction(model: Any, batch: dict[str, torch.Tensor], box: np.ndarray) -> np.ndarray | None:
    """The model's ``[T, 5]`` trajectory of its highest-scoring detection within 2 m of
    ``box`` (None if there is none)."""
    det = model.infer(batch)[0][0]
    d = np.hypot(*(det.boxes[:, :2].numpy() - box[:2]).T) if det.boxes.shape[0] else np.zeros(0)
    near = np.flatnonzero(d < 2.0)
    if near.size == 0:
        return None
    k = int(near[np.argmax(det.scores.numpy()[near])])
    return det.trajectories[k].numpy()


def plot_cases(
    models: dict[str, Any], dataset: Any, cases: list[Case], path: str | os.PathLike[str]
) -> None:
    """One panel per case: the drivable raster around the actor, its true future and each
    model's predicted boxes (every 5th waypoint); the title names the kinds not found."""
    if not cases:
        return
    fig, axes = plt.subplots(1, len(cases), figsize=(5 * len(cases), 5), squeeze=False)
    for ax, case in zip(axes[0], cases):
        item = dataset[case.index]
        batch = {k: v[None] for k, v in item.items()}
        grid = next(iter(models.values())).grid
        box = item["gt_boxes"][case.actor].numpy()
        drivable = item["drivable"].numpy()
        extent = (grid.x_min, grid.x_max, grid.y_min, grid.y_max)
        ax.imshow(drivable.T, origin="lower", extent=extent, cmap="Greys_r", vmin=-0.6, vmax=1.3)
        future = item["gt_future"][case.actor].numpy()
        fvalid = item["gt_future_valid"][case.actor].bool().numpy()
        _boxes(ax, np.concatenate([box[None], future[fvalid][4::5]]), "#2ca02c", "truth", "--")
        for name, model in models.items():
            pred = _prediction(model, batch, box)
            if pred is not None:
                _boxes(ax, pred[4::5], _COLORS.get(name, "k"), _LABELS.get(name, name), "-")
        pts = np.concatenate([box[None, :2], future[fvalid][:, :2]])
        centre = (pts.min(0) + pts.max(0)) / 2
        half = max(12.0, float(np.ptp(pts, axis=0).max()) / 2 + 6.0)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.set_title(f"{case.kind} (scene {case.scene}, frame {case.frame})", fontsize=10)
        ax.legend(fontsize=8, loc="upper right")
    title = "Predicted boxes every 0.5 s over the drivable surface (white)"
    missing = [k for k in CASE_KINDS if k not in {c.kind for c in cases}]
    if missing:
        title += f"; no detected vehicle {' or '.join(missing)} in the test set"
    fig.suptitle(title, fontsize=10)
    _save(fig, path)


def _boxes(ax: Any, boxes: np.ndarray, color: str, label: str, style: str) -> None:
    for j, corners in enumerate(box_corners(np.asarray(boxes, float))):
        ax.add_patch(PatchPolygon(corners, closed=True, fill=False, ec=color, ls=style, lw=1.2,
                                  label=label if j == 0 else None))  # fmt: skip


def _save(fig: Any, path: str | os.PathLike[str]) -> None:
    """Write atomically (a temporary name, then rename)."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.png")
    fig.tight_layout()
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def write_figures(
    results: dict[str, Any],
    out: str | os.PathLike[str],
    *,
    models: dict[str, Any] | None = None,
    dataset: Any = None,
) -> list[Path]:
    """Write the pictures under ``out``; ``cases.png`` only with ``models`` and ``dataset``.
    Returns the paths written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, plot in (
        ("ratios.png", plot_ratios),
        ("orfp_by_horizon.png", plot_orfp_by_horizon),
        ("truncation.png", plot_truncation),
        ("manoeuvres.png", plot_manoeuvres),
    ):
        plot(results, out / name)
        written.append(out / name)
    if models and dataset is not None:

        def detected(case: Case) -> bool:  # by every model (a frozen first stage: the same)
            item = dataset[case.index]
            batch = {k: v[None] for k, v in item.items()}
            box = item["gt_boxes"][case.actor].numpy()
            return all(_prediction(m, batch, box) is not None for m in models.values())

        cases = find_cases(dataset, detected)
        if cases:
            plot_cases(models, dataset, cases, out / "cases.png")
            written.append(out / "cases.png")
    return written


@dataclasses.dataclass(frozen=True)
class FiguresConfig:
    """Draw the comparison's pictures from its ``results.json``."""

    results: str = "docs/results.json"
    """The ``results.json`` written by ``agents compare``."""
    out: str = "docs"
    """Directory of the pictures."""
    test_data: str | None = None
    """The comparison's test set (``cases.png``; with --vanilla and --ellipse)."""
    vanilla: str | None = None
    """Checkpoint of the seed-0 vanilla model (``cases.png``)."""
    ellipse: str | None = None
    """Checkpoint of the seed-0 ellipse model (``cases.png``)."""
    test_stride: int = 10
    """Every this many frames of a test scene (as the comparison evaluated)."""


@cli_support.returns_exit_code
def main(argv: list[str] | None = None) -> int:
    """``agents figures``: 0 on success, 2 on bad input."""
    cfg = cli_support.parse(
        FiguresConfig, list(sys.argv[1:] if argv is None else argv), prog="agents figures",
        description=(__doc__ or "").split("\n\n")[0],
    )  # fmt: skip
    path = Path(cfg.results)
    if not path.is_file():
        print(f"agents figures: error: --results {cfg.results} is not a file", file=sys.stderr)
        return 2
    results = json.loads(path.read_text())
    models = dataset = None
    if cfg.test_data or cfg.vanilla or cfg.ellipse:
        if not (cfg.test_data and cfg.vanilla and cfg.ellipse):
            print("agents figures: error: cases.png needs --test-data, --vanilla and --ellipse",
                  file=sys.stderr)  # fmt: skip
            return 2
        cpu = torch.device("cpu")
        models = {
            "vanilla": load_model(cfg.vanilla, cpu)[0].eval(),
            "ellipse": load_model(cfg.ellipse, cpu)[0].eval(),
        }
        dataset = open_dataset(cfg.test_data, "all", cfg.test_stride)
    for p in write_figures(results, cfg.out, models=models, dataset=dataset):
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
