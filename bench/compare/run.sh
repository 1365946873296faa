#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Two builds of lithoscan, the same runs alternated (old, new, old, new, ...): the engines' speed rows
# of BENCHMARKS.md measured old against new in the same conditions. Prints each run's wall time and
# the median ratio new / old per case.
#
#   bench/compare/run.sh OLD_BIN_DIR NEW_BIN_DIR [REPS] [CASES]   (each dir holds a `lithoscan` binary)
#
# Cases (CASES, default all): engines: a 40-slice z-stack (512 x 512, 3 channels, time scale 0)
# without processing (zstack), the same with summary + reconstruct (zstack+reconstruct), the tunnel
# demo scan, 2 stations x 36 sectors, with the tunnel step (tunnel-scan); back ends on files made once
# by the new build: `reconstruct` of the paper's 397 x 753 x 753 stack (reconstruct-753), `tunnel` of
# the shipped simulated tunnel scan (tunnel-file), `traces` of the simulated slope (traces-file).
set -euo pipefail
old=$1 new=$2 reps=${3:-5}
cases=${4:-"zstack zstack+reconstruct tunnel-scan reconstruct-753 tunnel-file traces-file"}
root=$(cd "$(dirname "$0")/../.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cd "$root"
sed -e 's/^processing:.*/processing: []/' -e 's/^time_scale:.*/time_scale: 0/' config/plans/demo-zstack.yaml > "$work/zstack.yaml"
sed -e 's/^time_scale:.*/time_scale: 0/' config/plans/demo-zstack.yaml > "$work/zstack-processed.yaml"

run_case() {  # name bin_dir -> seconds
  local name=$1 bin=$2 out="$work/out-$RANDOM$RANDOM" t0 t1
  t0=$(date +%s%N)
  case $name in
    zstack) "$bin/lithoscan" acquire --profile config/sim-confocal.yaml --plan "$work/zstack.yaml" --out "$out" --quiet >/dev/null ;;
    zstack+reconstruct) "$bin/lithoscan" acquire --profile config/sim-confocal.yaml --plan "$work/zstack-processed.yaml" --out "$out" --quiet >/dev/null ;;
    tunnel-scan) "$bin/lithoscan" scan --profile config/sim-tunnel.yaml --plan config/plans/demo-tunnel.yaml --out "$out" --quiet >/dev/null ;;
    reconstruct-753) "$bin/lithoscan" reconstruct "$work/big/stack.ome.tif" --out "$out" --quiet >/dev/null ;;
    tunnel-file) "$bin/lithoscan" tunnel "$work/tunnel/scan.ply" --design "$work/tunnel/design.yaml" --out "$out" --quiet >/dev/null ;;
    traces-file) "$bin/lithoscan" traces "$work/slope/scan.ply" --out "$out" --quiet >/dev/null ;;
  esac
  t1=$(date +%s%N)
  rm -rf "$out"
  printf '%d.%03d\n' $(((t1 - t0) / 1000000000)) $((((t1 - t0) / 1000000) % 1000))
}

# The back ends' inputs, once.
case " $cases " in *" reconstruct-753 "*)
  "$new/lithoscan" acquire --sim --time-scale 0 --objective 20x --format 753x753 --slices 397 --channels fluorescence \
    --out "$work/big" --quiet >/dev/null ;; esac
case " $cases " in *" tunnel-file "*) "$new/lithoscan" scan --profile config/sim-tunnel.yaml --out "$work/tunnel" --quiet >/dev/null ;; esac
case " $cases " in *" traces-file "*) "$new/lithoscan" scan --profile config/sim-slope.yaml --out "$work/slope" --quiet >/dev/null ;; esac

for name in $cases; do
  olds=() news=()
  for ((i = 0; i < reps; i++)); do
    olds+=("$(run_case "$name" "$old")")
    news+=("$(run_case "$name" "$new")")
  done
  /usr/bin/python3 - "$name" "${olds[*]}" "${news[*]}" <<'PY'
import statistics, sys
name, o, n = sys.argv[1], [float(x) for x in sys.argv[2].split()], [float(x) for x in sys.argv[3].split()]
mo, mn = statistics.median(o), statistics.median(n)
print(f"{name:20s} old median {mo:7.3f} s  new median {mn:7.3f} s  ratio new/old {mn / mo:5.3f}   "
      f"old {' '.join(f'{x:.2f}' for x in o)} | new {' '.join(f'{x:.2f}' for x in n)}")
PY
done
