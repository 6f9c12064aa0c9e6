"""``scenegym replay DIR --scene I --out FILE.rrd``: a Rerun recording of a stored scene."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from scenegym.scene import Scene
from scenegym.viz.log import DEFAULT_LIDAR_VOXEL, log_scene
from scenegym.viz.recording import new_recording

__all__ = ["ReplayError", "load_stored_scene", "replay_main", "replay_scene_to_rrd"]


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
    with_bev: bool = False,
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
        with_bev: also log the BEV tensors of every frame.
        progress: show a tqdm progress bar.

    Returns:
        The path written.
    """
    rid = recording_id or f"{scene.scenario}-{scene.seed}"
    rec = new_recording(app_id, out_path, recording_id=rid)
    try:
        rec.send_recording_name(f"{scene.scenario} seed {scene.seed} ({scene.preset})")
        log_scene(
            rec,
            scene,
            with_lidar=with_lidar,
            color_by=color_by,
            lidar_voxel=lidar_voxel,
            with_bev=with_bev,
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
    from scenegym.dataset import open_dataset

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


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="scenegym replay",
        description="Write a Rerun recording (.rrd) of a stored scene: map, SDV, LiDAR, "
        "ground-truth boxes and futures on the 'frame' and 'time' timelines.",
    )
    p.add_argument("directory", metavar="DIR", help="dataset directory (scenegym generate --out)")
    p.add_argument("--scene", type=int, required=True, metavar="I", help="scene index in DIR")
    p.add_argument("--out", required=True, metavar="FILE.rrd", help="recording to write")
    p.add_argument("--no-lidar", action="store_true", help="leave the LiDAR sweeps out")
    p.add_argument(
        "--lidar-voxel",
        type=float,
        default=DEFAULT_LIDAR_VOXEL,
        metavar="M",
        help=f"thin each sweep to one return per voxel of M metres; 0 keeps all "
        f"(default {DEFAULT_LIDAR_VOXEL})",
    )
    p.add_argument(
        "--color-by", choices=("height", "intensity"), default="height", help="LiDAR colouring"
    )
    p.add_argument("--bev", action="store_true", help="also log the BEV tensors of every frame")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def replay_main(argv: list[str] | None = None) -> int:
    """Entry point of ``scenegym replay``; returns the exit code (0 ok, 2 bad input)."""
    args = _parser().parse_args(argv)
    if not args.out.endswith(".rrd"):
        print(f"scenegym replay: --out must end in .rrd, got {args.out!r}", file=sys.stderr)
        return 2
    if args.lidar_voxel < 0:
        print(
            f"scenegym replay: --lidar-voxel must be >= 0, got {args.lidar_voxel}", file=sys.stderr
        )
        return 2
    try:
        scene = load_stored_scene(args.directory, args.scene)
    except ReplayError as exc:
        print(f"scenegym replay: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    out = replay_scene_to_rrd(
        scene,
        args.out,
        recording_id=f"{scene.scenario}-{scene.seed}-scene{args.scene}",
        with_lidar=not args.no_lidar,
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
