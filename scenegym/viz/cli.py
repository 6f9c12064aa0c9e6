"""``scenegym replay DIR --scene I --out FILE.rrd``: a Rerun recording of a stored scene."""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Annotated, Literal

from scenegym import cli_support
from scenegym.dataset import open_dataset
from scenegym.scene import Scene
from scenegym.viz.points import DEFAULT_LIDAR_VOXEL
from scenegym.viz.recording import default_blueprint, new_recording, scene_plots
from scenegym.viz.scene import log_scene

__all__ = ["ReplayArgs", "ReplayError", "load_stored_scene", "replay_main", "replay_scene_to_rrd"]


class ReplayError(Exception):
    """A dataset directory or scene that cannot be replayed; the message names the problem."""


def replay_scene_to_rrd(
    scene: Scene,
    out_path: str | os.PathLike[str],
    *,
    app_id: str = "scenegym-replay",
    recording_id: str | None = None,
    with_lidar: bool = True,
    lidar_voxel: float | None = DEFAULT_LIDAR_VOXEL,
    color_by: str = "height",
    with_bev: bool = True,
    bev_every: int = 2,
    progress: bool = False,
) -> Path:
    """Write a whole scene to ``out_path`` (atomically: a temporary file, then a rename).

    Args:
        scene: the scene.
        out_path: the ``.rrd`` file to write.
        app_id: the Rerun application id.
        recording_id: recording id; ``"<scenario>-<seed>"`` if None.
        with_lidar: log the LiDAR sweeps.
        lidar_voxel: LiDAR thinning voxel [m]; None or 0 keeps every return.
        color_by: LiDAR colouring, ``"height"`` or ``"intensity"``.
        with_bev: also log the BEV tensors (the model's inputs, ``bev/*``); a scene without
            LiDAR has none.
        bev_every: log the BEV of every this many frames (2: at 5 Hz, which keeps a 20 s replay
            under 2 s to write).
        progress: show a tqdm progress bar.

    Returns:
        The path written.
    """
    rid = recording_id or f"{scene.scenario}-{scene.seed}"
    bev = with_bev and scene.lidar_source is not None
    blueprint = default_blueprint(focus=scene.ego_pose(0), plots=scene_plots(with_lidar), bev=bev)
    rec = new_recording(app_id, out_path, recording_id=rid, blueprint=blueprint)
    try:
        rec.send_recording_name(f"{scene.scenario} seed {scene.seed} ({scene.preset})")
        log_scene(
            rec,
            scene,
            with_lidar=with_lidar,
            color_by=color_by,
            lidar_voxel=lidar_voxel,
            with_bev=bev,
            bev_every=bev_every,
            progress=progress,
        )
    except BaseException:
        rec.abort()
        raise
    return rec.close()


def load_stored_scene(directory: str | os.PathLike[str], index: int) -> Scene:
    """Read scene ``index`` of the dataset in ``directory`` (``scenegym.dataset.open_dataset``).

    Raises:
        ReplayError: the directory is missing or not a (complete, intact) dataset, or it holds no
            such scene; the message names the problem.
    """
    path = Path(directory)
    if not path.exists():
        raise ReplayError(f"dataset directory {str(path)!r} does not exist")
    if not path.is_dir():
        raise ReplayError(f"dataset directory {str(path)!r} is not a directory")
    try:
        dataset = open_dataset(path)
    except (OSError, ValueError) as exc:  # DatasetError, ChecksumError are ValueErrors
        raise ReplayError(f"cannot open dataset {str(path)!r}: {exc}") from exc
    n = _scene_count(dataset)
    if n is not None and not 0 <= index < n:
        raise ReplayError(
            f"scene {index} is not in dataset {str(path)!r}: it holds {n} scenes (0..{n - 1})"
        )
    try:
        return dataset.scene(index)
    except (IndexError, KeyError, ValueError) as exc:
        raise ReplayError(f"cannot read scene {index} of dataset {str(path)!r}: {exc}") from exc


def _scene_count(dataset: object) -> int | None:
    for attr in ("n_scenes", "num_scenes"):
        value = getattr(dataset, attr, None)
        if value is not None:
            return int(value() if callable(value) else value)
    ids = getattr(dataset, "scene_ids", None)
    if ids is not None:
        return len(ids() if callable(ids) else ids)
    return None


@dataclasses.dataclass(frozen=True)
class ReplayArgs:
    """Write a Rerun recording (.rrd) of a stored scene.

    Map, SDV, LiDAR, ground-truth boxes and futures, BEV inputs on the 'frame' and 'time'
    timelines.
    """

    directory: Annotated[str, cli_support.conf.Positional, cli_support.conf.arg(metavar="DIR")]
    """Dataset directory (scenegym generate --out)."""
    scene: Annotated[int, cli_support.conf.arg(metavar="I")]
    """Scene index in DIR."""
    out: Annotated[str, cli_support.conf.arg(metavar="FILE.rrd")]
    """Recording to write."""
    lidar: bool = True
    """Log the LiDAR sweeps."""
    lidar_voxel: Annotated[float, cli_support.conf.arg(metavar="M")] = DEFAULT_LIDAR_VOXEL
    """Thin each sweep to one return per voxel of M metres; 0 keeps all."""
    color_by: Literal["height", "intensity"] = "height"
    """LiDAR colouring."""
    bev: bool = True
    """Log the BEV tensors (the model's inputs) of every 2nd frame; --no-bev for a lighter file."""
    quiet: bool = False
    """No progress bar."""

    def __post_init__(self) -> None:
        if not self.out.endswith(".rrd"):
            raise ValueError(f"--out must end in .rrd, got {self.out!r}")
        if self.lidar_voxel < 0:
            raise ValueError(f"--lidar-voxel must be >= 0, got {self.lidar_voxel}")


@cli_support.returns_exit_code
def replay_main(argv: list[str] | None = None) -> int:
    """Entry point of ``scenegym replay``; returns the exit code (0 ok, 2 bad input)."""
    args = cli_support.parse(ReplayArgs, argv, prog="scenegym replay")
    try:
        cli_support.check_output_path(args.out, label="--out")
        scene = load_stored_scene(args.directory, args.scene)
    except (ReplayError, cli_support.OutputPathError) as exc:
        print(f"scenegym replay: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    out = replay_scene_to_rrd(
        scene,
        args.out,
        recording_id=f"{scene.scenario}-{scene.seed}-scene{args.scene}",
        with_lidar=args.lidar,
        lidar_voxel=args.lidar_voxel or None,
        color_by=args.color_by,
        with_bev=args.bev,
        progress=not args.quiet,
    )
    size_mb = out.stat().st_size / 1e6
    print(
        f"wrote {out} ({scene.n_frames} frames, {size_mb:.1f} MB) "
        f"in {time.perf_counter() - start:.1f} s"
    )
    return 0
