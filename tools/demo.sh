#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# make demo: starts lithoscand with the simulated confocal microscope on a free loopback port, submits
# the demo plan (acquisition + summary + reconstruct, processed while the slices are stored), watches it
# to the end, shows where the stack, the model and its accuracy report are, stops the daemon.
# Everything goes to ./demo-out (replaced on every run).
set -eu
cd "$(dirname "$0")/.."
BIN=build/release/bin
OUT=demo-out
rm -rf "$OUT"
mkdir -p "$OUT"

"$BIN/lithoscand" --config config/lithoscand.yaml --listen 127.0.0.1:0 --storage "$OUT" --port-file "$OUT/port" \
  >"$OUT/lithoscand.out" 2>"$OUT/lithoscand.log" &
PID=$!
trap 'kill "$PID" 2>/dev/null || true' EXIT INT TERM
i=0
while [ ! -s "$OUT/port" ]; do
  i=$((i + 1))
  if [ "$i" -gt 300 ] || ! kill -0 "$PID" 2>/dev/null; then
    echo "demo: lithoscand did not start:" >&2
    cat "$OUT/lithoscand.log" >&2
    exit 1
  fi
  sleep 0.1
done
SERVER="http://127.0.0.1:$(cat "$OUT/port")"
echo "lithoscand is serving $SERVER (log: $OUT/lithoscand.log)"

RUN=$("$BIN/lithoscan" submit --server "$SERVER" config/plans/demo-zstack.yaml)
echo "submitted config/plans/demo-zstack.yaml as run $RUN"
status=0
"$BIN/lithoscan" watch --server "$SERVER" "$RUN" || status=$?
echo
echo "The run folder is $OUT/runs/$RUN:"
"$BIN/lithoscan" fetch --server "$SERVER" "$RUN" --list
echo
echo "  stack:   $OUT/runs/$RUN/stack.ome.tif   (lithoscan inspect $OUT/runs/$RUN/stack.ome.tif)"
echo "  model:   $OUT/runs/$RUN/results/reconstruct/mesh.ply   (preview.png beside it)"
echo "  report:  $OUT/runs/$RUN/results/reconstruct/report.json   (run: $OUT/runs/$RUN/run.json)"
REPORT="$OUT/runs/$RUN/results/reconstruct/report.json"
if [ -s "$REPORT" ]; then
  /usr/bin/python3 - "$REPORT" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
c, q, s = r["counts"], r["quality"], r["streaming"]
print(f"\nPore model: {c['vertices']} vertices, {c['faces']} faces, method {r['method']}, ready {s['finish_s']:.2f} s after the last slice")
print(f"  mesh quality: min angle {q['min_angle_deg']:.2f} deg (mean {q['mean_min_angle_deg']:.1f}), "
      f"p99 aspect ratio {q['p99_aspect_ratio']:.2f}, non-manifold edges {q['non_manifold_edges']}")
m = r.get("metrics")
if m:
    print(f"  against the simulator's ground truth (tau {m['tau_um']:g} um): RA {100 * m['RA']:.1f} %, "
          f"MC {100 * m['MC']:.1f} %, GE {m['GE_um']:.3f} um, precision {100 * m['precision']:.1f} %, F {100 * m['f_score']:.1f} %")
PY
fi

kill -TERM "$PID"
wait "$PID" || true
trap - EXIT INT TERM
echo "lithoscand stopped."
exit "$status"
