"""Shared helpers of the agents tests: a tiny generated dataset and a tiny model config."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from agents.config import ModelConfig

#: A network small enough for the tests (a few ms per step).
TINY_ARGS = [
    "--model.widths",
    "8",
    "12",
    "16",
    "--model.fpn-channels",
    "12",
    "--model.traj-hidden",
    "32",
    "--model.roi-samples",
    "4",
    "4",
]
TINY = ModelConfig(widths=(8, 12, 16), fpn_channels=12, traj_hidden=32, roi_samples=(4, 4))

REPO = Path(__file__).resolve().parents[1]


def generate_tiny(out: Path, scenes: int = 2, seed: int = 0, duration: float = 4.0) -> Path:
    """``scenegym generate`` a tiny urban dataset (idempotent: a complete directory is kept)."""
    cmd = [
        sys.executable,
        "-m",
        "scenegym.cli",
        "generate",
        "--scenario",
        "urban",
        "--scenes",
        str(scenes),
        "--seed",
        str(seed),
        "--out",
        str(out),
        "--duration",
        str(duration),
        "--scenes-per-shard",
        "2",
        "--quiet",
    ]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"scenegym generate failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return out


def cached_tiny(config) -> Path:
    """The tiny dataset in pytest's cache (generated once, shared by the agents test modules).

    A cached copy that no longer opens (say, after a schema change) is regenerated.
    """
    import shutil

    from scenegym.dataset import SceneDataset

    root = Path(config.cache.mkdir("agents-tiny-urban")) / "urban"
    try:
        SceneDataset(root, split="all")
    except Exception:
        shutil.rmtree(root, ignore_errors=True)
        generate_tiny(root)
    return root
