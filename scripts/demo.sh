#!/usr/bin/env bash
# Set up (if needed) and run the main job on the embedded default: generate a dataset, train
# vanilla and ellipse-loss models, evaluate, print the comparison and the .rrd replay paths.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python examples/pipeline.py "$@"
