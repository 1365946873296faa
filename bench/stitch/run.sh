#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# Benchmark of `lithoscan stitch` (issue 21) for BENCHMARKS.md: a 5 x 5 grid of 512 x 512 x 80 tiles
# (102 pixels of overlap, xy pixel 1 um, z step 2 um) cut from a synthetic textured volume with stage
# errors up to 20 um per axis and noise; a timed CLI run (/usr/bin/time -v), the refined positions
# against the truth, the naive mosaic at the nominal positions as the baseline, and scikit-image's
# phase_cross_correlation (upsample_factor 10) on the same pairs (accuracy and time).
#
# Usage (from the repository root, after `make build`; the peer needs `tools/install-deps.sh --bench`):
#   bench/stitch/run.sh            (about 3 min on 2 shared cores; the tiles are kept in $OUT/tiles)
set -eu
cd "$(dirname "$0")/../.."
LITHOSCAN_BIN=${LITHOSCAN_BIN:-build/release/bin/lithoscan}
OUT=${OUT:-bench-out/stitch}
REPS=${REPS:-3}
PY=/usr/bin/python3
mkdir -p "$OUT"
if [ ! -f "$OUT/tiles/truth.json" ]; then
  $PY bench/stitch/bench_stitch.py make "$OUT/tiles"
fi
i=1
while [ "$i" -le "$REPS" ]; do
  rm -rf "$OUT/run$i"
  /usr/bin/time -v "$LITHOSCAN_BIN" stitch "$OUT"/tiles/tile_*.ome.tif --out "$OUT/run$i" --max-shift 45 2> "$OUT/run$i.time"
  grep -E "Elapsed|Maximum resident" "$OUT/run$i.time"
  i=$((i + 1))
done
$PY bench/stitch/bench_stitch.py eval "$OUT/tiles" "$OUT/run1" | tee "$OUT/eval.json"
