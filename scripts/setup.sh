#!/usr/bin/env bash
# Set-up on a fresh machine: a virtual environment in .venv with the CPU build of torch first.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
# open3d (benchmarks, dev extra) needs libusb at import time.
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    (apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null) || echo "warning: could not install libusb-1.0-0" >&2
  fi
fi
stamp=.venv/.scenegym-setup
want=$(cat pyproject.toml constraints-cpu.txt | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  # pip's output goes to a log; a failure prints its tail.
  log=.venv/setup.log
  echo "setup: installing scenegym and its dependencies into .venv (log: $log) ..."
  start=$(date +%s)
  {
    .venv/bin/python -m pip install -q --upgrade pip &&
      { .venv/bin/python -m pip install -q -c constraints-cpu.txt "torch==2.13.0" ||
        .venv/bin/python -m pip install -q --index-url https://download.pytorch.org/whl/cpu "torch>=2.3"; } &&
      .venv/bin/python -m pip install -q -c constraints-cpu.txt -e ".[dev]"
  } > "$log" 2>&1 || { tail -n 40 "$log" >&2; echo "setup: failed (full log: $log)" >&2; exit 1; }
  echo "$want" > "$stamp"
  echo "setup: done in $(( $(date +%s) - start )) s"
fi
