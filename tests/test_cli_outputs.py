"""Unwritable outputs fail fast: ``scenegym.cli_support.check_output_path`` and every command
(``agents train``, ``evaluate``, ``compare``, ``scenegym replay``, ``scenegym generate``). Each
command, given an output it cannot write, exits with code 2 and one line naming the path, before
any work: the work functions are replaced by ones that fail the test if they are reached.

Tests may run as root, where permission bits do not stop writes: the unwritable paths are under
an existing *file*, under ``/proc`` and under ``/sys`` (a read-only directory only when not root).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

import agents.compare
import agents.evaluate
import agents.train
import scenegym.dataset.writer
import scenegym.viz.cli
from agents.config import ModelConfig, TrainConfig
from scenegym import cli as scenegym_cli
from scenegym.cli_support import OutputPathError, check_output_path

SYSTEM_DIRS = [d for d in ("/proc", "/sys") if Path(d).is_dir()]


def _reached(what: str) -> Callable[..., None]:
    def fail(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"{what} was reached: the output should have been checked first")

    return fail


def _one_line_naming(err: str, path: Path | str) -> None:
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0], err


@pytest.fixture
def afile(tmp_path: Path) -> Path:
    f = tmp_path / "afile"
    f.write_text("not a directory\n")
    return f


def _unwritable_dirs(tmp_path: Path) -> list[Path]:
    """Directories that cannot be created: under an existing file, under /proc and /sys."""
    f = tmp_path / "blocker"
    f.write_text("x")
    return [f / "sub", *(Path(d) / "scenegym-no-such-dir" / "sub" for d in SYSTEM_DIRS)]


def test_check_output_path_accepts_what_can_be_written(tmp_path: Path) -> None:
    assert check_output_path(tmp_path / "new" / "deeper", directory=True) == (
        tmp_path / "new" / "deeper"
    )
    check_output_path(tmp_path / "new" / "file.json")
    existing = tmp_path / "exists.json"
    existing.write_text("{}")
    check_output_path(existing)  # replaced by the rename
    check_output_path(tmp_path, directory=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exists.json"]  # nothing created


def test_check_output_path_names_what_is_in_the_way(tmp_path: Path, afile: Path) -> None:
    with pytest.raises(OutputPathError, match=r"--out '.*afile/sub'.*afile' is a file"):
        check_output_path(afile / "sub", directory=True, label="--out")
    with pytest.raises(OutputPathError, match=r"afile/sub/m\.json'.*afile' is a file"):
        check_output_path(afile / "sub" / "m.json")
    with pytest.raises(OutputPathError, match="it is a file, not a directory"):
        check_output_path(afile, directory=True)
    with pytest.raises(OutputPathError, match="it is a directory"):
        check_output_path(tmp_path)
    assert issubclass(OutputPathError, ValueError)  # the commands' bad-input errors


@pytest.mark.parametrize("system", SYSTEM_DIRS)
def test_check_output_path_probes_system_directories(system: str) -> None:
    with pytest.raises(OutputPathError, match=f"cannot create files in '{system}'"):
        check_output_path(Path(system) / "scenegym-no-such-dir" / "out", directory=True)
    with pytest.raises(OutputPathError, match=system):
        check_output_path(Path(system) / "scenegym-out.json")


def test_check_output_path_read_only_directory(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("permission bits do not stop this user (root)")
        with pytest.raises(OutputPathError, match=f"cannot create files in '{ro}'"):
            check_output_path(ro / "run", directory=True)
        with pytest.raises(OutputPathError, match=str(ro)):
            check_output_path(ro / "m.json")
    finally:
        ro.chmod(0o700)


@pytest.fixture(scope="module")
def checkpoint(
    tmp_path_factory: pytest.TempPathFactory,
    synthetic_batch: Callable[..., dict[str, torch.Tensor]],
    tiny_model: ModelConfig,
) -> Path:
    """A real checkpoint of the tiny model: 2 steps on synthetic samples."""
    batch = synthetic_batch(b=2)
    samples = [{k: v[i] for k, v in batch.items()} for i in range(2)]
    out = tmp_path_factory.mktemp("outputs_run")
    cfg = TrainConfig(out=str(out), steps=2, batch_size=2, warmup=1, model=tiny_model)
    agents.train.train(cfg, dataset=samples, progress=False)
    return out / "checkpoint.pt"


def test_train_fails_fast_on_an_unwritable_out(
    tmp_path: Path,
    afile: Path,
    tiny_data: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(agents.train, "open_dataset", _reached("agents train's dataset"))
    for out in [afile, *_unwritable_dirs(tmp_path)]:
        assert agents.train.main(["--data", str(tiny_data), "--out", str(out)]) == 2, out
        _one_line_naming(capsys.readouterr().err, out)
    rrd = afile / "curves.rrd"
    args = ["--data", str(tiny_data), "--out", str(tmp_path / "run"), "--rrd", str(rrd)]
    assert agents.train.main(args) == 2
    _one_line_naming(capsys.readouterr().err, rrd)
    assert not (tmp_path / "run").exists()  # nothing created, no checkpoint


def test_train_console_entry_out_is_a_file(afile: Path, tiny_data: Path, repo_root: Path) -> None:
    """The reported case at the real entry point: ``agents train --out afile``."""
    cmd = [sys.executable, "-m", "agents.cli", "train", "--data", str(tiny_data)]
    cmd += ["--out", str(afile)]
    env = dict(os.environ, PYTHONPATH=str(repo_root))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=repo_root, timeout=300)
    assert proc.returncode == 2, proc.stderr
    _one_line_naming(proc.stderr, afile)
    assert "is a file, not a directory" in proc.stderr
    assert afile.read_text() == "not a directory\n"


def test_evaluate_fails_fast_on_an_unwritable_out(
    tmp_path: Path,
    afile: Path,
    checkpoint: Path,
    tiny_data: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    base = ["--ckpt", str(checkpoint), "--data", str(tiny_data), "--max-samples", "2"]
    # the same command with a writable --out works: the output is the only problem below
    good = tmp_path / "ok" / "metrics.json"
    assert agents.evaluate.main([*base, "--out", str(good)]) == 0
    assert good.is_file()
    capsys.readouterr()
    monkeypatch.setattr(agents.evaluate, "evaluate_model", _reached("the evaluation"))
    outs = [
        afile / "metrics.json",
        tmp_path,
        *(d / "metrics.json" for d in _unwritable_dirs(tmp_path)),
    ]
    for out in outs:
        assert agents.evaluate.main([*base, "--out", str(out)]) == 2, out
        _one_line_naming(capsys.readouterr().err, out)
    rrd = afile / "pred.rrd"
    assert agents.evaluate.main([*base, "--rrd", str(rrd)]) == 2
    _one_line_naming(capsys.readouterr().err, rrd)


def test_compare_fails_fast_on_unwritable_outputs(
    tmp_path: Path,
    afile: Path,
    tiny_data: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(agents.compare, "_Runner", _reached("agents compare's training"))
    base = ["--quick", "--seeds", "1", "--data", str(tiny_data)]
    work = tmp_path / "work"
    for out in [afile, *_unwritable_dirs(tmp_path)]:
        assert agents.compare.main([*base, "--out", str(out), "--work", str(work)]) == 2, out
        _one_line_naming(capsys.readouterr().err, out)
    (tmp_path / "docs" / "results.md").mkdir(parents=True)  # in the way of the results file
    args = [*base, "--out", str(tmp_path / "docs"), "--work", str(work)]
    assert agents.compare.main(args) == 2
    _one_line_naming(capsys.readouterr().err, tmp_path / "docs" / "results.md")
    args = [*base, "--out", str(tmp_path / "out"), "--work", str(afile / "work")]
    assert agents.compare.main(args) == 2
    _one_line_naming(capsys.readouterr().err, afile / "work")
    assert not work.exists() and not (tmp_path / "out").exists()


def test_replay_fails_fast_on_an_unwritable_out(
    tmp_path: Path,
    afile: Path,
    tiny_data: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(scenegym.viz.cli, "load_stored_scene", _reached("reading the scene"))
    folder = tmp_path / "folder.rrd"
    folder.mkdir()
    outs = [afile / "x.rrd", folder, *(d / "x.rrd" for d in _unwritable_dirs(tmp_path))]
    for out in outs:
        argv = ["replay", str(tiny_data), "--scene", "0", "--out", str(out), "--quiet"]
        assert scenegym_cli.main(argv) == 2, out
        captured = capsys.readouterr()
        _one_line_naming(captured.err, out)
        assert not captured.out


def test_generate_fails_fast_on_an_unwritable_out(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(scenegym.dataset.writer, "_run_local", _reached("generating"))
    for out in _unwritable_dirs(tmp_path):
        argv = ["generate", "--scenario", "urban", "--scenes", "1", "--seed", "0"]
        assert scenegym_cli.main([*argv, "--out", str(out), "--quiet"]) == 2, out
        captured = capsys.readouterr()
        _one_line_naming(captured.err, out)
        assert not captured.out
