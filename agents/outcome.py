"""The README's outcome paragraph, written from the comparison's ``results.json``.

The README states the comparison's outcome in a few sentences with its numbers. Those numbers
are not typed by hand: :func:`outcome_paragraph` builds the paragraph from ``results.json`` and
:func:`update_readme` puts it between the README's markers (``OUTCOME_BEGIN`` ...
``OUTCOME_END``), replacing what was there; the rest of the README is left as it is.

    agents outcome --results docs/results.json --readme README.md
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from scenegym import cli_support
from scenegym.dataset.manifest import write_atomic

__all__ = [
    "OUTCOME_BEGIN",
    "OUTCOME_END",
    "PAPER_RATIOS",
    "OutcomeConfig",
    "outcome_paragraph",
    "readme_outcome",
    "update_readme",
]

OUTCOME_BEGIN = "<!-- outcome: written by `agents outcome` from docs/results.json -->"
OUTCOME_END = "<!-- /outcome -->"

#: The paper's ellipse/vanilla ratios (Cui et al. 2021, Table 1): 0.485/0.850, 0.043/0.094 and
#: 0.846/0.836 (the same as ``agents.figures.PAPER_TABLE1``; a test checks they agree).
PAPER_RATIOS: dict[str, float] = {
    "box_orfp_3s": 0.485 / 0.850,
    "ctr_orfp_3s": 0.043 / 0.094,
    "l2_3s": 0.846 / 0.836,
}

_TRUNCATIONS = ("0.5", "1", "2", "none")


def _get(tree: Mapping[str, Any], *keys: str) -> Any:
    """``tree[k0][k1]...``, or None where a key is missing or a value is None."""
    node: Any = tree
    for k in keys:
        if not isinstance(node, Mapping) or node.get(k) is None:
            return None
        node = node[k]
    return node


def _num(value: float | None, fmt: str, suffix: str = "") -> str:
    return "n/a" if value is None else f"{value:{fmt}}{suffix}"


def _ratio(results: Mapping[str, Any], metric: str, subset: str | None = None) -> str:
    """``0.58x [0.51, 0.65]`` (the 95% interval) for ellipse over vanilla (``subset``: moving, static,
    both_matched; None: every true positive)."""
    keys = ("ratios", metric) if subset is None else ("ratios_by_model", "ellipse", subset, metric)
    mean, ci = _get(results, *keys, "mean"), _get(results, *keys, "ci95")
    if mean is None:
        return "n/a"
    digits = 3 if metric.startswith("l2") else 2
    text = f"{mean:.{digits}f}x"
    if ci is not None and None not in ci:
        text += f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
    return text


def _recall(results: Mapping[str, Any]) -> str:
    reached = results.get("recall_reached") or {}
    flags = [bool(f) for per_seed in reached.values() for f in per_seed]
    if flags and all(flags):
        return "every model at 0.8 recall on every seed"
    return f"{sum(flags)} of {len(flags)} model-seeds at 0.8 recall"


def _lambda(results: Mapping[str, Any]) -> str:
    value, how = (
        _get(results, "lambda", "ellipse", "value"),
        _get(results, "lambda", "ellipse", "how"),
    )
    if value is None:
        return "ellipse lambda n/a"
    if how is not None and str(how).startswith("selected"):
        return f"ellipse lambda {value:g}, selected on validation"
    return f"ellipse lambda {value:g}, the default (not selected)"


def outcome_paragraph(results: Mapping[str, Any]) -> str:
    """The outcome in a few sentences from a ``results.json`` of ``agents compare``.

    Every number comes from ``results``: the test set, recall, lambda, the ellipse/vanilla ratios
    of BoxORFP@3s, CtrORFP@3s and l2@3s with their intervals (beside the paper's), the moving and
    static subsets, Table 2, vanilla against the constant-velocity baseline, and which of the
    tables' targets are met. A figure that
    ``results`` lacks reads ``n/a``. Returns markdown, lines of at most 100 characters.
    """
    test = results.get("test") or {}
    head = (
        f"**Outcome ({results.get('seeds', 'n/a')} seeds; {test.get('scenes', 'n/a')} held-out "
        f"test scenes of the `{test.get('scenario', 'n/a')}` scenario, "
        f"{test.get('samples', 'n/a')} samples; {_recall(results)}; {_lambda(results)}; "
        "95% paired-bootstrap intervals over test scenes in brackets):**"
    )
    paper = (
        f"{PAPER_RATIOS['box_orfp_3s']:.2f}x, {PAPER_RATIOS['ctr_orfp_3s']:.2f}x, "
        f"{PAPER_RATIOS['l2_3s']:.3f}x"
    )
    static_l2 = _get(results, "ratios_by_model", "ellipse", "static", "l2_3s", "mean")
    first = (
        "the ellipse loss at the paper's truncation (unit Mahalanobis distance) brings "
        f"BoxORFP@3s to {_ratio(results, 'box_orfp_3s')} vanilla's and CtrORFP@3s to "
        f"{_ratio(results, 'ctr_orfp_3s')} at l2@3s {_ratio(results, 'l2_3s')} (the paper: "
        f"{paper}); BoxORFP@3s is {_ratio(results, 'box_orfp_3s', 'moving')} on moving actors "
        f"and {_ratio(results, 'box_orfp_3s', 'static')} on static ones (their l2@3s "
        f"{_num(static_l2, '.3f', 'x')})."
    )
    box = [_get(results, "table2", t, "box_orfp_3s", "mean") for t in _TRUNCATIONS]
    l2 = [_get(results, "table2", t, "l2_3s", "mean") for t in _TRUNCATIONS]
    table2 = (
        "Table 2's BoxORFP@3s is "
        + " / ".join(_num(None if b is None else 100 * b, ".2f") for b in box)
        + "% for l2@3s "
        + " / ".join(_num(v, ".2f") for v in l2)
        + " m at truncation "
        + " / ".join(_TRUNCATIONS)
        + "."
    )
    van = _get(results, "table1", "vanilla", "l2_3s", "mean")
    cv = _get(results, "baselines", "constant_velocity", "l2_3s")
    cv_det = _get(results, "baselines", "constant_velocity_from_detection", "l2_3s")
    ap = _get(results, "table1", "vanilla", "ap", "mean")
    times = "n/a" if van is None or not cv else f"{van / cv:.2f}x"
    baseline = (
        f"Vanilla's l2@3s is {_num(van, '.3f', ' m')} against {_num(cv, '.3f', ' m')} for "
        f"constant velocity from the true track on the same actors ({times}; the true velocity "
        f"rolled out from its own detected boxes scores {_num(cv_det, '.3f', ' m')}), at AP "
        f"{_num(None if ap is None else 100 * ap, '.1f', '%')}."
    )
    return _wrap(" ".join([head, first, table2, baseline, _targets(results)]).strip())


def _targets(results: Mapping[str, Any]) -> str:
    """``Targets met: 4 of 6; not met: A; B.`` from ``results["targets"]`` ("" when absent)."""
    rows = [r for r in results.get("targets") or [] if isinstance(r, Mapping)]
    if not rows:
        return ""
    missed = [str(r.get("target")) for r in rows if not r.get("met")]
    text = f"Targets met (docs/results.md): {len(rows) - len(missed)} of {len(rows)}"
    return text + (f"; not met: {'; '.join(missed)}." if missed else ".")


def _wrap(text: str, width: int = 100) -> str:
    lines: list[str] = []
    line = ""
    for word in text.split(" "):
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}" if line else word
    lines.append(line)
    return "\n".join(lines)


def readme_outcome(readme: str) -> str:
    """The paragraph between a README text's markers (stripped); ValueError without them."""
    start, end = readme.find(OUTCOME_BEGIN), readme.find(OUTCOME_END)
    if start < 0 or end < start:
        raise ValueError(
            f"the README has no outcome block: it needs a line {OUTCOME_BEGIN!r} and, after it, "
            f"a line {OUTCOME_END!r}"
        )
    return readme[start + len(OUTCOME_BEGIN) : end].strip()


def update_readme(path: str | os.PathLike[str], paragraph: str) -> bool:
    """Replace the outcome block of the README at ``path`` by ``paragraph`` (written to a
    temporary name, then renamed). Returns whether the file changed; ValueError (naming the
    markers) when the README has none."""
    p = Path(path)
    text = p.read_text()
    old = readme_outcome(text)
    if old == paragraph.strip():
        return False
    start = text.find(OUTCOME_BEGIN) + len(OUTCOME_BEGIN)
    end = text.find(OUTCOME_END)
    write_atomic(p, (text[:start] + "\n" + paragraph.strip() + "\n" + text[end:]).encode())
    return True


@dataclasses.dataclass
class OutcomeConfig:
    """Write the README's outcome paragraph from the comparison's ``results.json``."""

    results: str = "docs/results.json"
    """The ``results.json`` written by ``agents compare``."""
    readme: str = "README.md"
    """The README whose outcome block is replaced."""
    stdout: bool = False
    """Print the paragraph instead of writing the README."""


@cli_support.returns_exit_code
def main(argv: list[str] | None = None) -> int:
    """``agents outcome``: 0 on success, 2 on bad input."""
    cfg = cli_support.parse(
        OutcomeConfig, list(sys.argv[1:] if argv is None else argv), prog="agents outcome",
        description=(__doc__ or "").split("\n\n")[0],
    )  # fmt: skip
    path = Path(cfg.results)
    if not path.is_file():
        print(f"agents outcome: error: --results {cfg.results} is not a file", file=sys.stderr)
        return 2
    paragraph = outcome_paragraph(json.loads(path.read_text()))
    if cfg.stdout:
        print(paragraph)
        return 0
    try:
        changed = update_readme(cfg.readme, paragraph)
    except (OSError, ValueError) as e:
        print(f"agents outcome: error: --readme {cfg.readme}: {e}", file=sys.stderr)
        return 2
    print(f"{'updated' if changed else 'unchanged'}: the outcome paragraph of {cfg.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
