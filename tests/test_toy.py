"""The toy experiment of the paper's Figure 3, on a coarse grid with fewer steps."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "examples" / "toy_ellipse.py"


@pytest.fixture(scope="module")
def toy():
    spec = importlib.util.spec_from_file_location("toy_ellipse", _PATH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["toy_ellipse"] = module
    spec.loader.exec_module(module)
    return module


def test_truncated_touches_untruncated_keeps_pushing(toy):
    args = toy.ToyArgs(steps=300, lr=4.0, cell=0.2, half_extent=8.0)
    trunc = toy.run_toy(args, 1.0, progress=False)
    free = toy.run_toy(args, None, progress=False)
    assert trunc["gap_initial"] < -1.0  # starts well across the boundary
    # Truncated: ends with its unit ellipse touching the line (to a cell), loss exactly 0.
    assert abs(trunc["gap_final"]) <= args.cell
    assert trunc["loss"][-1] == 0.0
    # Heading turned toward the line's direction, by both variants.
    assert trunc["heading_to_line_deg_final"] < trunc["heading_to_line_deg_initial"] - 20
    assert free["heading_to_line_deg_final"] < free["heading_to_line_deg_initial"] - 20
    # Untruncated: pushed clearly further away and still being pushed at the end.
    assert free["gap_final"] > trunc["gap_final"] + 1.0
    assert free["final"][0] < trunc["final"][0] - 1.0
    assert 0 < free["loss"][-1] < free["loss"][len(free["loss"]) // 2]


def test_main_writes_json_and_png(toy, tmp_path):
    args = toy.ToyArgs(out=tmp_path, steps=20, cell=0.4)
    toy.main(args)
    data = json.loads((tmp_path / "toy.json").read_text())
    assert [r["truncation"] for r in data["runs"]] == [1.0, None]
    assert len(data["runs"][0]["loss"]) == 20 and len(data["runs"][0]["final"]) == 3
    png = (tmp_path / "toy.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(tmp_path.glob(".*.tmp"))


def test_bad_args(toy):
    with pytest.raises(ValueError, match="boundary_x"):
        toy.ToyArgs(boundary_x=100.0)
    with pytest.raises(ValueError, match="steps"):
        toy.ToyArgs(steps=0)
