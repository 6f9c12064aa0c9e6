"""``agents`` command line: ``train``, ``evaluate``, ``compare``, ``figures``, ``outcome``.

Each command is the ``main(argv) -> int`` of its module.
"""

from __future__ import annotations

import sys

from scenegym.cli_support import Command, run_commands

COMMANDS: dict[str, Command] = {
    "train": Command("agents.train:main", "Train a detection + prediction model."),
    "evaluate": Command("agents.evaluate:main", "Evaluate a checkpoint: AP, l2, CtrORFP, BoxORFP."),
    "compare": Command("agents.compare:main", "Reproduce the paper's Table 1 and Table 2."),
    "figures": Command("agents.figures:main", "Draw the comparison's pictures from results.json."),
    "outcome": Command("agents.outcome:main", "Write the README's outcome from results.json."),
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``agents``; returns the exit code of the command."""
    return run_commands("agents", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
