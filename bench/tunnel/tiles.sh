#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# Reproduces the "Long tunnels by chainage tiles" rows of BENCHMARKS.md (issue 26; needs a release build):
#   bench/tunnel/tiles.sh [OUT_DIR]            (default bench-out/tiles)
# 1. A 300 m simulated tunnel (config/sim-tunnel.yaml's scanner and scene on a 300 m straight design,
#    STATIONS stations, STEP degree steps: >= 30 M points), generated once and reused;
#    `lithoscan tunnel --max-memory 2G` on it under /usr/bin/time -v (peak RSS, wall).
# 2. Time per point, tiled against untiled, on a tunnel that fits in memory (the first SMALL_STATIONS
#    stations' 60 m, --max-memory 2G and --tile-length 12 beside the untiled run, same machine, same run).
# 3. The untiled run of the 300 m tunnel (UNTILED_LONG=1, the default; needs about 5.5 GB) and whether
#    deviation.ply, sections.csv and deviation-map.png are byte for byte the tiled run's.
set -eu
out=${1:-bench-out/tiles}
bin=build/release/bin
stations=${STATIONS:-24}
step=${STEP:-0.2}
mkdir -p "$out"
out=$(cd "$out" && pwd)
log() { echo "bench/tunnel/tiles: $*" >&2; }

design="$out/design-300m.yaml"
cat > "$design" <<YAML
units: m
allowable_error_m: 0.150
axis: {type: straight, start: [0.0, 0.0, 0.0], end: [300.0, 0.0, 0.0], up: [0.0, 0.0, 1.0]}
profile: {type: circular, radius_m: 5.0, bottom_y_m: -3.0, open_bottom: true}
YAML
# The shipped profile with the long design and no fixed stations (given on the command line).
sed -e "s#design_file: .*#design_file: $design#" -e '/^scan:/,$d' config/sim-tunnel.yaml > "$out/sim-300m.yaml"
cat >> "$out/sim-300m.yaml" <<YAML
scan:
  kind: laser_scan
  stations:
    - {x: 6.0, y: 0.0, z: -1.5, heading_deg: 0.0}
YAML

scan_of() {  # name count spacing: a scan of `count` stations every `spacing` m from chainage 6
  name=$1; count=$2; spacing=$3
  if [ ! -f "$out/$name/scan.ply" ]; then
    rm -rf "$out/$name"
    args=""
    i=0
    while [ $i -lt "$count" ]; do
      args="$args --station $(awk "BEGIN {printf \"%.3f\", 6 + $i * $spacing}"),0,-1.5,0"
      i=$((i + 1))
    done
    log "simulating $name ($count stations, ${step} deg)"
    # shellcheck disable=SC2086
    /usr/bin/time -v -o "$out/$name.scan-time.txt" $bin/lithoscan scan --profile "$out/sim-300m.yaml" --h-step "$step" --v-step "$step" \
      $args --quiet --out "$out/$name" >/dev/null
    rm -rf "$out/$name/sectors"
  fi
}

peak() { awk -F': ' '/Maximum resident set size/ {printf "%.0f", $2 / 1024}' "$1"; }
wall() { awk -F': ' '/Elapsed \(wall clock\)/ {n = split($2, a, ":"); s = 0; for (i = 1; i <= n; i++) s = s * 60 + a[i]; printf "%.1f", s}' "$1"; }
points() { /usr/bin/python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['counts']['input'])" "$1"; }
tiles() { /usr/bin/python3 -c "import json,sys; r=json.load(open(sys.argv[1])); print(r.get('tiles', {}).get('count', 1))" "$1"; }

run() {  # label scan-dir out-name options...
  label=$1; scan=$2; name=$3; shift 3
  rm -rf "${scan:?}/$name"
  # shellcheck disable=SC2068
  /usr/bin/time -v -o "$scan/$name.time.txt" $bin/lithoscan tunnel "$scan/scan.ply" --design "$design" --quiet --out "$scan/$name" $@ >/dev/null
  n=$(points "$scan/$name/report.json")
  w=$(wall "$scan/$name.time.txt")
  echo "| $label | $n | $(tiles "$scan/$name/report.json") | $w | $(awk "BEGIN {printf \"%.3f\", 1e6 * $w / $n}") | $(peak "$scan/$name.time.txt") |"
}

small_count=${SMALL_STATIONS:-5}
scan_of small "$small_count" 12.5
scan_of long "$stations" 12.5
{
  echo "| run | points | tiles | wall s | us / point | peak RSS MB |"
  echo "|---|---|---|---|---|---|"
  run "60 m, untiled" "$out/small" untiled
  run "60 m, --max-memory 2G" "$out/small" tiled-2g --max-memory 2G
  run "60 m, --tile-length 12" "$out/small" tiled-12 --tile-length 12
  run "300 m, --max-memory 2G" "$out/long" tiled-2g --max-memory 2G
  # The untiled run of the 300 m tunnel (about 5.3 GB; UNTILED_LONG=0 skips it) and the comparison.
  if [ "${UNTILED_LONG:-1}" = 1 ]; then
    run "300 m, untiled" "$out/long" untiled
    for f in deviation.ply sections.csv deviation-map.png; do
      if cmp -s "$out/long/untiled/$f" "$out/long/tiled-2g/$f"; then log "300 m: $f identical"; else log "300 m: $f DIFFERS"; fi
    done
  fi
} | tee "$out/tiles.md"
