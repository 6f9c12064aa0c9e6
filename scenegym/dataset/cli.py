"""``scenegym generate`` and ``scenegym info``."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import signal
import sys
import threading
import time
from collections.abc import Iterator
from types import FrameType
from typing import Annotated, Literal

from scenegym import cli_support
from scenegym.dataset.errors import DatasetError, ShardError
from scenegym.dataset.manifest import GenerateConfig
from scenegym.dataset.reader import open_dataset
from scenegym.dataset.writer import generate_dataset

__all__ = ["GenerateArgs", "InfoArgs", "generate_main", "info_main"]


@dataclasses.dataclass(frozen=True)
class GenerateArgs:
    """Generate scenes and write them as Parquet shards plus manifest.json.

    The same arguments give byte-identical shards whatever --workers or --backend; re-running
    completes an interrupted directory and does nothing to a complete one. A directory is tied to
    its arguments and to the content of its scenario: another config, or an edited scenario file,
    is refused (naming what differs) rather than mixed in.
    """

    scenario: Annotated[str, cli_support.conf.arg(metavar="NAME")]
    """Scenario name (scenarios/NAME.toml) or path."""
    scenes: Annotated[int, cli_support.conf.arg(metavar="N")]
    """Number of scenes (at most 10000000)."""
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
    """Scene length [s]: at least T_h + T_f + 1 frames of the preset (3.6 s cpu, 4.1 s paper), at
    most 600 s."""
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


class Terminated(BaseException):
    """SIGTERM arrived during ``generate`` (a BaseException, like KeyboardInterrupt, so that no
    ``except Exception`` on the way swallows it)."""


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """Turn SIGTERM into ``Terminated`` in the main thread, so the pool is stopped and the command
    exits cleanly; a second SIGTERM kills at once (the workers then die with the parent)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        raise Terminated

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@cli_support.returns_exit_code
def generate_main(argv: list[str] | None = None) -> int:
    """Entry point of ``scenegym generate``; returns the exit code.

    Exit codes: 0 ok, 1 a write failed (disk full...), 2 bad input (arguments, scenario, --out),
    130 interrupted (Ctrl-C), 143 terminated (SIGTERM); the last two stop the workers, and
    re-running the same command completes the directory.
    """
    args = cli_support.parse(GenerateArgs, argv, prog="scenegym generate")
    prog = "scenegym generate"
    stopped = f"the workers were stopped; re-run the same command to complete {args.out!r}"
    try:
        config = GenerateConfig(
            scenario=args.scenario,
            scenes=args.scenes,
            seed=args.seed,
            preset=args.preset,
            scenes_per_shard=args.scenes_per_shard,
            duration_s=args.duration,
        )
        t0 = time.perf_counter()
        with _sigterm_raises():  # every argument is checked before --out is touched
            result = generate_dataset(
                args.out,
                config,
                workers=args.workers,
                backend=args.backend,
                ray_address=args.ray_address,
                progress=not args.quiet,
            )
    except Terminated:
        print(f"{prog}: terminated (SIGTERM); {stopped}", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; {stopped}", file=sys.stderr)
        return 128 + signal.SIGINT
    except (ValueError, FileNotFoundError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        where = f" ({e.filename})" if e.filename else ""
        print(
            f"{prog}: error: writing {args.out!r} failed: {e.strerror or e}{where}", file=sys.stderr
        )
        return 1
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
