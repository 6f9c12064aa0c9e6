#!/usr/bin/env bash
# The committed results with one command: generate the experiment's data (the mixed scenario:
# urban streets with curves, roundabouts, junction turns on turn lanes, parking-street merges, cars
# out of and into off-street lots and driveways, and U-turns; 40 training scenes of seed 0, the last
# 10 of them the validation split, and 60 test scenes of seed 1000: disjoint seeds), then run
# `agents compare` (Table 1 and Table 2, 3 seeds, lambda selected on validation) writing
# docs/results.md, docs/results.json and the pictures (docs/*.png), then the README's outcome
# paragraph from docs/results.json (`agents outcome`; only when OUT is docs).
#
# On 2 CPU cores: about 5 min of data, then about 85 min of comparison (from scratch on 2 cores
# of an AMD EPYC, 2026-12-18, for the committed tables: data 4 min, comparison 84 min);
# re-running reuses complete datasets and runs (DATA=, WORK=, OUT= move them).
#   bash scripts/results.sh [extra agents compare flags]
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
DATA=${DATA:-data}
WORK=${WORK:-runs/compare}
OUT=${OUT:-docs}
WORKERS=${WORKERS:-2}
start=$(date +%s)
.venv/bin/scenegym generate --scenario mixed --scenes 40 --seed 0 --out "$DATA/mixed" --workers "$WORKERS"
.venv/bin/scenegym generate --scenario mixed --scenes 60 --seed 1000 --out "$DATA/mixed_test" --workers "$WORKERS"
data_done=$(date +%s)
.venv/bin/agents compare --data "$DATA/mixed" --test-data "$DATA/mixed_test" --seeds 3 \
  --out "$OUT" --work "$WORK" "$@"
if [ "$OUT" = docs ]; then
  .venv/bin/agents outcome --results docs/results.json --readme README.md
fi
end=$(date +%s)
echo "results.sh: data $(( (data_done - start) / 60 )) min, comparison $(( (end - data_done) / 60 )) min"
