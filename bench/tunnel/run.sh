#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# Reproduces the "Tunnel" section of BENCHMARKS.md (needs `make bench-deps` and a release build):
#   bench/tunnel/run.sh [OUT_DIR]            (default bench-out/tunnel)
# 1. bench_tunnel: our voxel filter and alpha surface beside pcl::VoxelGrid, pcl::UniformSampling,
#    pcl::ConcaveHull and CGAL::Fixed_alpha_shape_3 on the shipped profile's scan;
# 2. CloudCompare's signed cloud-to-mesh distance to the design against our deviations;
# 3. the whole `lithoscan tunnel` pipeline at five scan resolutions: wall time, peak memory, truth metrics.
set -eu
out=${1:-bench-out/tunnel}
bin=build/release/bin
reps=${REPS:-3}
mkdir -p "$out"
log() { echo "bench/tunnel: $*" >&2; }

if [ ! -f "$out/scan/scan.ply" ]; then
  rm -rf "$out/scan"
  $bin/lithoscan scan --profile config/sim-tunnel.yaml --quiet --out "$out/scan" >/dev/null
fi
log "peers"
$bin/bench_tunnel --scan "$out/scan" --profile config/sim-tunnel.yaml --reps "$reps" --json "$out/peers.json" | tee "$out/peers.md"

log "CloudCompare C2M"
rm -rf "$out/c2m"
$bin/lithoscan tunnel "$out/scan/scan.ply" --design "$out/scan/design.yaml" --no-mesh --quiet --out "$out/c2m" >/dev/null
$bin/tunnel_design_mesh "$out/scan/design.yaml" "$out/c2m/design-mesh.ply" 0.05
start=$(date +%s.%N)
QT_QPA_PLATFORM=offscreen CloudCompare -SILENT -AUTO_SAVE OFF -C_EXPORT_FMT ASC -PREC 6 -ADD_HEADER \
  -O "$out/c2m/deviation.ply" -O "$out/c2m/design-mesh.ply" -C2M_DIST -SAVE_CLOUDS FILE "$out/c2m/c2m.asc" > "$out/c2m/cloudcompare.log" 2>&1
end=$(date +%s.%N)
echo "CloudCompare -C2M_DIST wall time: $(awk "BEGIN {printf \"%.1f\", $end - $start}") s (log: $out/c2m/cloudcompare.log)" | tee "$out/c2m.md"
grep -E "ComputeDistances\] Time" "$out/c2m/cloudcompare.log" | tee -a "$out/c2m.md"
python3 bench/tunnel/c2m_compare.py "$out/c2m/deviation.ply" "$out/c2m/c2m.asc" | tee -a "$out/c2m.md"
python3 -c "import json; r=json.load(open('$out/c2m/report.json')); print('our model filter + deviation: %.3f s' % r['timings_s']['model_filter_s'])" | tee -a "$out/c2m.md"

log "pipeline scaling"
echo "| scan step deg | points | wall s (median of $reps) | peak RSS MB | kept | voxel | faces | clutter removed % | wall kept % | deviation RMS error mm |" > "$out/scaling.md"
echo "|---|---|---|---|---|---|---|---|---|---|" >> "$out/scaling.md"
for step in 0.8 0.566 0.4 0.283 0.2; do
  scan="$out/scan-$step"
  if [ ! -f "$scan/scan.ply" ]; then
    rm -rf "$scan"
    $bin/lithoscan scan --profile config/sim-tunnel.yaml --h-step "$step" --v-step "$step" --quiet --out "$scan" >/dev/null
  fi
  times=""
  rss=0
  i=0
  while [ $i -lt "$reps" ]; do
    rm -rf "$scan/tunnel"
    /usr/bin/time -f "%e %M" -o "$scan/time.txt" $bin/lithoscan tunnel "$scan/scan.ply" --design "$scan/design.yaml" \
      --truth "$scan/truth.ply" --quiet --out "$scan/tunnel" >/dev/null
    times="$times $(cut -d' ' -f1 "$scan/time.txt")"
    r=$(cut -d' ' -f2 "$scan/time.txt")
    [ "$r" -gt "$rss" ] && rss=$r
    i=$((i + 1))
  done
  median=$(echo $times | tr ' ' '\n' | sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}')
  python3 - "$scan/tunnel/report.json" "$step" "$median" "$rss" >> "$out/scaling.md" <<'PY'
import json, sys
r = json.load(open(sys.argv[1])); t = r["truth"]; c = r["counts"]
print(f"| {sys.argv[2]} | {c['input']} | {float(sys.argv[3]):.2f} | {int(sys.argv[4]) / 1024:.0f} | {c['model_filter_kept']} | {c['voxel_filter_kept']} | "
      f"{r['mesh']['faces']} | {t['clutter_recall_pct']:.2f} | {t['wall_retention_pct']:.3f} | {t['deviation_error']['rms_m'] * 1000:.2f} |")
PY
done
cat "$out/scaling.md"
