"""Hard brakes per vehicle-km under variants of the conflict resolver's give-way, patched in
(nothing in scenegym changes): the realism report's figure on the scenes of ``run.py``'s table.

Variants: ``committed``; ``sync_lag_1.5s`` (pairs whose predicted boxes meet within 1.5 s of
each other's times count as meeting, not 1 s: earlier give-ways); ``samples_0.25s`` (the
predicted paths sampled every 0.25 s instead of 0.5 s: the stop point jumps half as far);
``creep`` (a slow vehicle creeps to a stop point more than one step away instead of stopping
within one step when it is nearer than 0.3 m).

Usage: ``python docs/trials/2026-12-18_hard_brakes/levers.py [--scenes 4] [--out levers.json]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import scenegym.traffic.conflicts as conflicts
from scenegym.realism import aggregate, scene_samples
from scenegym.scenario import load_scenario
from scenegym.world import build_scene_map, generate_scene

HERE = Path(__file__).resolve().parent
SCENARIOS = ("urban", "intersection", "city")
COMMITTED = {
    "SYNC_LAG": conflicts.SYNC_LAG,
    "HORIZON": conflicts.HORIZON,
    "_stop_acc": conflicts.ConflictResolver._stop_acc,
}


def _creep_stop_acc(self, v, k0, margin=conflicts.STOP_MARGIN):
    if k0 >= len(conflicts.HORIZON):
        return 0.0
    d_stop = max(v.speed, conflicts.CROSS_MIN_SPEED) * float(conflicts.HORIZON[k0]) - margin
    if d_stop <= 0.05 or v.speed * self.dt >= d_stop:
        return -v.speed / self.dt
    return -(v.speed**2) / (2 * d_stop)


def apply(variant: str) -> None:
    conflicts.SYNC_LAG = COMMITTED["SYNC_LAG"]
    conflicts.HORIZON = COMMITTED["HORIZON"]
    conflicts.ConflictResolver._stop_acc = COMMITTED["_stop_acc"]
    if variant == "sync_lag_1.5s":
        conflicts.SYNC_LAG = 3
    elif variant == "samples_0.25s":
        conflicts.HORIZON = np.arange(0.0, 4.01, 0.25)
        conflicts.SYNC_LAG = 4  # the same 1 s
    elif variant == "creep":
        conflicts.ConflictResolver._stop_acc = _creep_stop_acc
    elif variant != "committed":
        raise ValueError(f"unknown variant {variant!r}")


def measure(name: str, scenes: int) -> dict:
    sc = load_scenario(name)
    samples, attempts = [], []
    t0 = time.perf_counter()
    for seed in range(scenes):
        scene = generate_scene(name, seed=seed, duration_s=20.0)
        attempts.append(int(scene.metadata["attempt"]))
        samples.append(scene_samples(scene, build_scene_map(sc, seed, 20.0)))
    row = aggregate(samples)
    return {
        "hard_brakes_per_km": row["hard_brakes_per_km"],
        "km": row["km"],
        "attempts": attempts,
        "seconds": time.perf_counter() - t0,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--variants", default="committed,sync_lag_1.5s,samples_0.25s,creep")
    parser.add_argument("--out", default=str(HERE / "levers.json"))
    args = parser.parse_args(argv)
    out: dict[str, dict] = {}
    for variant in args.variants.split(","):
        apply(variant)
        out[variant] = {name: measure(name, args.scenes) for name in SCENARIOS}
        cells = ", ".join(
            f"{n} {r['hard_brakes_per_km']:.3f}/km ({r['seconds']:.0f} s, attempts {r['attempts']})"
            for n, r in out[variant].items()
        )
        print(variant, cells, flush=True)
    apply("committed")
    Path(args.out).write_text(json.dumps({"scenes": args.scenes, "variants": out}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
