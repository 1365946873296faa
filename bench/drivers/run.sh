#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# Runs the driver benchmarks of BENCHMARKS.md ("Drivers") with their peers, in one go, from the
# repository root after `cmake --preset release -DLITHOSCAN_BENCH_PCL_PEERS=ON && cmake --build
# --preset release`. arv-camera-test-0.8 runs inside a network namespace of its own (unshare -n), so
# that the GigE Vision discovery Aravis may try cannot leave the machine. Output: JSON lines and
# Google Benchmark tables on stdout.
set -eu
BIN=${BIN:-build/release/bin}        # lithoscan
BENCH=${BENCH:-build/release/bench}  # the benchmarks
OUT=${OUT:-build/bench-out}
mkdir -p "$OUT"
isolated() {
  if unshare -n true 2>/dev/null; then unshare -n "$@"
  elif unshare -rn true 2>/dev/null; then unshare -rn "$@"
  else echo "skipped (no network namespace for: $*)"; fi
}

echo "== Aravis fake camera: arv-camera-test-0.8 (peer), 5 s free-running at the fastest rate"
isolated arv-camera-test-0.8 -n Fake_1 -w 512 -h 512 -f 1000 --duration 5 | grep -E "frames/s|n_completed|n_underruns" | tail -4
isolated arv-camera-test-0.8 -n Fake_1 -w 2048 -h 2048 -f 1000 --features "PixelFormat=Mono16" --duration 5 | grep -E "frames/s|n_completed|n_underruns" | tail -4

echo "== the disk (fio, peer): sequential writes of one frame each, fdatasync after each write and after every 16"
if command -v fio >/dev/null 2>&1; then
  for spec in "256k 500m 1" "256k 500m 16" "8m 1600m 1" "8m 1600m 16"; do
    # shellcheck disable=SC2086
    set -- $spec
    fio --name=frames --rw=write --bs="$1" --size="$2" --fdatasync="$3" --ioengine=psync --directory="$OUT" --filename=fio.test \
      --output-format=terse | awk -F';' -v s="bs $1, fdatasync every $3 writes" '{printf "%s: %.0f MB/s, %.1f writes/s\n", s, $48 / 1024, $49}'
    rm -f "$OUT/fio.test"
  done
else
  echo "skipped (fio is not installed: make bench-deps)"
fi

echo "== Aravis fake camera -> fsync'd OME-TIFF slices, highest camera rate with zero lost frames"
"$BENCH/bench_camera_pipeline" --width 512 --height 512 --format Mono8 --frames 3000 --rate 1000 --max-group 16 --search --dir "$OUT"
"$BENCH/bench_camera_pipeline" --width 512 --height 512 --format Mono8 --frames 2000 --rate 400 --max-group 1 --search --dir "$OUT"
"$BENCH/bench_camera_pipeline" --width 512 --height 512 --format Mono8 --frames 3000 --rate 1000 --no-fsync --dir "$OUT"
"$BENCH/bench_camera_pipeline" --width 2048 --height 2048 --format Mono16 --frames 200 --rate 170 --search --dir "$OUT"
"$BENCH/bench_camera_pipeline" --width 2048 --height 2048 --format Mono16 --frames 200 --rate 170 --no-fsync --dir "$OUT"

echo "== lithoscan acquire on the camera confocal (software trigger per slice, engine + OME-TIFF)"
for size in 512 2048; do
  depth=8; [ "$size" = 2048 ] && depth=16
  rm -rf "$OUT/acq-$size"
  "$BIN/lithoscan" --log-level warn acquire --profile bench/drivers/camera-bench.yaml --channels fluorescence --format "$size" \
    --bit-depth "$depth" --slices 200 --z-step 0.1 --quiet --out "$OUT/acq-$size" >/dev/null
  python3 -c "import json,sys; r=json.load(open('$OUT/acq-$size/run.json')); c=r['device_counters']['scanner']; \
print(json.dumps({'format': $size, 'bit_depth': $depth, 'slices': r['counters']['slices_stored'], 'wall_s': round(r['wall_s'], 3), \
'slices_per_s': round(r['counters']['slices_stored'] / r['wall_s'], 1), 'frames_failed': c['camera.frames_failed'], \
'frame_timeouts': c['camera.frame_timeouts'], 'frame_retries': c['frame_retries'], 'frames_copied': c['camera.frames_copied']}))"
done

echo "== Modbus TCP on loopback (driver link, bare libmodbus peer, focus move + settle)"
"$BENCH/bench_modbus" --benchmark_counters_tabular=true

echo "== VLP-16 over UDP loopback: udp-lidar back end and pcl::VLPGrabber (peer)"
for speed in 1 10; do
  "$BENCH/bench_udp_lidar" --seconds 10 --speedup "$speed"
  [ -x "$BENCH/bench_vlp16_pcl" ] && "$BENCH/bench_vlp16_pcl" --seconds 10 --speedup "$speed"
done
"$BENCH/bench_udp_lidar" --fast --packets 200000
[ -x "$BENCH/bench_vlp16_pcl" ] && "$BENCH/bench_vlp16_pcl" --fast --packets 200000
