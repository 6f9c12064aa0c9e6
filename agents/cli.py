"""``agents`` command line: ``train``, ``evaluate``, ``compare``.

Each subcommand exposes ``main(argv) -> int`` in its own module.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "train": ("agents.train", "Train a detection + prediction model."),
    "evaluate": ("agents.evaluate", "Evaluate a checkpoint: AP, l2, CtrORFP, BoxORFP."),
    "compare": ("agents.compare", "Reproduce the paper's Table 1 and Table 2."),
}


def _usage() -> str:
    lines = ["usage: agents COMMAND [ARGS]", "", "commands:"]
    lines += [f"  {name:<10} {doc}" for name, (_, doc) in COMMANDS.items()]
    lines += ["", "Run 'agents COMMAND --help' for the options of a command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(
            f"agents: unknown command {name!r}; choose one of {sorted(COMMANDS)}", file=sys.stderr
        )
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
