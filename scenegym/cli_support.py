"""What the ``scenegym`` and ``agents`` command lines share: a subcommand dispatcher and a parser.

A command is a function ``main(argv) -> int`` (the exit code: 0 ok, 2 bad input) whose arguments
are a frozen dataclass: :func:`parse` builds the ``--help`` text from the field docstrings (tyro)
and turns every kind of bad input into one message and exit code 2, without a traceback.
:func:`run_commands` picks the command by its first argument and imports its module only then,
so that ``scenegym --help`` stays fast.

tyro is slow to import, so it is imported inside the functions. Argument dataclasses still use
tyro's markers through :data:`conf`, written in postponed (``from __future__ import annotations``)
annotations, which tyro evaluates only when it parses::

    from scenegym import cli_support

    @dataclasses.dataclass(frozen=True)
    class InfoArgs:
        directory: Annotated[str, cli_support.conf.Positional, cli_support.conf.arg(metavar="DIR")]
        \"\"\"Dataset directory.\"\"\"

(``from scenegym.cli_support import conf`` would import tyro at once.)

A command checks its outputs with :func:`check_output_path` before it does any work, so that an
unwritable ``--out`` is one message and exit code 2 at once, not a traceback after the work.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import os
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from tyro import conf

__all__ = [
    "Command",
    "OutputPathError",
    "check_output_path",
    "conf",
    "parse",
    "returns_exit_code",
    "run_commands",
    "usage",
]

T = TypeVar("T")
Main = Callable[..., int]


@dataclasses.dataclass(frozen=True)
class Command:
    """One subcommand of a dispatcher.

    Attributes:
        target: ``"package.module:function"``, the command's ``main(argv) -> int``; the module is
            imported only when the command runs.
        summary: one line for the dispatcher's usage text.
    """

    target: str
    summary: str

    def __post_init__(self) -> None:
        module, _, function = self.target.partition(":")
        if not module or not function:
            raise ValueError(f"Command.target must be 'module:function', got {self.target!r}")

    def load(self) -> Main:
        """Import the module and return the command's ``main``."""
        module, _, function = self.target.partition(":")
        return getattr(importlib.import_module(module), function)


def usage(prog: str, commands: Mapping[str, Command]) -> str:
    """The usage text of dispatcher ``prog``: one line per command."""
    width = max((len(name) for name in commands), default=0) + 2
    lines = [f"usage: {prog} COMMAND [ARGS]", "", "commands:"]
    lines += [f"  {name:<{width}}{command.summary}" for name, command in commands.items()]
    lines += ["", f"Run '{prog} COMMAND --help' for the options of a command."]
    return "\n".join(lines)


def run_commands(prog: str, commands: Mapping[str, Command], argv: Sequence[str] | None) -> int:
    """Run the command named by ``argv[0]`` on the rest of ``argv``; return its exit code.

    No arguments, ``-h`` or ``--help`` print the usage text (exit code 0); an unknown command is
    an error naming the allowed ones (exit code 2).

    Args:
        prog: the dispatcher's name, e.g. ``"scenegym"``.
        commands: the commands by name, in the order of the usage text.
        argv: the arguments after ``prog``; None reads ``sys.argv[1:]``.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(prog, commands))
        return 0
    name, rest = argv[0], argv[1:]
    if name not in commands:
        print(
            f"{prog}: error: unknown command {name!r}; choose one of {', '.join(commands)}\n"
            f"Run '{prog} --help' for the list of commands.",
            file=sys.stderr,
        )
        return 2
    return int(commands[name].load()(rest) or 0)


def returns_exit_code(main: Main) -> Main:
    """Decorate a command's ``main(argv)`` so that it returns, rather than raises, the code of a
    ``SystemExit`` (``--help``: 0; bad arguments, see :func:`parse`: 2).

    Callers (the dispatcher, tests) then get an int whichever way the command ends.
    """

    @functools.wraps(main)
    def wrapper(argv: list[str] | None = None) -> int:
        try:
            return main(argv)
        except SystemExit as e:
            return e.code if isinstance(e.code, int) else 0 if e.code is None else 2

    return wrapper


def parse(
    config_cls: type[T], argv: Sequence[str] | None, prog: str, description: str | None = None
) -> T:
    """Parse ``argv`` into an instance of the dataclass ``config_cls`` with tyro.

    Flags are the field names with ``-`` for ``_`` (``scenes_per_shard``: ``--scenes-per-shard``);
    a boolean field with a default gives ``--flag`` and ``--no-flag``; the field docstrings are the
    ``--help`` text. Use it in a ``main`` decorated with :func:`returns_exit_code`.

    Args:
        config_cls: a (frozen) dataclass; its ``__post_init__`` may raise ``ValueError``.
        argv: the command's arguments; None reads ``sys.argv[1:]``.
        prog: the command as typed, e.g. ``"scenegym generate"``; it starts every error message.
        description: the first paragraph of ``--help``; None uses the class docstring.

    Raises:
        SystemExit: 0 after ``--help``; 2 after printing to stderr why the arguments are bad: a
            missing or unknown flag, a value of the wrong type or not among the allowed ones (tyro's
            message names the flag and the choices), or a ``ValueError`` of ``__post_init__``
            (printed as ``"PROG: error: MESSAGE"``).
    """
    import tyro

    args = list(sys.argv[1:] if argv is None else argv)
    try:
        return tyro.cli(config_cls, args=args, prog=prog, description=description)
    except ValueError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None


class OutputPathError(ValueError):
    """An output path that cannot be written; the message names it (and what is in the way)."""


def check_output_path(
    path: str | os.PathLike[str], *, directory: bool = False, label: str = "output"
) -> Path:
    """Check, before any work is done, that ``path`` can be written; return it as a ``Path``.

    A file output (``directory=False``) is written as a temporary file in its folder and renamed
    onto ``path``: ``path`` must not be a directory, and its folder must exist and be writable or
    be creatable. A directory output (``directory=True``) must be a writable directory, or be
    creatable (``mkdir -p``). Creatable means that the nearest existing ancestor is a writable
    directory. Writability is tested by creating and removing a hidden file, which also catches
    read-only file systems, ``/proc`` and ``/sys`` (where permission bits do not tell); nothing
    else is created.

    Args:
        path: the file or directory the command will write.
        directory: whether ``path`` is a directory (else a file).
        label: how the message names the output, e.g. ``"--out"``.

    Raises:
        OutputPathError: (a ``ValueError``) ``path`` cannot be written; the one-line message names
            ``path`` and the reason, e.g. ``cannot write --out 'a/b': 'a' is a file, not a
            directory``.
    """
    target = Path(path)
    what = f"cannot write {label} {str(target)!r}"
    if target.is_dir():
        if not directory:
            raise OutputPathError(f"{what}: it is a directory")
        folder = target
    elif os.path.lexists(target):
        if directory:
            raise OutputPathError(f"{what}: it is a file, not a directory")
        folder = target.parent
    else:
        folder = target if directory else target.parent
    folder = Path(os.path.abspath(folder))
    while not os.path.lexists(folder):
        folder = folder.parent
    if not folder.is_dir():
        raise OutputPathError(f"{what}: {str(folder)!r} is a file, not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
    except OSError as e:
        raise OutputPathError(
            f"{what}: cannot create files in {str(folder)!r}: {e.strerror or e}"
        ) from None
    os.close(fd)
    os.unlink(probe)
    return target


def __getattr__(name: str) -> Any:
    # ``conf`` is ``tyro.conf``, imported on first use (see the module docstring).
    if name == "conf":
        import tyro.conf

        return tyro.conf
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
