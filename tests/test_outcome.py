"""The README's outcome paragraph: written from results.json, never by hand."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from agents.figures import PAPER_TABLE1
from agents.outcome import (
    OUTCOME_BEGIN,
    OUTCOME_END,
    PAPER_RATIOS,
    main,
    outcome_paragraph,
    readme_outcome,
    update_readme,
)

ROOT = Path(__file__).resolve().parents[1]


def _results() -> dict:
    return json.loads((ROOT / "docs" / "results.json").read_text())


def test_the_committed_readme_states_the_committed_results() -> None:
    """README.md's outcome block is exactly what `agents outcome` writes from docs/results.json
    (regenerate with `agents outcome` after `agents compare --out docs`)."""
    readme = (ROOT / "README.md").read_text()
    assert readme_outcome(readme) == outcome_paragraph(_results())


def test_the_paragraph_reads_its_numbers_from_the_results() -> None:
    r = _results()
    r["ratios"]["box_orfp_3s"] = {"mean": 0.4321, "ci95": [0.3012, 0.5987]}
    r["table2"]["none"]["l2_3s"]["mean"] = 7.777
    r["baselines"]["constant_velocity"]["l2_3s"] = 0.5
    r["table1"]["vanilla"]["l2_3s"]["mean"] = 0.25
    text = " ".join(outcome_paragraph(r).split())
    assert "BoxORFP@3s to 0.43x [0.30, 0.60] vanilla's" in text
    assert "/ 7.78 m at truncation 0.5 / 1 / 2 / none" in text
    assert "0.250 m against 0.500 m for constant velocity" in text
    assert "(0.50x;" in text
    assert all(len(line) <= 100 for line in outcome_paragraph(r).splitlines())


def test_the_paragraph_says_what_is_missing_or_missed() -> None:
    r = copy.deepcopy(_results())
    r["recall_reached"] = {"vanilla": [True, False], "ellipse": [True, True]}
    r["lambda"]["ellipse"] = {"value": 1.17, "how": "default (not selected): no recall"}
    del r["ratios"]["ctr_orfp_3s"]
    r["targets"] = [
        {"target": "A <= 1", "measured": "2", "met": False},
        {"target": "B", "measured": "1", "met": True},
    ]
    text = " ".join(outcome_paragraph(r).split())
    assert "3 of 4 model-seeds at 0.8 recall" in text
    assert "ellipse lambda 1.17, the default (not selected)" in text
    assert "CtrORFP@3s to n/a at" in text
    assert text.endswith("Targets met (docs/results.md): 1 of 2; not met: A <= 1.")


def test_paper_ratios_agree_with_the_papers_table() -> None:
    for key, ratio in PAPER_RATIOS.items():
        assert ratio == pytest.approx(PAPER_TABLE1["ellipse"][key] / PAPER_TABLE1["vanilla"][key])


def test_update_replaces_only_the_block(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# T\n\nbefore\n{OUTCOME_BEGIN}\nold text\n{OUTCOME_END}\nafter\n")
    assert update_readme(readme, "new\ntext")
    assert (
        readme.read_text() == f"# T\n\nbefore\n{OUTCOME_BEGIN}\nnew\ntext\n{OUTCOME_END}\nafter\n"
    )
    assert not update_readme(readme, "new\ntext")  # unchanged: not rewritten
    assert [p.name for p in tmp_path.iterdir()] == ["README.md"]  # no temporary left


def test_a_readme_without_markers_is_an_error_naming_them(tmp_path: Path, capsys) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# no block\n")
    with pytest.raises(ValueError, match="outcome block"):
        update_readme(readme, "x")
    results = tmp_path / "results.json"
    results.write_text(json.dumps(_results()))
    assert main(["--results", str(results), "--readme", str(readme)]) == 2
    assert OUTCOME_END in capsys.readouterr().err
    assert readme.read_text() == "# no block\n"
    assert main(["--results", str(tmp_path / "missing.json")]) == 2
    assert main(["--results", str(results), "--stdout"]) == 0
    assert "Outcome (3 seeds" in capsys.readouterr().out
