"""Realism benchmark: the figures of ``scenegym.realism`` over N scenes per scenario, next to
reference ranges from real driving data (highD, Argoverse 2, nuScenes; the sources are cited in
``scenegym.realism``'s docstring).

Each scene is generated with ``generate_scene`` (cpu preset) and measured with the map it was
built on; the map figures (IoU between seeds, enclosed blocks) use the scenes' drivable surfaces.
A figure whose range names scenarios is checked only on those (``-`` elsewhere).

Usage::

    python benchmarks/bench_realism.py [--scenarios urban,highway] [--scenes 4] [--seed 0]
        [--duration 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from scenegym.progress import progress as progress_bar
from scenegym.realism import FIGURES, aggregate, in_range, map_figures, scene_samples
from scenegym.scenario import load_scenario
from scenegym.world import build_scene_map, generate_scene

DEFAULT_SCENARIOS = "urban,highway,roundabout,intersection,parking_merge,city"


def bench_scenario(name: str, scenes: int, seed: int, duration: float) -> dict:
    """Figures of ``scenes`` scenes of scenario ``name`` (seeds ``seed ..``)."""
    sc = load_scenario(name)
    samples, drivables = [], []
    t0 = time.perf_counter()
    frames = 0
    for s in range(seed, seed + scenes):
        scene = generate_scene(name, seed=s, duration_s=duration)
        frames += scene.n_frames
        samples.append(scene_samples(scene, build_scene_map(sc, s, duration)))
        drivables.append(scene.drivable)
    row = {"scenario": name, **aggregate(samples), **map_figures(drivables)}
    row["seconds"] = time.perf_counter() - t0
    row["frames"] = frames
    return row


def _applies(fig, name: str) -> bool:
    return not fig.scenarios or name in fig.scenarios


def _fmt(x: float) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "nan"
    return f"{x:.3g}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default=DEFAULT_SCENARIOS)
    parser.add_argument("--scenes", type=int, default=4, help="scenes per scenario")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--duration", type=float, default=20.0, help="scene duration [s]")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args(argv)
    names = args.scenarios.split(",")
    rows = [
        bench_scenario(n, args.scenes, args.seed, args.duration)
        for n in progress_bar(names, desc="scenarios", file=sys.stderr)
    ]
    width = 44
    header = f"{'figure':<{width}}{'reference':>16}" + "".join(f"{n[:12]:>13}" for n in names)
    print(header)
    print("-" * len(header))
    checks: dict[str, dict[str, bool]] = {}
    for fig in FIGURES:
        hi = "inf" if math.isinf(fig.hi) else f"{fig.hi:g}"
        ref = f"[{fig.lo:g}, {hi}]"
        cells = []
        for r in rows:
            v = r[fig.key]
            if not _applies(fig, r["scenario"]) or math.isnan(v):
                cells.append(f"{_fmt(v) + ' -':>13}")
                continue
            ok = in_range(fig.key, v)
            checks.setdefault(fig.key, {})[r["scenario"]] = ok
            cells.append(f"{_fmt(v) + (' ok' if ok else ' !!'):>13}")
        print(f"{fig.label:<{width}}{ref:>16}" + "".join(cells))
    for key, label in (
        ("iou_between_seeds", "map IoU between seeds"),
        ("enclosed_blocks", "enclosed blocks per map"),
        ("km", "vehicle-km measured"),
        ("lane_changes", "lane changes measured"),
        ("cv_samples", "CV samples"),
    ):
        print(f"{label:<{width}}{'':>16}" + "".join(f"{_fmt(r[key]):>13}" for r in rows))
    fps = sum(r["frames"] for r in rows) / sum(r["seconds"] for r in rows)
    n_ok = sum(v for c in checks.values() for v in c.values())
    n_all = sum(len(c) for c in checks.values())
    print(f"{n_ok}/{n_all} figures in range; generation and measuring {fps:.0f} frames/s")
    if args.json:
        summary = {
            "benchmark": "realism",
            "duration_s": args.duration,
            "scenes_per_scenario": args.scenes,
            "rows": rows,
            "reference": {
                f.key: {
                    "lo": f.lo,
                    "hi": None if math.isinf(f.hi) else f.hi,
                    "source": f.source,
                    "scenarios": list(f.scenarios),
                }
                for f in FIGURES
            },
            "in_range": checks,
        }
        print(json.dumps(summary, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
