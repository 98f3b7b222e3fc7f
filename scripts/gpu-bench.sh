#!/usr/bin/env bash
# One command for a machine with a real GPU: runs granterra's benchmarks and the paper's scenes
# at full size from an already built x86-64 binary and writes the results into $OUT.
#
#   OUT=/tmp/results scripts/gpu-bench.sh [path/to/granterra]
#
# The binary defaults to target/release/granterra. Nothing is built here. What comes back fits
# a device machine's limits (at most 8 files): each benchmark's JSON as $OUT/<name>.json, the
# GPU's name in $OUT/gpu.csv, the world runs' key figures in $OUT/worlds.txt, and everything
# else (logs, each run's summary.json, metrics.csv, events.jsonl and plots, no particles or
# heightfields) in $OUT/results.tar.gz. A failing step is recorded and the others still run;
# the script exits non-zero if any failed.
#
# GPU_BENCH_QUICK=1 runs every step at a tiny size (a check of the script itself on any
# machine, e.g. with lavapipe); its figures mean nothing.
set -uo pipefail
BIN="${1:-${GRANTERRA_BIN:-target/release/granterra}}"
OUT="${OUT:?set OUT to the folder that receives the results}"
QUICK="${GPU_BENCH_QUICK:-0}"
mkdir -p "$OUT"
if [ ! -x "$BIN" ]; then
  echo "error: $BIN: no granterra binary (build it with cargo build --release first)" >&2
  exit 1
fi
SCENES="$(cd "$(dirname "$0")/../scenes" && pwd)"
WORK="$(mktemp -d)"
failed=0
q() { if [ "$QUICK" = 1 ]; then echo "$2"; else echo "$1"; fi; }
bench() {
  local name="$1"; shift
  echo "== $name: $*" >&2
  if "$BIN" "$@" --json >"$OUT/$name.json" 2>"$WORK/$name.log"; then
    echo "   ok -> $OUT/$name.json" >&2
  else
    echo "   FAILED (see $name.log in results.tar.gz)" >&2
    failed=1
  fi
}
# A world run: its output folder in $WORK, its printed summary line in worlds.txt.
world() {
  local name="$1"; shift
  echo "== $name: $*" >&2
  if "$BIN" "$@" --out "$WORK/$name" >"$WORK/$name.log" 2>&1; then
    echo "$name: $(tail -n 1 "$WORK/$name.log")" >>"$OUT/worlds.txt"
    echo "   ok -> $name/" >&2
  else
    echo "$name: FAILED: $(tail -n 1 "$WORK/$name.log")" >>"$OUT/worlds.txt"
    echo "   FAILED (see $name.log in results.tar.gz)" >&2
    failed=1
  fi
  rm -f "$WORK/$name"/*.npy "$WORK/$name"/*.ply
}
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv >"$OUT/gpu.csv" 2>&1
: >"$OUT/worlds.txt"

# Paper Table 1: ten terrains, 1920x1080, five runs each, with and without shadows.
bench clipmap bench clipmap --runs "$(q 5 1)" --frames "$(q 200 2)"
# DEM on the GPU at 100k, 462k (the paper's scenario 1: 115,502 granules) and 2M particles;
# a granule is 4 particles. Settling is not timed.
bench dem-gpu-100k bench dem --backend gpu --granules "$(q 25000 500)" --steps "$(q 2000 5)"
bench dem-gpu-462k bench dem --backend gpu --granules "$(q 115502 500)" --steps "$(q 1000 5)"
bench dem-gpu-2m bench dem --backend gpu --granules "$(q 500000 500)" --steps "$(q 500 5)"
# The CPU stepper on the same machine, 100k particles, for the ratio.
bench dem-cpu-100k bench dem --backend cpu --granules "$(q 25000 500)" --steps "$(q 100 5)"

# The laboratory scene end to end on the GPU backend (3 s of a collapsing sand cylinder, no
# rendering).
world lab-cylinder-gpu run "$SCENES/lab-cylinder.toml" --backend gpu --no-render \
  --seconds "$(q 3 0.1)"
# The paper's scenes and the demo at full size on the GPU backend, rendered headless at
# 1280 x 720 and paced to 20 ms frames (issue 6: the paced stutter ratio, frame rate and the
# patches' frames kept under the step budget). paper-3-ten-at-once drops the ten objects a
# second apart: all ten sims active at once (target 60 fps on an H100).
SHRINK="$(q 1 0.002)"
paced=(--backend gpu --headless --width 1280 --height 720 --frames-every 10000 --realtime
  --shrink "$SHRINK")
world paper1 run "$SCENES/paper-1-stress.toml" "${paced[@]}" --seconds "$(q 16 0.5)"
world paper2 run "$SCENES/paper-2-three-scales.toml" "${paced[@]}" --seconds "$(q 12 0.5)"
world paper3-at-once run "$SCENES/paper-3-ten-at-once.toml" "${paced[@]}" --seconds "$(q 30 0.5)"
world demo demo "${paced[@]}" --seconds "$(q 40 0.5)"

tar czf "$OUT/results.tar.gz" -C "$WORK" . && rm -rf "$WORK"
exit $failed
