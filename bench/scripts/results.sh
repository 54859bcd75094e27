#!/usr/bin/env bash
# Regenerates bench/RESULTS.md: every tandem-bench figure of this tree, on
# this machine, now, with the date, commit, machine and load it was made
# under. About 25 minutes on 2 cores; run it on an otherwise idle machine
# (the load average before and after each section is printed with it).
#
#   bench/scripts/results.sh            # all sections
#   QUICK=1 bench/scripts/results.sh    # smoke run: short and --quick benches
#
# Raw JSON and plots go to bench-out/results/.
set -euo pipefail
cd "$(dirname "$0")/../.."

quick=${QUICK:-0}
out=bench-out/results
md=bench/RESULTS.md
bench=target/release/tandem-bench
tandem=target/release/tandem
mkdir -p "$out"
cargo build --release --workspace --quiet

if [ "$quick" = 1 ]; then
    machine_s=10 e2e_s=15 quick_flag=--quick ipc_flags="--samples 400 --rounds 2"
    record_s="--duration 30"
else
    machine_s=60 e2e_s=60 quick_flag= ipc_flags=
    record_s=
fi

loadavg() { cut -d' ' -f1-3 /proc/loadavg; }

# `tandem run` that may end without completing the task (exit 3: a short
# --duration); anything else stops the script.
run_to_end() {
    local rc=0
    "$tandem" run "$@" >/dev/null || rc=$?
    [ "$rc" = 0 ] || [ "$rc" = 3 ] || { echo "tandem run $* exited $rc" >&2; exit "$rc"; }
}

# One section: a heading, what ran, the load around it, the bench's tables.
section() {
    local title=$1
    shift
    local before
    before=$(loadavg)
    {
        echo
        echo "## $title"
        echo
        echo "\`$*\` — load average before: $before"
        echo
        "$@" 2>>"$out/stderr.log"
        echo
        echo "Load average after: $(loadavg)."
    } >>"$md.new"
}

commit=$(git rev-parse --short HEAD)
dirty=$(git status --porcelain --untracked-files=no | grep -q . && echo " (with uncommitted changes)" || true)
{
    echo "# tandem-bench results"
    echo
    echo "Made by \`bench/scripts/results.sh\` on $(date -u '+%a %d %b %Y, %H:%M UTC'),"
    echo "commit \`$commit\`$dirty. Machine: $(nproc) CPUs ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')),"
    echo "$(awk '/MemTotal/ {printf "%.0f GiB", $2 / 1048576}' /proc/meminfo), kernel $(uname -r)."
    echo "Every table below is printed by the command above it; the JSON is in \`$out/\`."
    echo "Figures of the running product (\`tandem run\`, \`tandem eval\`) are in the top-level README."
} >"$md.new"

section "Machine stalls (nothing else running)" \
    "$bench" machine --seconds "$machine_s" --json-out "$out/machine.json"
section "IPC: the stage runtime against bare iceoryx2" \
    "$bench" ipc $ipc_flags --out "$out/ipc" --json-out "$out/ipc.json"
section "End to end, realtime, idle and loaded" \
    "$bench" e2e --rates 50 100 200 --duration "$e2e_s" --loads idle loaded \
    --controllers smpc --out "$out/e2e" --json-out "$out/e2e.json"

# The planner on the product's own instances: lockstep recordings of every
# built-in scenario (seed 1), replayed through the planner.
rm -rf "$out/recordings"
for s in $("$tandem" scenarios | awk '{ print $1 }'); do
    run_to_end --scenario "$s" --clock lockstep --seed 1 $record_s --quiet --no-plots \
        --out "$out/recordings/$s"
done
section "Planner on recorded product instances" \
    "$bench" solver --recordings "$out"/recordings/*/recording.mcap --json-out "$out/solver-recorded.json"
section "KKT factorisation: the band Cholesky against faer's" \
    "$bench" kkt --recordings "$out"/recordings/*/recording.mcap --json-out "$out/kkt.json"
rm -rf "$out/recordings"
section "Planner on the synthetic closed loop" \
    "$bench" solver --no-scaling $quick_flag --json-out "$out/solver-synthetic.json"
section "Prediction" \
    "$bench" prediction $quick_flag --out "$out/prediction" --json-out "$out/prediction.json"
section "Perception" \
    "$bench" perception $quick_flag --out "$out/perception" --json-out "$out/perception.json"

# Lockstep speed: three runs of integrated, the median sim seconds per wall second.
speed() {
    for i in 1 2 3; do
        run_to_end --scenario integrated --clock lockstep --seed "$i" $record_s --quiet \
            --no-plots --no-record --out "$out/speed-$i"
        python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['realtime_factor'])" \
            "$out/speed-$i/summary.json"
        rm -rf "$out/speed-$i"
    done | sort -n | awk '{ r[NR] = $1 } END {
        printf "| rank | sim s per wall s |\n|---|---|\n"
        for (i = 1; i <= NR; i++) printf "| %d | %.1f |\n", i, r[i]
        printf "\nMedian: %.1fx real time (issue 16 target 50x).\n", r[2] }'
}
section "Lockstep speed, integrated (three seeds)" speed

mv "$md.new" "$md"
echo "wrote $md"
