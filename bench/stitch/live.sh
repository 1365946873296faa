#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# Benchmark of the `stitch` step during a tile scan (issue 21) for BENCHMARKS.md: a simulated 5 x 5 grid
# of 512 x 512 x 80 tiles (zoom 1.5: 518 um fields, 1.01 um pixels, 30 % overlap, stage errors up to
# 10 um) at time scale 0, acquired by `lithoscan acquire` without processing and with
# `processing: [stitch]`, alternately. Per run (bench/stitch/live_eval.py): the acquisition rate (slices
# a second between the first and the last stored slice, events.jsonl), the time from the last tile
# stored to the fused mosaic ready (report.json and fused.ome.zarr written), and the refined positions
# against truth.json.
#
# Usage (from the repository root, after `make build`):  bench/stitch/live.sh [OUT]
#   GRID=5 SIZE=512 SLICES=80 REPS=2 (about 10 min on 2 shared cores; 2 x 1 GB of tiles per rep)
set -eu
cd "$(dirname "$0")/../.."
LITHOSCAN_BIN=${LITHOSCAN_BIN:-build/release/bin/lithoscan}
OUT=${1:-bench-out/stitch-live}
GRID=${GRID:-5}
SIZE=${SIZE:-512}
SLICES=${SLICES:-80}
REPS=${REPS:-2}
PY=/usr/bin/python3
mkdir -p "$OUT"
sed -e 's/settle_ms: 50/settle_ms: 5/' config/sim-confocal-stage.yaml > "$OUT/profile.yaml"
for mode in plain stitch; do
  {
    echo "kind: zstack"
    echo "name: bench-stitch-live"
    echo "settings: {format: $SIZE, zoom: 1.5, channels: [fluorescence]}"
    echo "zstack: {start_um: 10, step_um: 2, slices: $SLICES}"
    echo "tiles: {grid: [$GRID, $GRID], overlap: 0.3}"
    echo "time_scale: 0"
    if [ "$mode" = stitch ]; then echo "processing: [{stitch: {max_shift: 30}}]"; fi
  } > "$OUT/plan-$mode.yaml"
done
i=1
while [ "$i" -le "$REPS" ]; do
  for mode in plain stitch; do
    rm -rf "$OUT/$mode$i"
    /usr/bin/time -v "$LITHOSCAN_BIN" acquire --quiet --profile "$OUT/profile.yaml" --plan "$OUT/plan-$mode.yaml" --out "$OUT/$mode$i" \
      2> "$OUT/$mode$i.time"
    grep -E "Elapsed|Maximum resident" "$OUT/$mode$i.time"
    $PY bench/stitch/live_eval.py "$OUT/$mode$i" | tee "$OUT/$mode$i.json"
    if [ "$mode" = plain ] || [ "$i" -lt "$REPS" ]; then rm -rf "$OUT/$mode$i/tiles"; fi  # (1 GB a run; the figures are in the json)
  done
  i=$((i + 1))
done
# Offline, the same grid: the last stitch run's stored tiles processed again (lithoscan process, the
# stored-run path: the tiles read from tiles/ and fed in order, the same step and outputs).
last="$OUT/stitch$REPS"
cp "$last/results/stitch/positions.csv" "$OUT/positions-live.csv"
/usr/bin/time -v "$LITHOSCAN_BIN" process --quiet "$last" 2> "$OUT/process.time"
grep -E "Elapsed|Maximum resident" "$OUT/process.time"
cmp "$OUT/positions-live.csv" "$last/results/stitch/positions.csv" && echo "process: the same positions.csv as live"
$PY -c "import json,sys; print(json.dumps({'process_step_seconds': json.load(open(sys.argv[1]))['seconds']}))" "$last/results/stitch/report.json"
