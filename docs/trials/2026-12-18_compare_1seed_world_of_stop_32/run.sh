#!/usr/bin/env bash
set -euo pipefail
cd /work/main
start=$(date +%s)
.venv/bin/scenegym generate --scenario mixed --scenes 40 --seed 0 --out /work/data9/mixed --workers 2
.venv/bin/scenegym generate --scenario mixed --scenes 60 --seed 1000 --out /work/data9/mixed_test --workers 2
data_done=$(date +%s)
.venv/bin/agents compare --data /work/data9/mixed --test-data /work/data9/mixed_test --seeds 1 \
  --out /work/exp/s32/trial/out --work /work/exp/s32/trial/runs
end=$(date +%s)
echo "trial: data $(( (data_done - start) / 60 )) min, comparison $(( (end - data_done) / 60 )) min"
