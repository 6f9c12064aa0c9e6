"""The main job (examples/pipeline.py) end to end, tiny: every step is a real CLI call."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_pipeline_runs_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    cmd = [sys.executable, str(ROOT / "examples" / "pipeline.py"), "--out", str(out),
           "--scenes", "3", "--duration", "5", "--pretrain-steps", "3", "--steps", "2",
           "--workers", "1"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "| BoxORFP @3s [%]" in proc.stdout and "Rerun replays" in proc.stdout
    assert "const. vel." in proc.stdout and "| DAC @3s [%]" in proc.stdout
    assert "| vanilla | pedestrian |" in proc.stdout and "| ellipse | cyclist    |" in proc.stdout
    assert (out / "runs" / "pretrain" / "checkpoint.pt").exists()
    ellipse = json.loads((out / "runs" / "ellipse" / "config.json").read_text())
    assert ellipse["init"] == str(out / "runs" / "pretrain" / "checkpoint.pt")
    assert ellipse["freeze_first_stage"] and ellipse["model"]["history_roi"]
    for name in ("scene0.rrd", "predictions_vanilla.rrd", "predictions_ellipse.rrd"):
        assert (out / name).stat().st_size > 0, name
        assert str(out / name) in proc.stdout
    for name in ("vanilla", "ellipse"):
        metrics = json.loads((out / f"eval_{name}.json").read_text())
        assert metrics["num_gt"] > 0 and 0.0 <= metrics["ap"] <= 1.0
    # A second run reuses the dataset and the finished models.
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0
    assert "agents.cli train" not in again.stdout
