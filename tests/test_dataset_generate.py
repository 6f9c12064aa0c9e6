"""``scenegym generate`` on generated scenes: byte-identical shards whatever the workers or the
backend, kill-and-resume, idempotence, refusals, and the readers on real scenes."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from scenegym.dataset import GenerateConfig, generate_dataset, open_dataset, scene_seed, writer
from scenegym.dataset.cli import generate_main, info_main
from scenegym.dataset.manifest import MANIFEST_NAME, PLAN_NAME, dumps
from scenegym.sensors import scene_terrain

# Short scenes keep this quick: 4.0 s = 40 frames, enough for T_h + T_f + a few samples.
ARGS = ["--scenario", "urban", "--scenes", "3", "--seed", "5", "--scenes-per-shard", "1"]
ARGS += ["--duration", "4.0", "--quiet"]
CONFIG = GenerateConfig("urban", 3, 5, "cpu", 1, 4.0)


def files_of(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` by relative path."""
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "clean"
    assert generate_main([*ARGS, "--out", str(out)]) == 0
    return out


def test_clean_run_layout(clean: Path) -> None:
    names = set(files_of(clean))
    assert names == {MANIFEST_NAME} | {
        f"{kind}/shard-{k:05d}.parquet" for kind in ("frames", "maps") for k in range(3)
    }
    ds = open_dataset(clean)
    assert ds.manifest["config"] == CONFIG.to_dict()
    assert ds.manifest["scenario_config"]["name"] == "urban"
    for i in range(3):
        scene = ds.scene(i)
        assert scene.seed == scene_seed(5, i) and scene.scenario == "urban"
        assert scene.n_frames == 40


def test_stored_scene_equals_generated(clean: Path) -> None:
    from scenegym.world import generate_scene

    stored = open_dataset(clean).scene(1)
    ref = generate_scene("urban", seed=scene_seed(5, 1), preset="cpu", duration_s=4.0)
    valid = ref.valid
    np.testing.assert_array_equal(stored.valid, valid)
    np.testing.assert_array_equal(stored.boxes[valid], ref.boxes[valid])
    np.testing.assert_array_equal(stored.speeds[valid], ref.speeds[valid])
    for name in ("parked", "z", "classes", "actor_ids"):
        np.testing.assert_array_equal(getattr(stored, name), getattr(ref, name))
    assert stored.ego_index == ref.ego_index
    for frame in (0, 17, 39):
        r_s, i_s = stored.range_image(frame)
        r_r, i_r = ref.range_image(frame)
        assert np.max(np.abs(r_s - r_r)) <= 0.005 + 1e-5
        np.testing.assert_array_equal(i_s, i_r)
    assert stored.map.drivable.equals(ref.map.drivable)
    # The stored scene keeps its map's sloped terrain (the BEV measures heights from it).
    assert scene_terrain(ref) is not None and scene_terrain(stored) == scene_terrain(ref)


def test_two_workers_same_bytes(clean: Path, tmp_path: Path) -> None:
    out = tmp_path / "w2"
    assert generate_main([*ARGS, "--out", str(out), "--workers", "2"]) == 0
    assert files_of(out) == files_of(clean)


def test_complete_directory_does_nothing(clean: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = {p: p.stat().st_mtime_ns for p in clean.rglob("*")}
    assert generate_main([*ARGS, "--out", str(clean)]) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in clean.rglob("*")} == before


def test_killed_run_resumes_to_same_bytes(clean: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "scenegym.cli", "generate", *ARGS, "--out", str(out)]
    proc = subprocess.Popen(cmd, start_new_session=True)
    deadline = time.monotonic() + 120
    try:  # kill it as soon as the first shard exists (mid-run: the others are not written)
        while not list((out / "frames").glob("shard-*.parquet")):
            assert proc.poll() is None, "generate ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert not (out / MANIFEST_NAME).exists() and (out / PLAN_NAME).exists()
    with pytest.raises(ValueError, match="incomplete"):
        open_dataset(out)
    # a kill in the middle of a write leaves a temporary file; a damaged final file is redone
    (out / "maps").mkdir(exist_ok=True)
    (out / "frames" / ".shard-00002.parquet.tmp-999-1").write_bytes(b"partial")
    (out / "maps" / "shard-00002.parquet").write_bytes(b"PAR1 not a complete file")
    assert generate_main([*ARGS, "--out", str(out)]) == 0
    assert files_of(out) == files_of(clean)


def test_refusals(clean: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # other arguments on a complete directory
    other = [a if a != "4.0" else "5.0" for a in ARGS]
    assert generate_main([*other, "--out", str(clean)]) == 2
    assert "already holds a dataset generated with" in capsys.readouterr().err
    # a foreign non-empty directory
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "x.txt").write_text("mine")
    assert generate_main([*ARGS, "--out", str(tmp_path / "foreign")]) == 2
    assert "not a scenegym dataset" in capsys.readouterr().err
    # an unknown scenario fails before anything is written
    bad = ["--scenario", "mars", "--scenes", "1", "--seed", "0", "--out", str(tmp_path / "m")]
    assert generate_main(bad) == 2
    err = capsys.readouterr().err
    assert "mars" in err and "urban" in err
    assert not (tmp_path / "m").exists()
    # a complete directory whose shard went missing is not silently "complete"
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(clean, broken)
    (broken / "maps" / "shard-00001.parquet").unlink()
    assert generate_main([*ARGS, "--out", str(broken)]) == 2
    assert "maps/shard-00001.parquet" in capsys.readouterr().err
    with pytest.raises(ValueError, match="workers"):
        generate_dataset(tmp_path / "w", CONFIG, workers=0)
    with pytest.raises(ValueError, match="backend"):
        generate_dataset(tmp_path / "w", CONFIG, backend="dask")


def test_info_on_generated(clean: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert info_main([str(clean)]) == 0
    out = capsys.readouterr().out
    assert "scenes" in out and "120" in out and "car" in out


def test_ray_backend_same_bytes(clean: Path, tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = tmp_path / "ray"
        result = generate_dataset(out, CONFIG, workers=2, backend="ray", progress=False)
        assert result.status == "generated" and result.shards_written == (0, 1, 2)
        assert files_of(out) == files_of(clean)
        frames = ray.data.read_parquet(str(out / "frames")).select_columns(["scene_id", "frame"])
        rows = frames.take_all()
        assert len(rows) == 120 and sorted({r["scene_id"] for r in rows}) == [0, 1, 2]
    finally:
        ray.shutdown()


def test_training_samples_from_generated(clean: Path) -> None:
    import torch

    from scenegym.dataset import SceneDataset

    train = SceneDataset(clean, split="train", stride=2, val_fraction=0.34)
    val = SceneDataset(clean, split="val", stride=2, val_fraction=0.34)
    assert train.scenes == [0, 1] and val.scenes == [2]
    assert [f for s, f in train.index if s == 0] == [4, 6, 8]  # frames T_h-1 .. F-1-T_f
    batch = next(iter(torch.utils.data.DataLoader(train, batch_size=3)))
    assert batch["lidar"].shape == (3, 40, 200, 200) and batch["lidar"].sum() > 0
    assert batch["gt_valid"].any() and batch["drivable"].sum() > 0
    valid = batch["gt_future_valid"]
    # I* = 1 exactly where every corner of the future box lies on a drivable cell.
    from scenegym.geometry import box_corners
    from scenegym.presets import get_preset

    grid = get_preset("cpu").grid
    b, a, t = np.nonzero(valid.numpy())
    corners = box_corners(batch["gt_future"].numpy()[b, a, t].astype(np.float64))
    ci, cj, cin = grid.cell_index(corners[..., 0], corners[..., 1])
    on = (batch["drivable"].numpy()[b[:, None], ci, cj] > 0) & cin
    np.testing.assert_array_equal(batch["gt_inside"].numpy()[b, a, t], on.all(-1))
    assert 0 < on.all(-1).mean() < 1
    parked = batch["gt_parked"][:, :, None].expand_as(valid)
    if (valid & parked).any():
        assert float(batch["gt_inside"][valid & parked].mean()) < 0.5


def test_corrupted_generated_shard(clean: Path, tmp_path: Path) -> None:
    import shutil

    from scenegym.dataset import ChecksumError, SceneDataset

    root = tmp_path / "ds"
    shutil.copytree(clean, root)
    path = root / "frames" / "shard-00002.parquet"
    data = bytearray(path.read_bytes())
    data[100] ^= 1
    path.write_bytes(bytes(data))
    assert info_main([str(root)]) == 1
    with pytest.raises(ChecksumError, match="frames/shard-00002.parquet"):
        SceneDataset(root)
    from scenegym.envs import ScenePredictionEnv

    with pytest.raises(ChecksumError, match="frames/shard-00002.parquet"):
        ScenePredictionEnv(dataset=root)


def test_env_on_generated_dataset(clean: Path) -> None:
    import warnings

    import gymnasium
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("scenegym/ScenePrediction-v0", dataset=str(clean), max_detections=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    _, info = env.reset(seed=0, options={"scene": 2})
    assert info["scene_index"] == 2 and info["scene_seed"] == scene_seed(5, 2)
    env.close()


# A small custom scenario (one straight block, light traffic) for the tests that edit its file.
FAST_TOML = '# mine\n[map]\nblocks = ["straight"]\n[traffic]\ndensity = 1.0\n'


def fast_args(toml: Path, out: Path, *extra: str) -> list[str]:
    """Two one-scene shards of 3.6 s (the shortest the cpu preset allows) of ``toml``."""
    args = ["--scenario", str(toml), "--scenes", "2", "--seed", "3", "--scenes-per-shard", "1"]
    return [*args, "--duration", "3.6", "--quiet", "--out", str(out), *extra]


def one_line_error(err: str) -> str:
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    return err


def test_edited_scenario_complete_directory_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    toml, out = tmp_path / "mine.toml", tmp_path / "ds"
    toml.write_text(FAST_TOML)
    assert generate_main(fast_args(toml, out)) == 0
    before = files_of(out)
    assert json.loads(before[MANIFEST_NAME])["scenario_config"]["traffic"]["density"] == 1.0
    toml.write_text(FAST_TOML.replace("density = 1.0", "density = 3.0"))
    capsys.readouterr()
    assert generate_main(fast_args(toml, out)) == 2
    err = one_line_error(capsys.readouterr().err)
    for words in ("already holds a dataset", "traffic.density is 1.0", "3.0 now", "--out"):
        assert words in err, err
    assert "delete" in err
    assert files_of(out) == before
    # the same content written differently (a comment, spacing) is the same scenario
    toml.write_text("# edited comments only\n" + FAST_TOML.replace(" = ", "  =  "))
    assert generate_main(fast_args(toml, out)) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert files_of(out) == before


def interrupt_at(shard: int) -> Callable[..., bool]:
    """A ``write_shard`` that stops the run (as Ctrl-C would) when it reaches ``shard``."""
    real = writer.write_shard

    def write_shard(root: object, config: object, k: int, *args: object, **kw: object) -> bool:
        if k == shard:
            raise KeyboardInterrupt
        return real(root, config, k, *args, **kw)  # type: ignore[arg-type]

    return write_shard


def test_edited_scenario_partial_directory_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    toml, ref, out = tmp_path / "mine.toml", tmp_path / "ref", tmp_path / "ds"
    toml.write_text(FAST_TOML)
    assert generate_main(fast_args(toml, ref)) == 0
    with monkeypatch.context() as m:  # stopped after shard 0, like the user's killed run
        m.setattr(writer, "write_shard", interrupt_at(1))
        assert generate_main(fast_args(toml, out)) == 130
    assert "re-run the same command" in one_line_error(capsys.readouterr().err)
    plan = json.loads((out / PLAN_NAME).read_text())  # the identity is recorded from the start
    assert plan["scenario_config"]["traffic"]["density"] == 1.0
    assert plan["config"]["duration_s"] == 3.6
    assert (out / "frames" / "shard-00000.parquet").exists()
    assert not (out / "frames" / "shard-00001.parquet").exists()
    partial = files_of(out)
    toml.write_text(FAST_TOML.replace("density = 1.0", "density = 3.0"))
    assert generate_main(fast_args(toml, out)) == 2
    err = one_line_error(capsys.readouterr().err)
    for words in ("partial dataset", "traffic.density is 1.0", "3.0 now", "another --out"):
        assert words in err, err
    assert files_of(out) == partial  # scene 1 was not generated from the edited file
    toml.write_text(FAST_TOML)
    real = writer.write_shard

    def edit_then_write(*args: object, **kw: object) -> bool:
        # an edit while the run is under way changes nothing: the workers use the resolved
        # scenario, and the manifest records the content the directory was started with
        toml.write_text(FAST_TOML.replace("density = 1.0", "density = 5.0"))
        return real(*args, **kw)  # type: ignore[arg-type]

    with monkeypatch.context() as m:
        m.setattr(writer, "write_shard", edit_then_write)
        assert generate_main(fast_args(toml, out)) == 0
    assert files_of(out) == files_of(ref)


def test_refused_arguments_touch_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    toml = tmp_path / "mine.toml"
    toml.write_text(FAST_TOML)
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes('description = "caf\xe9"\n'.encode("latin-1"))
    base = {"--scenario": str(toml), "--scenes": "1", "--seed": "0", "--duration": "3.6"}
    cases: list[tuple[dict[str, str], list[str]]] = [
        ({"--duration": "1e9"}, ["duration_s (--duration)", "600"]),
        ({"--duration": "0.5"}, ["duration_s (--duration)", "at least 3.6 s", "36 frames"]),
        ({"--duration": "4.0", "--preset": "paper"}, ["at least 4.1 s", "'paper'", "41 frames"]),
        ({"--scenes": str(10**12)}, ["scenes (--scenes)", "10000000"]),
        ({"--scenes": "0"}, ["scenes (--scenes)", "[1, 10000000]"]),
        ({"--seed": "-1"}, ["seed (--seed)", ">= 0"]),
        ({"--scenes-per-shard": "0"}, ["scenes_per_shard (--scenes-per-shard)"]),
        ({"--workers": "0"}, ["workers (--workers)", "positive"]),
        ({"--scenario": str(tmp_path / "nope.toml")}, ["nope.toml", "does not exist"]),
        ({"--scenario": str(latin1)}, ["latin1.toml", "UTF-8"]),
    ]
    out = tmp_path / "ds"
    for change, words in cases:
        args = dict(base, **change)
        argv = [x for kv in args.items() for x in kv] + ["--quiet", "--out", str(out)]
        assert generate_main(argv) == 2, change
        err = one_line_error(capsys.readouterr().err)
        for w in words:
            assert w in err, (change, err)
        assert not out.exists(), change
    # A plan left by a run that wrote no shard (an older scenegym wrote it before refusing
    # --duration 1e9) does not lock the directory.
    out.mkdir()
    stale = {"format": "scenegym-dataset", "config": dict(CONFIG.to_dict(), duration_s=1e9)}
    (out / PLAN_NAME).write_bytes(dumps(stale))
    assert generate_main(fast_args(toml, out)) == 0
    assert (out / MANIFEST_NAME).exists() and not (out / PLAN_NAME).exists()


def test_unusable_out_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    toml = tmp_path / "mine.toml"
    toml.write_text(FAST_TOML)
    (tmp_path / "afile").write_text("x")
    assert generate_main(fast_args(toml, tmp_path / "afile" / "sub")) == 2
    err = one_line_error(capsys.readouterr().err)
    assert "afile/sub" in err and "is a file, not a directory" in err
    assert generate_main(fast_args(toml, tmp_path / "afile")) == 2
    assert "it is a file, not a directory" in one_line_error(capsys.readouterr().err)
    if Path("/sys/kernel").is_dir():  # sysfs refuses mkdir, even to root
        assert generate_main(fast_args(toml, Path("/sys/scenegym-test/x"))) == 2
        err = one_line_error(capsys.readouterr().err)
        assert "/sys/scenegym-test/x" in err and "cannot create files in" in err
    if os.geteuid() != 0:  # root writes into read-only directories
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        assert generate_main(fast_args(toml, locked / "ds")) == 2
        assert "locked/ds" in one_line_error(capsys.readouterr().err)


def test_large_count_starts_at_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    toml = tmp_path / "mine.toml"
    toml.write_text(FAST_TOML)
    config = GenerateConfig(str(toml), 10**7, 0, "cpu", 8, 3.6)
    monkeypatch.setattr(writer, "write_shard", interrupt_at(0))
    # No look at 1.25 M shards' files: one listing per folder, no shard opened or stat'ed.
    checked: list[object] = []
    listed: list[object] = []
    real_complete, real_listdir = writer._shard_complete, writer.os.listdir

    def complete(*paths: Path) -> bool:
        checked.append(paths)
        return real_complete(*paths)

    def listdir(path: object) -> list[str]:
        listed.append(path)
        return real_listdir(path)  # type: ignore[arg-type]

    monkeypatch.setattr(writer, "_shard_complete", complete)
    monkeypatch.setattr(writer.os, "listdir", listdir)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(tmp_path / "big", config, progress=True)
    assert checked == []
    assert len(listed) <= 2
    assert "0/10000000" in capsys.readouterr().err  # the bar is up before the first scene


def test_rerun_when_every_shard_is_written(clean: Path, tmp_path: Path) -> None:
    """A run killed after its last shard, before the manifest: nothing remains to generate, so
    no pool is started (it was started with 0 workers and failed), and one shard left with
    --workers 2 runs without a pool."""
    manifest = json.loads((clean / MANIFEST_NAME).read_text())
    plan = {k: manifest[k] for k in ("format", "config", "scenario_config")}
    for missing in ([], [2]):
        out = tmp_path / f"missing-{len(missing)}"
        shutil.copytree(clean, out)
        (out / MANIFEST_NAME).unlink()
        (out / PLAN_NAME).write_bytes(dumps(plan))
        for k in missing:
            (out / "frames" / f"shard-{k:05d}.parquet").unlink()
        assert generate_main([*ARGS, "--out", str(out), "--workers", "2"]) == 0
        assert files_of(out) == files_of(clean)


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (psutil if installed, else /proc)."""
    try:
        import psutil
    except ImportError:
        children: dict[int, list[int]] = {}
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    stat = (entry / "stat").read_text()
                except OSError:
                    continue
                ppid = int(stat.rsplit(")", 1)[1].split()[1])
                children.setdefault(ppid, []).append(int(entry.name))
        out, todo = [], [pid]
        while todo:
            kids = children.get(todo.pop(), [])
            out += kids
            todo += kids
        return out
    return [p.pid for p in psutil.Process(pid).children(recursive=True)]


def alive(pid: int) -> bool:
    """Running (a zombie, dead but not yet reaped by init, does not count)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads the process table in /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_killed_parent_leaves_no_workers(clean: Path, tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "scenegym.cli", "generate", *ARGS, "--out", str(out)]
    proc = subprocess.Popen([*cmd, "--workers", "2"], stderr=subprocess.PIPE, text=True)
    kids: list[int] = []
    deadline = time.monotonic() + 180
    try:  # the workers are at work once the first shard exists
        while not list((out / "frames").glob("shard-*.parquet")):
            assert proc.poll() is None, "generate ended before it could be killed"
            assert time.monotonic() < deadline
            time.sleep(0.02)
        kids = descendants(proc.pid)
        assert len(kids) >= 2  # the two workers (and multiprocessing's resource tracker)
        t0 = time.monotonic()
        os.kill(proc.pid, sig)  # the parent only, as `kill PID` or an OOM killer would
        _, err = proc.communicate(timeout=60)
        while any(alive(k) for k in kids) and time.monotonic() - t0 < 10.0:
            time.sleep(0.05)
        survivors = [k for k in kids if alive(k)]
        assert not survivors, f"{len(survivors)} of {len(kids)} children outlived the parent"
    finally:
        for k in kids:  # do not leave them behind if the test fails
            if alive(k):
                os.kill(k, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if sig == signal.SIGTERM:  # a clean exit: one line, no traceback
        assert proc.returncode == 128 + signal.SIGTERM
        lines = [ln for ln in err.splitlines() if "resource_tracker" not in ln and ln.strip()]
        assert "Traceback" not in err and any("terminated (SIGTERM)" in ln for ln in lines)
    assert not (out / MANIFEST_NAME).exists()
    assert generate_main([*ARGS, "--out", str(out), "--workers", "2"]) == 0
    assert files_of(out) == files_of(clean)


def test_sigterm_without_pool_exits_cleanly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    toml, out = tmp_path / "mine.toml", tmp_path / "ds"
    toml.write_text(FAST_TOML)
    real = writer.write_shard

    def terminated_at_shard_1(
        root: object, config: object, k: int, *a: object, **kw: object
    ) -> bool:
        if k == 1:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(root, config, k, *a, **kw)  # type: ignore[arg-type]

    previous = signal.getsignal(signal.SIGTERM)
    with monkeypatch.context() as m:
        m.setattr(writer, "write_shard", terminated_at_shard_1)
        assert generate_main(fast_args(toml, out)) == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) == previous
    assert "terminated (SIGTERM)" in one_line_error(capsys.readouterr().err)
    assert not list(out.rglob(".*.tmp-*"))  # nothing half-written
    assert not (out / MANIFEST_NAME).exists() and (out / PLAN_NAME).exists()
    assert generate_main(fast_args(toml, out)) == 0
