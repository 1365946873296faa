#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# The decimation (issue 23) beside CGAL's Lindstrom-Turk edge collapse, for BENCHMARKS.md ("Decimation"):
# two simulated stacks (the default phantom at 397 x 753 x 753, and seed 777 at porosity 0.2, finer pores,
# 200 x 512 x 512), each reconstructed at full resolution and decimated (lithoscan reconstruct), then
# bench_decimate on the full-resolution mesh: our bounded collapse and CGAL stopped at the same face count,
# time, faces, Hausdorff distance to the full resolution, manifold check, GE against the truth.
#
# Usage (from the repository root; bench_decimate needs -DLITHOSCAN_BUILD_BENCHMARKS=ON):
#   bench/decimate/run.sh            # everything into $OUT (default bench-out/decimate)
set -eu
cd "$(dirname "$0")/../.."
LITHOSCAN_BIN=${LITHOSCAN_BIN:-build/release/bin/lithoscan}
BENCH_BIN=${BENCH_BIN:-build/release/bench/bench_decimate}
OUT=${OUT:-bench-out/decimate}
REPS=${REPS:-3}
TOL=${TOL:-0.1}
mkdir -p "$OUT"

acquire() {
  name=$1
  shift
  if [ ! -s "$OUT/$name/truth.json" ] || ! grep -q "slices stored" "$OUT/$name.acq.log" 2>/dev/null; then
    rm -rf "${OUT:?}/$name"
    "$LITHOSCAN_BIN" acquire --time-scale 0 --quiet --out "$OUT/$name" --channels fluorescence "$@" >"$OUT/$name.acq.log" 2>&1
  fi
}
acquire big753 --sim --objective 20x --format 753x753 --slices 397
sed -e 's/seed: 20240607/seed: 777/; s/porosity: 0.12/porosity: 0.2/; s/pore_radius_median_um: 14/pore_radius_median_um: 9/' \
  config/sim-confocal.yaml >"$OUT/sim-seed777.yaml"
acquire s777 --profile "$OUT/sim-seed777.yaml" --objective 20x --format 512x512 --slices 200

for s in big753 s777; do
  for mode in full dec; do
    flag=""
    [ "$mode" = full ] && flag="--full-resolution"
    [ "$mode" = dec ] && flag="--tolerance $TOL"
    rm -rf "${OUT:?}/$s-$mode"
    /usr/bin/time -v "$LITHOSCAN_BIN" reconstruct "$OUT/$s/stack.ome.tif" --truth "$OUT/$s/truth.json" --out "$OUT/$s-$mode" \
      --no-preview --quiet $flag >"$OUT/$s-$mode.out" 2>"$OUT/$s-$mode.time"
  done
  # The lateral voxel size (um) from the report, times the tolerance in voxels.
  tol_um=$(/usr/bin/python3 -c "import json,sys; r=json.load(open(sys.argv[1])); print(float(sys.argv[2])*max(r['stack']['voxel_size_um'][:2]))" \
    "$OUT/$s-full/report.json" "$TOL")
  "$BENCH_BIN" --mesh "$OUT/$s-full/mesh.ply" --truth "$OUT/$s/truth.json" --tolerance-um "$tol_um" --reps "$REPS" \
    >"$OUT/$s-bench.json"
  /usr/bin/python3 - "$OUT/$s-bench.json" "$OUT/$s-dec/report.json" <<'PY'
import json, sys
b = json.load(open(sys.argv[1])); r = json.load(open(sys.argv[2]))
o, c = b["ours"], b["cgal"]
print(f"{sys.argv[1]}: full {b['full']['faces']} faces, GE {b['full'].get('GE_um', float('nan')):.4f} um")
print(f"  ours: {o['seconds_median']:.2f} s, {o['faces']} faces ({o['faces'] / b['full']['faces']:.3f}), Hausdorff {o['hausdorff']['symmetric_max']:.4f} um, GE {o.get('GE_um', float('nan')):.4f} um, manifold {o['manifold']['non_manifold_edges'] == 0}")
print(f"  CGAL: {c['seconds_median']:.2f} s, {c['faces']} faces, Hausdorff {c['hausdorff']['symmetric_max']:.4f} um, GE {c.get('GE_um', float('nan')):.4f} um, manifold {c['manifold']['non_manifold_edges'] == 0}")
d = r["decimation"]
print(f"  reconstruct (decimated): {d['faces_before']} -> {d['faces_after']} faces in {d['seconds']:.2f} s, Hausdorff {d['hausdorff_um']['symmetric_max']:.4f} um, GE {r['metrics']['GE_um']:.4f} um")
PY
done
