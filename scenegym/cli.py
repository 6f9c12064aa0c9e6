"""``scenegym`` command line: ``generate``, ``info``, ``replay``.

Each command lives beside the code it drives and is a ``main(argv) -> int``.
"""

from __future__ import annotations

import sys

from scenegym.cli_support import Command, run_commands

COMMANDS: dict[str, Command] = {
    "generate": Command(
        "scenegym.dataset.cli:generate_main",
        "Write Parquet shards and a manifest of generated scenes.",
    ),
    "info": Command(
        "scenegym.dataset.cli:info_main",
        "Summarise a dataset directory and verify its checksums.",
    ),
    "replay": Command(
        "scenegym.viz.cli:replay_main",
        "Write a Rerun recording (.rrd) of a stored scene.",
    ),
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``scenegym``; returns the exit code of the command."""
    return run_commands("scenegym", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
