#!/usr/bin/env bash
# The soak: scenes/soak.toml (the demo's loop of drops, patches and reverts) on the CPU
# backend, shrunk, without rendering, for DURATION seconds of wall time; then stopped with
# SIGINT (the run writes its files whole) and checked:
#   - at least 100 patch cycles (reverts), no fault, no lost contact history;
#   - resident memory flat after the warm-up: the least-squares slope of RSS over wall time
#     after WARMUP_S under 1 MB per 10 minutes (the live heap's slope is reported beside it);
#   - the terrain's sand conserved: the splices' volume after against before (every
#     `patch_spliced` event) within 1 % over all cycles.
# Writes $OUT/soak.json and prints it; exits 1 if a check fails.
#
# Usage: scripts/soak.sh [DURATION_S]   (default 3600)
# Environment: SHRINK (0.1), OUT (out/soak), WARMUP_S (600), GRANTERRA (the binary;
# target/release/granterra, built when missing), SECONDS_SIM (simulated seconds at most: the
# scene's drops end at 1,632 s).
set -euo pipefail
cd "$(dirname "$0")/.."

DURATION_S="${1:-3600}"
SHRINK="${SHRINK:-0.1}"
OUT="${OUT:-out/soak}"
WARMUP_S="${WARMUP_S:-600}"
SECONDS_SIM="${SECONDS_SIM:-1650}"
BIN="${GRANTERRA:-target/release/granterra}"

if [ ! -x "$BIN" ]; then
  cargo build --release --locked -p granterra-cli
fi

# One rayon thread: the soak measures memory and conservation, not speed.
export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
"$BIN" run scenes/soak.toml --backend cpu --shrink "$SHRINK" --no-render \
  --seconds "$SECONDS_SIM" --out "$OUT" --force &
pid=$!
( sleep "$DURATION_S"; kill -INT "$pid" 2>/dev/null || true ) &
watcher=$!
rc=0
wait "$pid" || rc=$?
kill "$watcher" 2>/dev/null || true
# 0: the run reached its simulated end; 130: stopped at the wall-time limit.
if [ "$rc" -ne 0 ] && [ "$rc" -ne 130 ]; then
  echo "soak: the run failed (exit $rc)" >&2
  exit 1
fi

python3 - "$OUT" "$WARMUP_S" <<'EOF'
import csv, json, sys

out, warmup_s = sys.argv[1], float(sys.argv[2])
wall, rss, heap = [], [], []
t = 0.0
overflow = 0
with open(f"{out}/metrics.csv") as f:
    for row in csv.DictReader(f):
        t += float(row["interval_ms"]) / 1000.0
        wall.append(t)
        rss.append(int(row["rss_bytes"]))
        heap.append(int(row["heap_bytes"]))
        overflow += int(row["history_overflow"])
events = [json.loads(line) for line in open(f"{out}/events.jsonl")]
reverted = sum(1 for e in events
               if e["kind"] == "patch_transition" and e.get("reason") == "reverted")
faults = [e for e in events if e.get("reason") == "fault"]
spliced = [e for e in events if e["kind"] == "patch_spliced"]
before = sum(e["volume_before_m3"] for e in spliced)
after = sum(e["volume_after_m3"] for e in spliced)
worst_cycle = max((abs(e["volume_after_m3"] / e["volume_before_m3"] - 1.0)
                   for e in spliced if e["volume_before_m3"] > 0), default=0.0)

# After the warm-up: least-squares slope in MB (10^6 bytes) per 10 minutes.
def slope_after(values):
    pts = [(w, r) for w, r in zip(wall, values) if w >= warmup_s]
    if len(pts) < 2:
        return None
    n = len(pts)
    mw = sum(w for w, _ in pts) / n
    mr = sum(r for _, r in pts) / n
    sww = sum((w - mw) ** 2 for w, _ in pts)
    swr = sum((w - mw) * (r - mr) for w, r in pts)
    return swr / sww * 600.0 / 1e6 if sww > 0 else 0.0
slope = slope_after(rss)
heap_slope = slope_after(heap)
after_warm = [r for w, r in zip(wall, rss) if w >= warmup_s]
heap_after = [h for w, h in zip(wall, heap) if w >= warmup_s]
summary = json.load(open(f"{out}/summary.json"))
report = {
    "wall_s": round(wall[-1] if wall else 0.0, 1),
    "sim_time_s": summary["sim_time_s"],
    "frames": len(wall),
    "interrupted": summary.get("interrupted", False),
    "patch_cycles": reverted,
    "faults": len(faults),
    "history_overflow": overflow,
    "objects": summary["objects"],
    "warmup_s": warmup_s,
    "rss_mb_at_warmup": round(after_warm[0] / 1e6, 2) if after_warm else None,
    "rss_mb_end": round(rss[-1] / 1e6, 2) if rss else None,
    "rss_mb_min_after_warmup": round(min(after_warm) / 1e6, 2) if after_warm else None,
    "rss_mb_max_after_warmup": round(max(after_warm) / 1e6, 2) if after_warm else None,
    "rss_growth_mb_per_10_min": None if slope is None else round(slope, 4),
    "heap_mb_min_after_warmup": round(min(heap_after) / 1e6, 2) if heap_after else None,
    "heap_mb_max_after_warmup": round(max(heap_after) / 1e6, 2) if heap_after else None,
    "heap_growth_mb_per_10_min": None if heap_slope is None else round(heap_slope, 4),
    "splices": len(spliced),
    "volume_before_m3": round(before, 3),
    "volume_after_m3": round(after, 3),
    "volume_change_percent": round(100.0 * (after / before - 1.0), 4) if before > 0 else None,
    "worst_cycle_volume_change_percent": round(100.0 * worst_cycle, 3),
}
checks = {
    "at least 100 patch cycles": reverted >= 100,
    "no fault": not faults,
    "no lost contact history": overflow == 0,
    "RSS growth under 1 MB per 10 minutes after the warm-up":
        slope is not None and slope < 1.0,
    "sand volume within 1 % over all cycles":
        before > 0 and abs(after / before - 1.0) <= 0.01,
}
report["checks"] = checks
text = json.dumps(report, indent=2)
open(f"{out}/soak.json", "w").write(text + "\n")
print(text)
failed = [k for k, ok in checks.items() if not ok]
if failed:
    print("soak: failed: " + "; ".join(failed), file=sys.stderr)
    sys.exit(1)
EOF
