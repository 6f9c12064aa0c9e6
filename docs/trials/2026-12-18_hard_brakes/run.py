"""Where brakings harder than 6 m/s^2 come from: every vehicle tick whose commanded acceleration
is below -6 m/s^2 (moving faster than 0.3 m/s) is tagged with the term that set it.

Tags: ``crossing`` (the conflict resolver's give-way to a crossing or merging vehicle: stop
before its swept path), ``following`` (the resolver's gap hold behind a leader on the same
path), ``lights_crossings`` (``traffic.vru``: red lights, occupied crosswalks), ``lane_end``,
``idm`` and the rest of ``SceneVehicle.act``'s terms. For the crossing give-ways the vehicle's
speed, the index of the first 0.5 s sample of its predicted path on the other's (``k0``) and
its give-way acceleration the tick before are kept.

Usage: ``python docs/trials/2026-12-18_hard_brakes/run.py [--scenes 3] [--out summary.json]``
"""

from __future__ import annotations

import argparse
import collections
import inspect
import json
import statistics
import sys
from pathlib import Path

import scenegym.traffic.conflicts as conflicts
import scenegym.traffic.vehicles as vehicles
import scenegym.traffic.vru as vru
from scenegym.world import generate_scene

HERE = Path(__file__).resolve().parent
SCENARIOS = ("urban", "intersection", "city")


def _crossing_line() -> int:
    """First source line of ``ConflictResolver.resolve``'s crossing/merging part."""
    lines, start = inspect.getsourcelines(conflicts.ConflictResolver.resolve)
    return start + next(i for i, t in enumerate(lines) if "chains = [self._chain_key" in t)


def instrument(ticks: list[dict]) -> None:
    """Patch the give-way setters and ``SceneVehicle.act`` to tag hard-brake ticks into
    ``ticks``."""
    cross_from = _crossing_line()
    set_c, set_v = conflicts._set_yield, vru._set_yield

    def tag_conflicts(v, acc):
        caller = sys._getframe(1)
        before = v.yield_acc
        set_c(v, acc)
        if v.yield_acc != before:
            crossing = caller.f_lineno >= cross_from
            v._trial_tag = "crossing" if crossing else "following"
            v._trial_k0 = caller.f_locals.get("k0") if crossing else None

    def tag_vru(v, acc):
        before = v.yield_acc
        set_v(v, acc)
        if v.yield_acc != before:
            v._trial_tag, v._trial_k0 = "lights_crossings", None

    conflicts._set_yield, vru._set_yield = tag_conflicts, tag_vru
    act = vehicles.SceneVehicle.act
    resolve = conflicts.ConflictResolver.resolve

    def resolve_tracking(self, vs):
        for v in vs:  # the give-way of the tick before, then this tick's from scratch
            v._trial_prev = v.yield_acc
            v._trial_tag = None
        resolve(self, vs)

    def act_tagged(self, action=None):
        act(self, action)
        a = float(self.action["acceleration"])
        if self.crashed or a >= -6.0 or self.speed <= 0.3:
            return
        terms = {"idm": float(getattr(self, "_trial_idm", 0.0))}
        if self.yield_acc is not None:
            terms["yield"] = float(self.yield_acc)
        if self.router is not None:
            terms["lane_end"] = float(self.router.lane_end_acceleration(self))
        term = min(terms, key=terms.get)
        tag = (getattr(self, "_trial_tag", None) or "yield") if term == "yield" else term
        rec = {"tag": tag, "acc": round(a, 2), "speed": round(float(self.speed), 2)}
        if tag == "crossing":
            prev = getattr(self, "_trial_prev", None)
            rec["k0"] = getattr(self, "_trial_k0", None)
            rec["prev_yield"] = None if prev is None else round(float(prev), 2)
        ticks.append(rec)

    idm_act = vehicles.SceneVehicle._idm_act

    def idm_recorded(self):
        idm_act(self)
        self._trial_idm = self.action["acceleration"]

    conflicts.ConflictResolver.resolve = resolve_tracking
    vehicles.SceneVehicle.act = act_tagged
    vehicles.SceneVehicle._idm_act = idm_recorded


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=3, help="scenes per scenario (seeds 0..)")
    parser.add_argument("--out", default=str(HERE / "summary.json"))
    args = parser.parse_args(argv)
    ticks: list[dict] = []
    instrument(ticks)
    out = {}
    for name in SCENARIOS:
        ticks.clear()
        for seed in range(args.scenes):
            generate_scene(name, seed=seed, duration_s=20.0)
        tags = collections.Counter(t["tag"] for t in ticks)
        cross = [t for t in ticks if t["tag"] == "crossing"]
        out[name] = {
            "hard_brake_ticks": len(ticks),
            "by_tag": dict(tags.most_common()),
            "crossing_median_speed": statistics.median(t["speed"] for t in cross)
            if cross
            else None,
            "crossing_k0": dict(collections.Counter(str(t["k0"]) for t in cross)),
            "crossing_braking_before": sum(
                1 for t in cross if t["prev_yield"] is not None and t["prev_yield"] < 0
            ),
        }
        print(name, json.dumps(out[name]))
    Path(args.out).write_text(json.dumps({"scenes": args.scenes, "scenarios": out}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
