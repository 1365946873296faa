#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# The cost of the growing model (issue 18) on the default phantom stream: the paper's stack size, 397
# slices of 753 x 753 (20x, 1.033 um pixels, z step 1 um), reconstructed from its run folder by
# `lithoscan process` with the live preview off (preview_every=0) and on (the defaults: every 16 slices,
# at least 2 s apart), alternately, REPS times each. Prints one TSV row per reconstruction: the consume
# time per slice (the pipeline thread), the surface thread's time per slice, the time after the last
# slice, and the preview's own costs from report.json (docs/file-formats.md "preview.bin").
#
# Usage (from the repository root, after the lithoscan build): bench/console/preview.sh [OUT]
# (default OUT bench-out/preview; the stack is acquired once, time scale 0, and kept).
set -eu
cd "$(dirname "$0")/../.."
LITHOSCAN_BIN=${LITHOSCAN_BIN:-build/release/bin/lithoscan}
OUT=${1:-bench-out/preview}
REPS=${REPS:-2}
SLICES=${SLICES:-397}
RUN="$OUT/stack-$SLICES"
mkdir -p "$OUT"
if [ ! -s "$RUN/run.json" ] || ! grep -q '"done"' "$RUN/run.json"; then
  rm -rf "$RUN"
  "$LITHOSCAN_BIN" acquire --sim --time-scale 0 --quiet --out "$RUN" --objective 20x --format 753x753 --slices "$SLICES" \
    --channels fluorescence >/dev/null
fi
printf 'preview\trep\twall_s\tconsume_ms_per_slice\tsurface_ms_per_slice\tfinish_s\tgenerations\ttriangles\tbytes\tcluster_ms_total\tcluster_ms_max\twrite_ms_total\twrite_ms_max\tfinal_ms\n'
rep=1
while [ "$rep" -le "$REPS" ]; do
  for every in 0 16; do
    "$LITHOSCAN_BIN" process "$RUN" --steps reconstruct --set "reconstruct.preview_every=$every" --json >"$OUT/process-$every-$rep.json"
    /usr/bin/python3 - "$RUN/results/reconstruct/report.json" "$OUT/process-$every-$rep.json" "$every" "$rep" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
w = json.load(open(sys.argv[2]))
s = r["streaming"]
p = r.get("live_preview") or {}
row = ["on (every %s)" % sys.argv[3] if sys.argv[3] != "0" else "off", sys.argv[4], "%.2f" % w["wall_s"],
       "%.2f" % s["consume_ms_per_slice"], "%.2f" % s["surface_ms_per_slice"], "%.2f" % s["finish_s"],
       str(p.get("generations", 0)), str(p.get("triangles", 0)), str(p.get("bytes", 0)),
       "%.1f" % p.get("cluster_ms_total", 0), "%.1f" % p.get("cluster_ms_max", 0), "%.1f" % p.get("write_ms_total", 0),
       "%.1f" % p.get("write_ms_max", 0), "%.1f" % p.get("final_ms", 0)]
print("\t".join(row))
PY
  done
  rep=$((rep + 1))
done
