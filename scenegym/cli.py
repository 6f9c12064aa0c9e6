"""``scenegym`` command line: ``generate``, ``info``, ``replay``.

Each subcommand lives beside the code it drives and exposes ``main(argv) -> int``.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "generate": (
        "scenegym.dataset.cli",
        "Write Parquet shards and a manifest of generated scenes.",
    ),
    "info": ("scenegym.dataset.cli", "Summarise a dataset directory and verify its checksums."),
    "replay": ("scenegym.viz.cli", "Write a Rerun recording (.rrd) of a stored scene."),
}


def _usage() -> str:
    lines = ["usage: scenegym COMMAND [ARGS]", "", "commands:"]
    lines += [f"  {name:<10} {doc}" for name, (_, doc) in COMMANDS.items()]
    lines += ["", "Run 'scenegym COMMAND --help' for the options of a command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(
            f"scenegym: unknown command {name!r}; choose one of {sorted(COMMANDS)}", file=sys.stderr
        )
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(getattr(module, f"{name}_main")(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
