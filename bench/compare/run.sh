#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# Two builds of lithoscan, the same runs alternated (old, new, old, new, ...): the engines' speed rows
# of BENCHMARKS.md measured old against new in the same conditions. Prints each run's wall time and
# the median ratio new / old per case.
#
#   bench/compare/run.sh OLD_BIN_DIR NEW_BIN_DIR [REPS]      (each dir holds a `lithoscan` binary)
#
# Cases: a 40-slice z-stack (512 x 512, 3 channels, time scale 0) without processing; the same with
# summary + reconstruct; the tunnel demo scan (2 stations x 36 sectors) with the tunnel step.
set -euo pipefail
old=$1 new=$2 reps=${3:-5}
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
  esac
  t1=$(date +%s%N)
  rm -rf "$out"
  printf '%d.%03d\n' $(((t1 - t0) / 1000000000)) $((((t1 - t0) / 1000000) % 1000))
}

for name in zstack zstack+reconstruct tunnel-scan; do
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
