"""The command lines: the shared dispatcher and parser (``scenegym.cli_support``), the ``--help``
of all six commands, and bad input: exit code 2 and a message naming the flag, no traceback."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import typing

import pytest

from agents import cli as agents_cli
from scenegym import cli as scenegym_cli
from scenegym import cli_support
from scenegym.dataset.cli import GenerateArgs, InfoArgs
from scenegym.presets import PRESETS
from scenegym.viz.cli import ReplayArgs

HELP_FLAGS: dict[tuple[str, str], tuple[str, ...]] = {
    ("scenegym", "generate"): (
        "--scenario NAME",
        "--scenes N",
        "--seed S",
        "--out DIR",
        "--workers W",
        "--backend {local,ray}",
        "--ray-address",
        "--preset {cpu,paper}",
        "--scenes-per-shard",
        "--duration",
        "--quiet",
    ),
    ("scenegym", "info"): ("DIR", "--no-verify", "--json"),
    ("scenegym", "replay"): (
        "DIR",
        "--scene I",
        "--out FILE.rrd",
        "--no-lidar",
        "--lidar-voxel M",
        "--color-by {height,intensity}",
        "--bev",
        "--quiet",
    ),
    ("agents", "train"): ("--data", "--loss", "--truncation", "--lambda", "--steps", "--resume"),
    ("agents", "evaluate"): ("--ckpt", "--data", "--split", "--out", "--rrd", "--rrd-frames"),
    ("agents", "compare"): ("--data", "--test-data", "--seeds", "--quick", "--lambda-grid"),
}
DISPATCHERS = {"scenegym": scenegym_cli, "agents": agents_cli}


def plain(text: str) -> str:
    """``text`` without tyro's box drawing and line wrapping."""
    return " ".join(re.sub("[\u2500-\u257f]", " ", text).split())


@pytest.mark.parametrize("prog", sorted(DISPATCHERS))
def test_dispatcher_usage_lists_the_commands(prog: str, capsys: pytest.CaptureFixture[str]) -> None:
    module = DISPATCHERS[prog]
    for argv in ([], ["--help"], ["-h"]):
        assert module.main(argv) == 0
        out = capsys.readouterr().out
        assert out.startswith(f"usage: {prog} COMMAND")
        for name, command in module.COMMANDS.items():
            assert f"{name}  " in out and command.summary in out


@pytest.mark.parametrize("prog", sorted(DISPATCHERS))
def test_unknown_command_names_the_allowed_ones(
    prog: str, capsys: pytest.CaptureFixture[str]
) -> None:
    module = DISPATCHERS[prog]
    assert module.main(["frobnicate", "--out", "x"]) == 2
    err = capsys.readouterr().err
    assert f"{prog}: error: unknown command 'frobnicate'" in err
    assert "choose one of " + ", ".join(module.COMMANDS) in err


@pytest.mark.parametrize(("prog", "command"), sorted(HELP_FLAGS))
def test_help_of_every_command(prog: str, command: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert DISPATCHERS[prog].main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: {prog} {command}")
    for flag in HELP_FLAGS[prog, command]:
        assert flag in out, flag


def test_commands_resolve_to_their_mains() -> None:
    from agents import compare, evaluate, train
    from scenegym.dataset import cli as dataset_cli
    from scenegym.viz import cli as viz_cli

    assert scenegym_cli.COMMANDS["generate"].load() is dataset_cli.generate_main
    assert scenegym_cli.COMMANDS["info"].load() is dataset_cli.info_main
    assert scenegym_cli.COMMANDS["replay"].load() is viz_cli.replay_main
    assert agents_cli.COMMANDS["train"].load() is train.main
    assert agents_cli.COMMANDS["evaluate"].load() is evaluate.main
    assert agents_cli.COMMANDS["compare"].load() is compare.main
    with pytest.raises(ValueError, match="module:function"):
        cli_support.Command("scenegym.cli", "no function")


def test_flags_parse_to_the_documented_values() -> None:
    args = cli_support.parse(
        GenerateArgs,
        ["--scenario", "urban", "--scenes", "4", "--seed", "7", "--out", "d", "--workers", "2"]
        + ["--backend", "ray", "--scenes-per-shard", "3", "--duration", "4.5", "--quiet"],
        prog="scenegym generate",
    )
    assert args == GenerateArgs(
        "urban", 4, 7, "d", workers=2, backend="ray", scenes_per_shard=3, duration=4.5, quiet=True
    )
    defaults = cli_support.parse(
        GenerateArgs, ["--scenario", "u", "--scenes", "1", "--seed", "0", "--out", "d"], "p"
    )
    assert (defaults.workers, defaults.backend, defaults.preset, defaults.quiet) == (
        1,
        "local",
        "cpu",
        False,
    )
    assert cli_support.parse(InfoArgs, ["d", "--no-verify", "--json"], "p") == InfoArgs(
        "d", verify=False, json=True
    )
    assert cli_support.parse(InfoArgs, ["d"], "p") == InfoArgs("d", verify=True, json=False)
    replay = cli_support.parse(
        ReplayArgs,
        ["d", "--scene", "2", "--out", "x.rrd", "--no-lidar", "--bev", "--lidar-voxel", "0"],
        "p",
    )
    assert replay == ReplayArgs("d", 2, "x.rrd", lidar=False, lidar_voxel=0.0, bev=True)


def test_preset_choices_are_the_presets() -> None:
    hints = typing.get_type_hints(GenerateArgs)
    assert set(typing.get_args(hints["preset"])) == set(PRESETS)
    assert all(dataclasses.is_dataclass(c) for c in (GenerateArgs, InfoArgs, ReplayArgs))


def test_bad_choice_names_the_flag_and_the_choices(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["generate", "--scenario", "urban", "--scenes", "1", "--seed", "0", "--out", "d"]
    assert scenegym_cli.main([*argv, "--backend", "dask"]) == 2
    err = plain(capsys.readouterr().err)
    assert "backend" in err and "dask" in err and "'local'" in err and "'ray'" in err
    assert scenegym_cli.main([*argv, "--preset", "gpu"]) == 2
    err = plain(capsys.readouterr().err)
    assert "preset" in err and "'cpu'" in err and "'paper'" in err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["generate", "--scenes", "1", "--seed", "0", "--out", "d"], ["--scenario"]),
        (["generate", "--scenario", "u", "--scenes", "x", "--seed", "0", "--out", "d"], ["scenes"]),
        (["info"], ["DIR"]),
        (["replay", "d", "--scene", "0", "--out", "x.txt"], ["--out", ".rrd", "x.txt"]),
        (["replay", "d", "--scene", "0", "--out", "x.rrd", "--lidar-voxel", "-1"], ["voxel"]),
        (["replay", "d", "--scene", "0", "--out", "x.rrd", "--colour", "height"], ["--colour"]),
    ],
)
def test_bad_input_exits_2_naming_the_field(
    argv: list[str], words: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert scenegym_cli.main(argv) == 2
    captured = capsys.readouterr()
    err = plain(captured.err)
    assert all(w in err for w in words), err
    assert "Traceback" not in err and not captured.out


def test_post_init_value_error_is_one_message(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Whether tyro reports a ``__post_init__`` ValueError itself (1.x) or lets it through (older),
    the command ends with exit code 2 and one line naming the field."""
    import tyro

    def cli(*args: object, **kwargs: object) -> None:
        raise ValueError("seeds must be >= 1, got 0")

    monkeypatch.setattr(tyro, "cli", cli)

    @cli_support.returns_exit_code
    def main(argv: list[str] | None = None) -> int:
        cli_support.parse(InfoArgs, argv, prog="scenegym info")
        return 0

    assert main(["d"]) == 2
    assert capsys.readouterr().err == "scenegym info: error: seeds must be >= 1, got 0\n"


def test_console_entry_bad_input(tmp_path) -> None:
    """The real entry point: exit code 2, a message, no traceback; importing the scenegym command
    modules does not import tyro (it is imported when a command parses)."""
    code = (
        "import sys, scenegym.cli, scenegym.dataset.cli, scenegym.viz.cli\n"
        "assert 'tyro' not in sys.modules, 'tyro imported eagerly'\n"
        "sys.exit(scenegym.cli.main(sys.argv[1:]))\n"
    )
    argv = ["generate", "--scenario", "urban", "--scenes", "1", "--seed", "0"]
    argv += ["--out", str(tmp_path / "d"), "--backend", "foo"]
    proc = subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and "backend" in plain(proc.stderr)
    assert not (tmp_path / "d").exists()
