#!/usr/bin/env bash
# Pictures of the replays for the README: docs/replay_scene.png and docs/replay_predictions.png.
#
# Generates a small urban dataset, writes a scene replay (`scenegym replay --bev`) and a prediction
# replay (a 20-step tiny model, `agents evaluate --rrd`), and renders each with the Rerun viewer
# (`rerun FILE --screenshot-to PNG --window-size WxH`) under Xvfb with Mesa's software Vulkan
# (lavapipe). The Debian packages it needs are installed when missing and running as root.
#
#   bash scripts/screenshots.sh            # env: SIZE=1600x1000 SEED=0 KEEP=1 (keep the work dir)
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)
SIZE=${SIZE:-1600x1000}
SEED=${SEED:-0}
PY=.venv/bin/python
RERUN=.venv/bin/rerun
[ -x "$PY" ] || bash scripts/setup.sh
[ -x "$RERUN" ] || { echo "screenshots: $RERUN not found (rerun-sdk; run scripts/setup.sh)" >&2; exit 1; }

# Xvfb (xvfb-run), xauth, the Vulkan loader and Mesa's Vulkan drivers (lavapipe), as in setup.sh.
missing=()
command -v xvfb-run >/dev/null 2>&1 || missing+=(xvfb)
command -v xauth >/dev/null 2>&1 || missing+=(xauth)
libs=$(ldconfig -p 2>/dev/null || true) # (not piped into grep -q: pipefail and SIGPIPE)
[[ $libs == *libvulkan.so.1* ]] || missing+=(libvulkan1)
ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 || missing+=(mesa-vulkan-drivers)
if [ ${#missing[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "screenshots: installing ${missing[*]} ..."
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    echo "screenshots: missing Debian packages: ${missing[*]}; install them (as root: apt-get install ${missing[*]})" >&2
    exit 1
  fi
fi

work=$(mktemp -d "${TMPDIR:-/tmp}/scenegym-shots.XXXXXX")
if [ -z "${KEEP:-}" ]; then trap 'rm -rf "$work"' EXIT; else echo "screenshots: work dir $work"; fi
mkdir -p docs

echo "screenshots: dataset and replays ..."
"$PY" -m scenegym.cli generate --scenario urban --scenes 2 --seed "$SEED" --out "$work/ds" --duration 6 --quiet
"$PY" -m scenegym.cli replay "$work/ds" --scene 0 --out "$work/scene.rrd" --bev --quiet
tiny=(--model.widths 8 12 16 --model.fpn-channels 12 --model.traj-hidden 32 --model.roi-samples 4 4)
"$PY" -m agents.cli train --data "$work/ds" --out "$work/run" --split all --steps 20 --seed "$SEED" "${tiny[@]}" > "$work/train.log" 2>&1 ||
  { tail -n 30 "$work/train.log" >&2; exit 1; }
"$PY" -m agents.cli evaluate --ckpt "$work/run" --data "$work/ds" --split all --rrd "$work/predictions.rrd" --rrd-frames 40 > "$work/evaluate.log" 2>&1 ||
  { tail -n 30 "$work/evaluate.log" >&2; exit 1; }

# One viewer per file: --new (a free port, never an already running viewer), its own X server.
render() { # render FILE.rrd OUT.png
  local t0 log="$work/$(basename "$2" .png).log" raw="$work/$(basename "$2" .png).raw.png"
  t0=$(date +%s)
  # RUST_LOG=error: no warning toasts (software rasterizer, container) over the picture. The X
  # screen is small (the window need not fit: the viewer renders offscreen) so that the pointer, at
  # its centre, rests on the empty top bar and not on an object whose tooltip would show.
  if ! RUST_LOG=error timeout 300 xvfb-run -a -s "-screen 0 800x48x24" "$RERUN" "$1" --new --screenshot-to "$raw" --window-size "$SIZE" > "$log" 2>&1 ||
    [ ! -s "$raw" ]; then
    tail -n 30 "$log" >&2
    echo "screenshots: rendering $1 failed (log above)" >&2
    exit 1
  fi
  # The viewer saves at twice the window size: scale back to SIZE, 256 colours (PIL comes with
  # matplotlib): a few hundred kB.
  "$PY" - "$raw" "$2" "$SIZE" <<'EOF'
import sys
from PIL import Image
src, dst, size = sys.argv[1], sys.argv[2], tuple(int(v) for v in sys.argv[3].split("x"))
img = Image.open(src).convert("RGB")
if img.size != size:
    img = img.resize(size, Image.LANCZOS)
img = img.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
img.save(dst, optimize=True)
EOF
  echo "screenshots: $2 ($(( $(du -k "$2" | cut -f1) )) kB) in $(( $(date +%s) - t0 )) s"
}
render "$work/scene.rrd" docs/replay_scene.png
render "$work/predictions.rrd" docs/replay_predictions.png
echo "screenshots: done in $(( $(date +%s) - start )) s"
