#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# The overhead of running a batch through Slurm (issue 26 target: submission and merge <= 10 s beyond
# the local run of the same job): N simulated stacks reconstructed with `lithoscan batch run -j 2` and
# with `lithoscan batch submit --slurm` + `batch status --wait` on the one-node cluster of
# tests/slurm/slurm_cluster.sh, alternated, REPEAT times; medians. As root (slurmd starts jobs).
#   bench/batch/run.sh [N=8] [REPEAT=3]
set -eu
cd "$(dirname "$0")/../.."
n=${1:-8}
repeat=${2:-3}
cli=$PWD/build/release/bin/lithoscan
work=${BENCH_OUT:-$PWD/bench-out}/batch
rm -rf "$work"
mkdir -p "$work"
tests/slurm/slurm_cluster.sh start "$work/cluster"
if [ -f "$work/cluster/unavailable" ]; then
  echo "no Slurm here: $(cat "$work/cluster/unavailable")"
  exit 0
fi
trap 'tests/slurm/slurm_cluster.sh stop "$work/cluster"' EXIT
export SLURM_CONF="$work/cluster/slurm.conf"
export PATH="$PATH:/usr/sbin"
i=0
while [ $i -lt "$n" ]; do
  "$cli" acquire --sim --format 256x256 --slices 40 --time-scale 0 --quiet --out "$work/stacks/s$i" > /dev/null
  i=$((i + 1))
done
now() { date +%s.%N; }
r=0
: > "$work/times"
while [ $r -lt "$repeat" ]; do
  printf 'command: reconstruct\ninputs: [stacks/*/stack.ome.tif]\nout: local-%s\n' $r > "$work/local-$r.yaml"
  printf 'command: reconstruct\ninputs: [stacks/*/stack.ome.tif]\nout: slurm-%s\n' $r > "$work/slurm-$r.yaml"
  t0=$(now)
  "$cli" batch run "$work/local-$r.yaml" -j 2 --quiet
  t1=$(now)
  "$cli" batch submit --slurm "$work/slurm-$r.yaml" --quiet > /dev/null
  "$cli" batch status "$work/slurm-$r" --wait --timeout 600 > /dev/null
  t2=$(now)
  for k in $(seq 0 $((n - 1))); do
    f=$(printf 'tasks/%04d/output/mesh.ply' "$k")
    cmp -s "$work/local-$r/$f" "$work/slurm-$r/$f" || { echo "task $k: mesh.ply differs between the local and the Slurm run" >&2; exit 1; }
  done
  echo "$t0 $t1 $t2" | awk '{printf "%.2f %.2f\n", $2 - $1, $3 - $2}' >> "$work/times"
  r=$((r + 1))
done
/usr/bin/python3 - "$work/times" "$n" <<'PY'
import statistics, sys
rows = [tuple(map(float, l.split())) for l in open(sys.argv[1])]
local = statistics.median(r[0] for r in rows)
slurm = statistics.median(r[1] for r in rows)
over = statistics.median(r[1] - r[0] for r in rows)
print(f"{sys.argv[2]} stacks (256 x 256 x 40), {len(rows)} runs: local -j 2 median {local:.2f} s, "
      f"through Slurm {slurm:.2f} s, overhead median {over:.2f} s (target <= 10 s), ratio {slurm / local:.2f}; meshes identical")
PY
