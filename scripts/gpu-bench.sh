#!/usr/bin/env bash
# One command for a machine with a real GPU: runs granterra's benchmarks from an already built
# x86-64 binary and writes their JSON into the folder named by $OUT.
#
#   OUT=/tmp/results scripts/gpu-bench.sh [path/to/granterra]
#
# The binary defaults to target/release/granterra. Nothing is built here. Each benchmark's JSON
# goes to $OUT/<name>.json and its stderr to $OUT/<name>.log; a failing benchmark is recorded
# and the others still run; the script exits non-zero if any failed.
set -uo pipefail
BIN="${1:-${GRANTERRA_BIN:-target/release/granterra}}"
OUT="${OUT:?set OUT to the folder that receives the JSON results}"
mkdir -p "$OUT"
if [ ! -x "$BIN" ]; then
  echo "error: $BIN: no granterra binary (build it with cargo build --release first)" >&2
  exit 1
fi
failed=0
run() {
  local name="$1"; shift
  echo "== $name: $*" >&2
  if "$BIN" "$@" --json >"$OUT/$name.json" 2>"$OUT/$name.log"; then
    echo "   ok -> $OUT/$name.json" >&2
  else
    echo "   FAILED (see $OUT/$name.log)" >&2
    failed=1
  fi
}
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv >"$OUT/gpu.csv" 2>&1

# Paper Table 1: ten terrains, 1920x1080, five runs each, with and without shadows.
run clipmap bench clipmap --runs 5
# DEM on the GPU at 100k, 462k (the paper's scenario 1: 115,502 granules) and 2M particles;
# a granule is 4 particles. Settling is not timed.
run dem-gpu-100k bench dem --backend gpu --granules 25000 --steps 2000
run dem-gpu-462k bench dem --backend gpu --granules 115502 --steps 1000
run dem-gpu-2m bench dem --backend gpu --granules 500000 --steps 500
# The CPU stepper on the same machine, 100k particles, for the ratio.
run dem-cpu-100k bench dem --backend cpu --granules 25000 --steps 100
# The laboratory scene end to end on the GPU backend (3 s of a collapsing sand cylinder, no
# rendering): summary.json (adapter, frame times), metrics.csv, events.jsonl, particles_0.ply.
LAB="$(dirname "$0")/../scenes/lab-cylinder.toml"
echo "== lab-cylinder-gpu: run $LAB --backend gpu --no-render" >&2
if "$BIN" run "$LAB" --backend gpu --no-render --out "$OUT/lab-cylinder-gpu" \
    >"$OUT/lab-cylinder-gpu.log" 2>&1; then
  echo "   ok -> $OUT/lab-cylinder-gpu/" >&2
else
  echo "   FAILED (see $OUT/lab-cylinder-gpu.log)" >&2
  failed=1
fi
exit $failed
