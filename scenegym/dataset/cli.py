"""``scenegym generate`` and ``scenegym info``."""

from __future__ import annotations

import argparse
import json
import sys
import time

from scenegym.dataset.errors import DatasetError, ShardError
from scenegym.dataset.manifest import GenerateConfig
from scenegym.presets import PRESETS

__all__ = ["generate_main", "info_main"]


def _generate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="scenegym generate",
        description=(
            "Generate scenes and write them as Parquet shards plus manifest.json. The same "
            "arguments give byte-identical shards whatever --workers or --backend; re-running "
            "completes an interrupted directory and does nothing to a complete one."
        ),
    )
    p.add_argument("--scenario", required=True, help="scenario name (scenarios/NAME.toml) or path")
    p.add_argument("--scenes", required=True, type=int, help="number of scenes")
    p.add_argument("--seed", required=True, type=int, help="dataset seed (>= 0)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--workers", type=int, default=1, help="parallel workers (default 1)")
    p.add_argument("--backend", choices=["local", "ray"], default="local", help="default local")
    p.add_argument(
        "--ray-address",
        default=None,
        help="address of a running Ray cluster (default: start a local instance)",
    )
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu", help="default cpu")
    p.add_argument("--scenes-per-shard", type=int, default=8, help="scenes per shard (default 8)")
    p.add_argument(
        "--duration", type=float, default=20.0, help="scene length in seconds (default 20)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _check_scenario(name: str) -> None:
    """Fail before touching --out when the scenario does not exist."""
    try:
        from scenegym.scenario import load_scenario
    except ImportError:
        return
    load_scenario(name)


def generate_main(argv: list[str] | None = None) -> int:
    """Entry point of ``scenegym generate``; returns the exit code."""
    args = _generate_parser().parse_args(argv)
    from scenegym.dataset.writer import generate_dataset

    try:
        config = GenerateConfig(
            scenario=args.scenario,
            scenes=args.scenes,
            seed=args.seed,
            preset=args.preset,
            scenes_per_shard=args.scenes_per_shard,
            duration_s=args.duration,
        )
        _check_scenario(config.scenario)
        t0 = time.perf_counter()
        result = generate_dataset(
            args.out,
            config,
            workers=args.workers,
            backend=args.backend,
            ray_address=args.ray_address,
            progress=not args.quiet,
        )
    except (ValueError, FileNotFoundError) as e:
        print(f"scenegym generate: error: {e}", file=sys.stderr)
        return 2
    totals = result.manifest["totals"]
    if result.status == "complete":
        print(
            f"{args.out}: already complete ({totals['scenes']} scenes, {totals['frames']} frames); "
            "nothing to do"
        )
    else:
        print(
            f"{args.out}: wrote {len(result.shards_written)} of {len(result.manifest['shards'])} "
            f"shards ({totals['scenes']} scenes, {totals['frames']} frames, "
            f"{totals['bytes'] / 1e6:.1f} MB) in {time.perf_counter() - t0:.1f} s"
        )
    return 0


def info_main(argv: list[str] | None = None) -> int:
    """Entry point of ``scenegym info``: summary and checksum verification; returns the exit code.

    Exit codes: 0 fine, 1 a shard is corrupted or missing, 2 not a (readable) scenegym dataset.
    """
    p = argparse.ArgumentParser(
        prog="scenegym info",
        description="Summarise a scenegym dataset directory and verify its shard checksums.",
    )
    p.add_argument("dir", help="dataset directory")
    p.add_argument("--no-verify", action="store_true", help="skip the sha256 verification")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    args = p.parse_args(argv)
    from scenegym.dataset.reader import open_dataset

    try:
        ds = open_dataset(args.dir, verify=False)
        verified = False
        if not args.no_verify:
            ds.verify()
            verified = True
        summary = ds.summary()
    except ShardError as e:
        print(f"scenegym info: error: {e}", file=sys.stderr)
        return 1
    except (DatasetError, FileNotFoundError) as e:
        print(f"scenegym info: error: {e}", file=sys.stderr)
        return 2
    summary["checksums"] = "ok" if verified else "not verified"
    if args.json:
        print(json.dumps(summary, sort_keys=True))
        return 0
    rows = [
        ("directory", args.dir),
        ("scenario", summary["scenario"]),
        ("preset", summary["preset"]),
        ("scenes", summary["scenes"]),
        ("shards", summary["shards"]),
        ("frames", summary["frames"]),
        ("actors (SDV included)", summary["actors"]),
    ]
    rows += [(f"  {name}", n) for name, n in summary["actors_per_class"].items()]
    rows += [
        ("  parked", summary["parked"]),
        ("size", f"{summary['bytes'] / 1e6:.1f} MB"),
        ("bytes per frame", f"{summary['bytes_per_frame']:.0f}"),
        ("checksums", f"{summary['checksums']} ({2 * summary['shards']} files)"),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    return 0
