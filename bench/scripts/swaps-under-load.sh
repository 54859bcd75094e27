#!/usr/bin/env bash
# 20 swaps of each stage during a realtime `perception` run while busy
# loops (LOAD_LOOPS, default 2) compete for the 2 cores; prints late/stale commands and the swap
# durations. Usage (from the repository root, after `cargo build --release`):
#   bench/scripts/swaps-under-load.sh [CONFIG.toml] [SWAPS_PER_STAGE]
# Compare the default (SCHED_FIFO) with a config that sets
# `[pipeline] rt_priority = 0`.
set -euo pipefail
B=${TANDEM_BIN:-target/release}
CONFIG=${1:-}
N=${2:-20}
OUT=$(mktemp -d /tmp/tandem-swaps-XXXX)
RUN=swaps$$
args=(run --scenario perception --clock realtime --duration 400 --quiet --no-plots --out "$OUT/run" --run-id "$RUN")
[ -n "$CONFIG" ] && args+=(--config "$CONFIG")
"$B/tandem" "${args[@]}" > "$OUT/run.log" 2>&1 &
launcher=$!
loops=()
for _ in $(seq 1 "${LOAD_LOOPS:-2}"); do yes > /dev/null & loops+=($!); done
trap 'kill "${loops[@]}" 2>/dev/null || true' EXIT
sleep 6
failed=0
for s in perception prediction planner supervisor; do
  for _ in $(seq 1 "$N"); do
    "$B/tandem" swap "$s" --run-id "$RUN" > /dev/null 2>> "$OUT/swap.err" || failed=$((failed + 1))
  done
done
echo "swaps refused: $failed (reasons in $OUT/swap.err)"
kill "${loops[@]}" 2>/dev/null || true
kill -INT $launcher
wait $launcher || true
python3 - "$OUT/run" <<'PY'
import json, re, sys
d = sys.argv[1]
s = json.load(open(d + "/summary.json"))
frames = json.load(open(d + "/trace.json"))["frames"]
first = next(i for i, f in enumerate(frames) if f.get("command_age") is not None)
late = [round(f["t"], 2) for f in frames[first:] if f.get("command_age") != 0]
swaps = sorted(float(re.search(r"total ([0-9.]+) s", e["what"]).group(1))
               for e in s["events"] if e["what"].startswith("swapped"))
lat = [f["command_latency_us"] for f in frames if f.get("command_latency_us")]
print(f"swaps done {len(swaps)}: p50 {swaps[len(swaps)//2]:.3f} s, max {swaps[-1]:.3f} s")
print(f"commands late {s['command_late']}, stale {s['command_stale']} of {s['cycles']} frames; late at {late[:20]}")
print(f"late during machine stalls {s.get('command_late_in_machine_stall')}; machine stalls {s.get('machine_stalls')}")
print(f"sensor->command latency max {max(lat)/1000:.1f} ms")
PY
