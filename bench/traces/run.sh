#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# Reproduces the "Discontinuity traces" section of BENCHMARKS.md (needs a release build):
#   bench/traces/run.sh [OUT_DIR]            (default bench-out/traces)
# 1. accuracy: bench_traces_slope on five simulated slopes, texture + normal beside geometry-only;
# 2. speed and memory: one 2 M point face at 4096 x 4096 (REPS runs), per-stage times, peak RSS;
# 3. the dominant stages beside OpenCV ximgproc (rolling guidance filter, Guo-Hall thinning);
# 4. the shipped profile end to end: lithoscan scan, then lithoscan traces --truth.
set -eu
out=${1:-bench-out/traces}
bin=build/release/bin
reps=${REPS:-3}
mkdir -p "$out"
log() { echo "bench/traces: $*" >&2; }
load() { cut -d' ' -f1-3 /proc/loadavg; }

log "accuracy (load $(load))"
$bin/bench_traces_slope --width 20 --height 10 --step 0.04 --range 22 --trace-width 0.03 --seeds 1,2,3,4,5 \
  --json "$out/accuracy.json" > "$out/accuracy.jsonl"

log "2 M points at 4096 x 4096, $reps runs"
i=1
while [ "$i" -le "$reps" ]; do
  log "  run $i (load $(load))"
  /usr/bin/time -v $bin/bench_traces_slope --width 15 --height 15 --step 0.03 --range 20 --trace-width 0.03 --seeds 1 \
    --no-geometry-only --json "$out/speed-$i.json" > /dev/null 2> "$out/speed-$i.time"
  i=$((i + 1))
done

log "stages beside ximgproc (load $(load))"
$bin/bench_traces_stages --benchmark_repetitions="$reps" --benchmark_report_aggregates_only=true \
  --benchmark_out="$out/stages.json" --benchmark_out_format=json > "$out/stages.txt"

log "sim-slope profile end to end (load $(load))"
rm -rf "$out/scan"
/usr/bin/time -v $bin/lithoscan scan --profile config/sim-slope.yaml --quiet --out "$out/scan" > /dev/null 2> "$out/scan.time"
/usr/bin/time -v $bin/lithoscan traces "$out/scan/scan.ply" --out "$out/scan/traces" --truth "$out/scan/truth-traces.csv" --quiet \
  > "$out/traces.txt" 2> "$out/traces.time"
log "done: $out"
