#!/usr/bin/env bash
# Set-up on a fresh machine: a virtual environment in .venv with the CPU build of torch first.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
# Debian packages: open3d (benchmarks, dev extra) needs libusb at import time; the replay
# screenshots (scripts/screenshots.sh, tests/test_screenshots.py) need Xvfb and a Vulkan driver
# (Mesa's lavapipe renders on the CPU).
libs=$(ldconfig -p 2>/dev/null || true) # (not piped into grep -q: pipefail and SIGPIPE)
apt_missing=()
[[ $libs == *libusb-1.0* ]] || apt_missing+=(libusb-1.0-0)
command -v xvfb-run >/dev/null 2>&1 || apt_missing+=(xvfb)
command -v xauth >/dev/null 2>&1 || apt_missing+=(xauth)
[[ $libs == *libvulkan.so.1* ]] || apt_missing+=(libvulkan1)
ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 || apt_missing+=(mesa-vulkan-drivers)
if [ ${#apt_missing[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${apt_missing[@]}" >/dev/null) ||
      echo "warning: could not install ${apt_missing[*]}" >&2
  else
    echo "setup: missing Debian packages ${apt_missing[*]} (as root: apt-get install ${apt_missing[*]}); tests/test_screenshots.py fails without the display ones unless SCENEGYM_NO_DISPLAY_TESTS=1" >&2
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
