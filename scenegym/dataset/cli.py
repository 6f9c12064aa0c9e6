"""``scenegym generate`` and ``scenegym info``."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from typing import Annotated, Literal

from scenegym import cli_support
from scenegym.dataset.errors import DatasetError, ShardError
from scenegym.dataset.manifest import GenerateConfig
from scenegym.dataset.reader import open_dataset
from scenegym.dataset.writer import generate_dataset
from scenegym.scenario import load_scenario

__all__ = ["GenerateArgs", "InfoArgs", "generate_main", "info_main"]


@dataclasses.dataclass(frozen=True)
class GenerateArgs:
    """Generate scenes and write them as Parquet shards plus manifest.json.

    The same arguments give byte-identical shards whatever --workers or --backend; re-running
    completes an interrupted directory and does nothing to a complete one.
    """

    scenario: Annotated[str, cli_support.conf.arg(metavar="NAME")]
    """Scenario name (scenarios/NAME.toml) or path."""
    scenes: Annotated[int, cli_support.conf.arg(metavar="N")]
    """Number of scenes."""
    seed: Annotated[int, cli_support.conf.arg(metavar="S")]
    """Dataset seed (>= 0)."""
    out: Annotated[str, cli_support.conf.arg(metavar="DIR")]
    """Output directory."""
    workers: Annotated[int, cli_support.conf.arg(metavar="W")] = 1
    """Parallel workers."""
    backend: Literal["local", "ray"] = "local"
    """Where the workers run: local processes or Ray tasks."""
    ray_address: str | None = None
    """Address of a running Ray cluster; None starts a local instance."""
    # The names of scenegym.presets.PRESETS (tests/test_cli.py checks that they agree).
    preset: Literal["cpu", "paper"] = "cpu"
    """BEV preset of the scenes."""
    scenes_per_shard: int = 8
    """Scenes per shard."""
    duration: float = 20.0
    """Scene length [s]."""
    quiet: bool = False
    """No progress bar."""


@dataclasses.dataclass(frozen=True)
class InfoArgs:
    """Summarise a scenegym dataset directory and verify its shard checksums."""

    directory: Annotated[str, cli_support.conf.Positional, cli_support.conf.arg(metavar="DIR")]
    """Dataset directory."""
    verify: bool = True
    """Verify the sha256 checksums of the shards."""
    json: bool = False
    """Print the summary as one JSON object."""


@cli_support.returns_exit_code
def generate_main(argv: list[str] | None = None) -> int:
    """Entry point of ``scenegym generate``; returns the exit code (0 ok, 2 bad input)."""
    args = cli_support.parse(GenerateArgs, argv, prog="scenegym generate")
    try:
        config = GenerateConfig(
            scenario=args.scenario,
            scenes=args.scenes,
            seed=args.seed,
            preset=args.preset,
            scenes_per_shard=args.scenes_per_shard,
            duration_s=args.duration,
        )
        load_scenario(config.scenario)  # an unknown scenario fails before --out is touched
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


@cli_support.returns_exit_code
def info_main(argv: list[str] | None = None) -> int:
    """Entry point of ``scenegym info``: summary and checksum verification; returns the exit code.

    Exit codes: 0 fine, 1 a shard is corrupted or missing, 2 not a (readable) scenegym dataset.
    """
    args = cli_support.parse(InfoArgs, argv, prog="scenegym info")
    try:
        ds = open_dataset(args.directory, verify=False)
        if args.verify:
            ds.verify()
        summary = ds.summary()
    except ShardError as e:
        print(f"scenegym info: error: {e}", file=sys.stderr)
        return 1
    except (DatasetError, FileNotFoundError) as e:
        print(f"scenegym info: error: {e}", file=sys.stderr)
        return 2
    summary["checksums"] = "ok" if args.verify else "not verified"
    if args.json:
        print(json.dumps(summary, sort_keys=True))
        return 0
    rows = [
        ("directory", args.directory),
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
