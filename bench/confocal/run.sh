#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# Benchmarks of the confocal reconstruction (issue 3, paper 000) for BENCHMARKS.md: accuracy against the
# simulator's ground truth, end-to-end speed and memory of a 397 x 753 x 753 stack, streaming through
# lithoscand, scaling with slices and format, the eq. 8 optimiser vs CGAL isotropic remeshing, Open3D as
# the peer of the surface stage, and the per-slice micro-benchmarks (bench_confocal).
#
# Usage (from the repository root, after `make build`; the peers need `tools/install-deps.sh --bench`):
#   bench/confocal/run.sh [accuracy] [tauvoxel] [depth] [speed] [gp3speed] [daemon] [scaling] [optimizer]
#                         [peers] [micro] [decimate] [surface]
# (no section: all of them; about 60 min on 2 shared cores). Everything goes to $OUT (default
# bench-out/confocal); every reconstruction folder DIR has its /usr/bin/time -v log in DIR.time, and each
# section prints a TSV table (bench/confocal/summarize.py) to $OUT/<section>.tsv.
set -eu
cd "$(dirname "$0")/../.."
LITHOSCAN_BIN=${LITHOSCAN_BIN:-build/release/bin/lithoscan}
LITHOSCAND_BIN=${LITHOSCAND_BIN:-build/release/bin/lithoscand}
BENCH_CONFOCAL_BIN=${BENCH_CONFOCAL_BIN:-build/release/bench/bench_confocal}
OUT=${OUT:-bench-out/confocal}
REPS=${REPS:-3}
PY=/usr/bin/python3
SUM="$PY bench/confocal/summarize.py"
mkdir -p "$OUT"

# acquire NAME ARGS...: a simulated stack (time scale 0) into $OUT/NAME, kept once complete.
acquire() {
  acq_name=$1
  shift
  if ! grep -q "Exit status: 0" "$OUT/$acq_name.acquire.time" 2>/dev/null; then
    rm -rf "${OUT:?}/$acq_name"
    /usr/bin/time -v "$LITHOSCAN_BIN" acquire --sim --time-scale 0 --quiet --out "$OUT/$acq_name" "$@" >/dev/null 2>"$OUT/$acq_name.acquire.time"
  fi
}

# rec NAME STACK ARGS...: lithoscan reconstruct into $OUT/NAME (log in $OUT/NAME.time).
rec() {
  rec_name=$1
  rec_stack=$2
  shift 2
  # KEEP=1: a run whose report.json exists is kept (to resume an interrupted benchmark).
  if [ "${KEEP:-0}" = 1 ] && [ -s "$OUT/$rec_name/report.json" ]; then return 0; fi
  rm -rf "${OUT:?}/$rec_name"
  /usr/bin/time -v "$LITHOSCAN_BIN" reconstruct "$OUT/$rec_stack/stack.ome.tif" --out "$OUT/$rec_name" --quiet "$@" \
    >"$OUT/$rec_name.out" 2>"$OUT/$rec_name.time"
}

# reps NAME STACK ARGS...: $REPS repetitions NAME.1 .. NAME.N; prints the comma-separated folders.
reps() {
  reps_name=$1
  shift
  reps_dirs=""
  reps_i=1
  while [ "$reps_i" -le "$REPS" ]; do
    rec "$reps_name.$reps_i" "$@"
    reps_dirs="$reps_dirs${reps_dirs:+,}$OUT/$reps_name.$reps_i"
    reps_i=$((reps_i + 1))
  done
  echo "$reps_dirs"
}

accuracy() {
  # Moderate stacks: 512 x 512 x 80 slices, z step 1 um, 20x/0.5 (and 10x/0.3, 40x/0.85), 488 nm, the
  # built-in profile's photon levels (30 in pores, 4 in the matrix, attenuation length 150 um).
  set --
  for obj in 10x 20x 40x; do
    acquire "acc-$obj" --objective "$obj" --format 512 --slices 80
    rec "acc-$obj-mc" "acc-$obj" --truth "$OUT/acc-$obj/truth.json"
    rec "acc-$obj-gp3" "acc-$obj" --truth "$OUT/acc-$obj/truth.json" --method gp3
    rec "acc-$obj-otsu" "acc-$obj" --truth "$OUT/acc-$obj/truth.json" --segment global-otsu
    set -- "$@" "$obj-mc=$OUT/acc-$obj-mc" "$obj-gp3=$OUT/acc-$obj-gp3" "$obj-otsu-mc=$OUT/acc-$obj-otsu"
  done
  t="--truth $OUT/acc-20x/truth.json"
  rec acc-20x-paper acc-20x $t --paper
  rec acc-20x-paper-mean3 acc-20x $t --paper --mean 3
  rec acc-20x-mc-he-clahe acc-20x $t --equalize --clahe
  rec acc-20x-mc-mean3 acc-20x $t --mean 3
  rec acc-20x-mc-boost acc-20x $t --boost
  rec acc-20x-otsu-he-clahe acc-20x $t --segment global-otsu --equalize --clahe
  $SUM "$@" "20x-paper=$OUT/acc-20x-paper" "20x-paper-mean3=$OUT/acc-20x-paper-mean3" "20x-mc-he-clahe=$OUT/acc-20x-mc-he-clahe" \
    "20x-mc-mean3=$OUT/acc-20x-mc-mean3" "20x-mc-boost=$OUT/acc-20x-mc-boost" "20x-otsu-he-clahe=$OUT/acc-20x-otsu-he-clahe" | tee "$OUT/accuracy.tsv"
}

tauvoxel() {
  # 10x: tau = 1 um is a third of its 3.04 um pixel; the same runs at tau = one lateral voxel.
  acquire acc-10x --objective 10x --format 512 --slices 80
  rec acc-10x-mc-tau3 acc-10x --truth "$OUT/acc-10x/truth.json" --tau 3.038
  rec acc-10x-otsu-tau3 acc-10x --truth "$OUT/acc-10x/truth.json" --tau 3.038 --segment global-otsu
  $SUM "10x-mc-tau3=$OUT/acc-10x-mc-tau3" "10x-otsu-tau3=$OUT/acc-10x-otsu-tau3" | tee "$OUT/tauvoxel.tsv"
}

depth() {
  # Accuracy against depth: the scaling stacks of 512 x 512 (20x) with 100, 200 and 397 slices.
  set --
  for n in 100 200 397; do
    acquire "scale-512-$n" --objective 20x --format 512x512 --slices "$n" --channels fluorescence
    rec "depth-512-$n" "scale-512-$n" --truth "$OUT/scale-512-$n/truth.json"
    set -- "$@" "512x$n=$OUT/depth-512-$n"
  done
  $SUM "$@" | tee "$OUT/depth.tsv"
}

speed() {
  # The paper's stack size: 397 slices of 753 x 753 (20x, zoom 1: 1.033 um pixels), z step 1 um.
  acquire big753 --objective 20x --format 753x753 --slices 397
  mc=$(reps speed-mc big753)
  noopt=$(reps speed-mc-no-optimize big753 --no-optimize)
  rec speed-mc-truth big753 --truth "$OUT/big753/truth.json"
  $SUM --median "mc-default=$mc" "mc-no-optimize=$noopt" | tee "$OUT/speed.tsv"
  $SUM "mc-with-truth=$OUT/speed-mc-truth" | tee -a "$OUT/speed.tsv"
}

gp3speed() {
  # GP3 beside mc on 100 slices of 753 x 753 (GP3 on the 397-slice stack, 6 M points, would run for far
  # more than 10 minutes on this machine: see BENCHMARKS.md).
  acquire scale-753-100 --objective 20x --format 753x753 --slices 100 --channels fluorescence
  t="--truth $OUT/scale-753-100/truth.json"
  rec gp3speed-gp3 scale-753-100 --method gp3 $t
  rec gp3speed-mc scale-753-100 $t
  $SUM "gp3=$OUT/gp3speed-gp3" "mc=$OUT/gp3speed-mc" | tee "$OUT/gp3speed.tsv"
}

daemon() {
  # The live path: lithoscand acquires 397 x 753 x 753 (DAEMON_FORMAT=1024: 397 x 1024 x 1024) at time
  # scale DAEMON_TIME_SCALE (default 0: the simulator as fast as it renders, i.e. faster than the
  # instrument; 0.25: a slice every 0.47 s at 753, four times the instrument's pace) and runs
  # `reconstruct` on every stored slice; finish_s is the time from the last slice to the finished model.
  d="$OUT/daemon"
  rm -rf "$d"
  mkdir -p "$d"
  cat >"$d/plan.yaml" <<PLAN
kind: zstack
name: bench-confocal
settings: {objective: 20x, laser_nm: 488, format: ${DAEMON_FORMAT:-753}x${DAEMON_FORMAT:-753}, scan_hz: 400, channels: [fluorescence]}
zstack: {start_um: 0.0, step_um: 1.0, slices: 397}
processing: [reconstruct]
time_scale: ${DAEMON_TIME_SCALE:-0}
PLAN
  "$LITHOSCAND_BIN" --config config/lithoscand.yaml --listen 127.0.0.1:0 --storage "$d/storage" --port-file "$d/port" >"$d/out" 2>"$d/log" &
  pid=$!
  i=0
  while [ ! -s "$d/port" ]; do
    i=$((i + 1))
    [ "$i" -le 300 ] || { kill "$pid"; echo "lithoscand did not start" >&2; return 1; }
    sleep 0.1
  done
  server="http://127.0.0.1:$(cat "$d/port")"
  run=$("$LITHOSCAN_BIN" submit --server "$server" "$d/plan.yaml")
  "$LITHOSCAN_BIN" watch --server "$server" "$run" --quiet >"$d/watch.out" 2>&1 || true
  kill -TERM "$pid"
  wait "$pid" || true
  res="$d/storage/runs/$run/results/reconstruct"
  $SUM "daemon-mc=$res" | tee "$OUT/daemon.tsv"
  $PY bench/confocal/events.py "$d/storage/runs/$run/events.jsonl" | tee -a "$OUT/daemon.tsv"
}

scaling() {
  # Time and memory against slices and format (default method, no truth); the fluorescence channel only.
  set --
  for f in ${SCALE_FORMATS:-512 753 1024}; do
    for n in ${SCALE_SLICES:-100 200 397}; do
      acquire "scale-$f-$n" --objective 20x --format "${f}x${f}" --slices "$n" --channels fluorescence
      rec "scalerec-$f-$n" "scale-$f-$n"
      set -- "$@" "${f}x${n}=$OUT/scalerec-$f-$n"
    done
  done
  $SUM "$@" | tee "$OUT/scaling.tsv"
}

optimizer() {
  # eq. 8 (default, near triangles under 25 deg) vs CGAL isotropic remeshing vs no optimisation.
  acquire acc-20x --objective 20x --format 512 --slices 80
  t="--truth $OUT/acc-20x/truth.json"
  e=$(reps opt-energy acc-20x $t)
  a=$(reps opt-energy-all acc-20x $t --opt-scope all)
  r=$(reps opt-remesh acc-20x $t --optimizer remesh)
  n=$(reps opt-none acc-20x $t --no-optimize)
  $SUM --median "energy-bad=$e" "energy-all=$a" "remesh=$r" "none=$n" | tee "$OUT/optimizer.tsv"
}

peers() {
  # Open3D (python3-open3d) on the same oriented points (the marching-cubes vertices with their normals).
  acquire acc-20x --objective 20x --format 512 --slices 80
  [ -s "$OUT/acc-20x-mc/mesh.ply" ] || rec acc-20x-mc acc-20x --truth "$OUT/acc-20x/truth.json"
  $PY bench/confocal/peers.py "$OUT/acc-20x-mc" 1 | tee "$OUT/peers.tsv"
}

decimate() {
  # Issue 23: the decimated model beside the full resolution on the default phantom and on a
  # surface-rich one (seed 777, porosity 0.2, pores of 9 um median radius: about twice the surface), both
  # 397 x 753 x 753, fluorescence only, in one run: faces, time, CPU, peak memory, Hausdorff distance;
  # then the decimation alone on the default phantom's full-resolution mesh, serial against the blocks
  # (bench_decimate_blocks: the pass logs say where the time goes).
  sed -e 's/seed: 20240607/seed: 777/; s/porosity: 0.12/porosity: 0.2/; s/pore_radius_median_um: 14/pore_radius_median_um: 9/' \
    config/sim-confocal.yaml >"$OUT/sim-seed777.yaml"
  acquire dec-big753 --objective 20x --format 753x753 --slices 397 --channels fluorescence
  if ! grep -q "Exit status: 0" "$OUT/dec-s777.acquire.time" 2>/dev/null; then
    rm -rf "${OUT:?}/dec-s777"
    /usr/bin/time -v "$LITHOSCAN_BIN" acquire --profile "$OUT/sim-seed777.yaml" --time-scale 0 --quiet --out "$OUT/dec-s777" \
      --objective 20x --format 753x753 --slices 397 --channels fluorescence >/dev/null 2>"$OUT/dec-s777.acquire.time"
  fi
  set --
  for s in big753 s777; do
    dec=$(reps "decrec-$s" "dec-$s" --tolerance "${DEC_TOL:-0.1}" --no-preview)
    full=$(reps "fullrec-$s" "dec-$s" --full-resolution --no-preview)
    set -- "$@" "$s-decimated=$dec" "$s-full=$full"
  done
  $SUM --median "$@" | tee "$OUT/decimate.tsv"
  bin=${BENCH_DECIMATE_BLOCKS_BIN:-build/release/bench/bench_decimate_blocks}
  tol_um=$($PY -c "import json,sys; r=json.load(open(sys.argv[1])); print(float(sys.argv[2])*max(r['stack']['voxel_size_um'][:2]))" \
    "$OUT/fullrec-big753.1/report.json" "${DEC_TOL:-0.1}")
  for b in 1 0; do
    /usr/bin/time -v "$bin" --mesh "$OUT/fullrec-big753.1/mesh.ply" --tolerance-um "$tol_um" --blocks "$b" \
      --max-refusals "${DEC_MAX_REFUSALS:-0}" >"$OUT/decblocks-$b.json" 2>"$OUT/decblocks-$b.time"
    $PY -c "import json,sys; j=json.load(open(sys.argv[1])); r=j['report']; print('blocks', r['blocks'], 'cpu_s', round(j['cpu_seconds'],1), 'seconds', round(r['seconds'],1), 'faces', j['faces'], 'ratio', round(j['face_ratio'],4), 'hausdorff', j['hausdorff']['symmetric_max'], 'manifold', j['manifold'])" \
      "$OUT/decblocks-$b.json" | tee -a "$OUT/decimate.tsv"
  done
}

surface() {
  # Issue 23, the full-resolution path on surface-rich stacks: the default phantom beside three low-signal,
  # 16-bit, surface-rich phantoms of the same size (397 x 753 x 753, fluorescence only; seed 777, pores of
  # 9 um median radius, photons_pore 10 = a third of the default; porosity 0.2: 25.0 M faces, 0.25: 27.7 M,
  # 0.3, the issue's upper bound: 29.7 M),
  # each `lithoscan reconstruct --full-resolution` REPS times, alternated with PEER_BIN (another build, e.g.
  # main's, copied aside) when it is set, so that both see the same phase of a shared host. Compare CPU
  # seconds (cpu_s: user + system) and rss_MB; on a loaded host wall times are not comparable.
  for p in 0.2 0.25 0.3; do
    sed -e "s/seed: 20240607/seed: 777/; s/porosity: 0.12/porosity: $p/; s/pore_radius_median_um: 14/pore_radius_median_um: 9/; s/photons_pore: 30 /photons_pore: 10 /" \
      config/sim-confocal.yaml >"$OUT/sim-surface-$p.yaml"
    if ! grep -q "Exit status: 0" "$OUT/surf-$p.acquire.time" 2>/dev/null; then
      rm -rf "${OUT:?}/surf-$p"
      /usr/bin/time -v "$LITHOSCAN_BIN" acquire --profile "$OUT/sim-surface-$p.yaml" --time-scale 0 --quiet --out "$OUT/surf-$p" \
        --objective 20x --format 753x753 --slices 397 --channels fluorescence --bit-depth 16 >/dev/null 2>"$OUT/surf-$p.acquire.time"
    fi
  done
  acquire dec-big753 --objective 20x --format 753x753 --slices 397 --channels fluorescence
  set --
  for s in dec-big753 surf-0.2 surf-0.25 surf-0.3; do
    this="" peer=""
    i=1
    while [ "$i" -le "$REPS" ]; do
      rec "surfrec-$s.$i" "$s" --full-resolution
      this="$this${this:+,}$OUT/surfrec-$s.$i"
      if [ -n "${PEER_BIN:-}" ]; then
        # (an assignment before a function call may outlive the call in sh: set and restore it.)
        own_bin=$LITHOSCAN_BIN
        LITHOSCAN_BIN=$PEER_BIN
        rec "surfpeer-$s.$i" "$s" --full-resolution
        LITHOSCAN_BIN=$own_bin
        peer="$peer${peer:+,}$OUT/surfpeer-$s.$i"
        cmp -s "$OUT/surfrec-$s.$i/mesh.ply" "$OUT/surfpeer-$s.$i/mesh.ply" || echo "surface: $s run $i: mesh.ply differs from PEER_BIN's" >&2
      fi
      i=$((i + 1))
    done
    set -- "$@" "$s=$this"
    [ -z "$peer" ] || set -- "$@" "$s-peer=$peer"
  done
  $SUM --median "$@" | tee "$OUT/surface.tsv"
}

micro() {
  "$BENCH_CONFOCAL_BIN" --benchmark_repetitions=5 --benchmark_report_aggregates_only=true | tee "$OUT/micro.txt"
}

[ $# -gt 0 ] || set -- accuracy tauvoxel depth speed gp3speed daemon scaling optimizer peers micro decimate surface
for section in "$@"; do
  echo "== $section" >&2
  "$section"
done
