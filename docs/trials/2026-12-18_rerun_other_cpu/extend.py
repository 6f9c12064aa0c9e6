"""Train (or reuse) the seed-0 ellipse models (truncation 1) of a comparison at more lambdas,
each evaluated on the comparison's own validation split, as its selection's extension would.

Usage: python extend.py DATA TEST_DATA RUNS LAMBDA [LAMBDA ...]
(the comparison's --data, --test-data and --work; the defaults of ``agents compare`` otherwise.)
"""

from __future__ import annotations

import sys

from agents.compare import CompareConfig, _Runner


def main(data: str, test_data: str, work: str, lams: list[float]) -> None:
    runner = _Runner(CompareConfig(data=data, test_data=test_data, work=work))
    for lam in lams:
        r = runner.run("ellipse", "1", lam, 0, "val")
        print(f"lambda {lam:g}: val l2 Avg {r['l2_avg']:.4f}, BoxORFP Avg {r['box_orfp_avg']:.4%}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3], [float(x) for x in sys.argv[4:]])
