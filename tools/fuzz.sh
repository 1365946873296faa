#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# `make fuzz`: builds the coverage-guided harnesses of tests/fuzz (clang 16's libFuzzer with ASan and
# UBSan, in build/fuzz) and runs each for FUZZ_SECONDS (default 1800 = 30 CPU-minutes on one core) or
# FUZZ_RUNS executions (default 10 million), whichever comes first.
#   FUZZ_HARNESSES="tiff ply"  only these (default: all)
#   FUZZ_JOBS=2                harnesses run side by side (default 1)
#   FUZZ_NICE=19               the harnesses' niceness (default 19: on a shared machine builds go first)
#   FUZZ_TIMEOUT=30            seconds (wall) one input may take before it counts as a hang (default 30:
#                              niced on a loaded machine, 10 s of wall time was under 1 s of CPU; an OME-XML
#                              of 51 610 channels, written and parsed again, took 2.5 s under ASan unloaded)
# The seeds are tests/fuzz/corpus/<name>/ (read only); what a run adds goes to build/fuzz/corpus/<name>/
# and crashes to build/fuzz/artifacts/<name>/: nothing enters the repository unless copied there
# deliberately (a crash: fix it, then keep its input in tests/fuzz/regressions/<name>/). A summary line
# per harness (executions, coverage, crashes) is appended to build/fuzz/summary.txt.
#
# Why clang 16 with __cpp_concepts redefined: libstdc++ 12's <expected> (core/error.hpp's Result) is
# guarded by __cpp_concepts >= 202002L; clang 14 and 16 define 201907L although clang 16 implements what
# <expected> uses of C++20 concepts (conditionally trivial special members, P0848), so the guard is
# lifted for this build only. clang 14 fails on <expected> that way too (docs/reliability.md).
set -eu
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
FUZZ_CPU_SECONDS=${FUZZ_CPU_SECONDS:-1800}
FUZZ_SECONDS=${FUZZ_SECONDS:-$((FUZZ_CPU_SECONDS * 4))}
FUZZ_RUNS=${FUZZ_RUNS:-10000000}
FUZZ_JOBS=${FUZZ_JOBS:-1}
FUZZ_NICE=${FUZZ_NICE:-19}
FUZZ_TIMEOUT=${FUZZ_TIMEOUT:-30}
export FUZZ_CPU_SECONDS FUZZ_SECONDS FUZZ_RUNS FUZZ_NICE FUZZ_TIMEOUT
CXX_FUZZ=${CXX_FUZZ:-clang++-16}
CC_FUZZ=${CC_FUZZ:-clang-16}
ALL="tiff ome_xml ply pcd lzf xyz obj las laz e57 vlp16 apt modbus_map config_yaml json_api"
HARNESSES=${FUZZ_HARNESSES:-$ALL}

# Symbolised reports (function, file, line) when an llvm-symbolizer is installed.
if [ -z "${ASAN_SYMBOLIZER_PATH:-}" ]; then
  for s in llvm-symbolizer-16 llvm-symbolizer-14 llvm-symbolizer; do
    if command -v "$s" >/dev/null 2>&1; then ASAN_SYMBOLIZER_PATH=$(command -v "$s"); export ASAN_SYMBOLIZER_PATH; break; fi
  done
fi

run_one() {
  h=$1
  mkdir -p "build/fuzz/corpus/$h" "build/fuzz/artifacts/$h"
  log="build/fuzz/$h.log"
  set -- "build/fuzz/corpus/$h" "tests/fuzz/corpus/$h"
  [ -d "tests/fuzz/regressions/$h" ] && set -- "$@" "tests/fuzz/regressions/$h"
  timer=""
  [ -x /usr/bin/time ] && timer="/usr/bin/time -f %U+%S -o build/fuzz/$h.cpu"
  start=$(date +%s)
  # shellcheck disable=SC2086
  ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
    $timer nice -n "$FUZZ_NICE" "build/fuzz/fuzz/fuzz_$h" -max_total_time="$FUZZ_SECONDS" -runs="$FUZZ_RUNS" -rss_limit_mb=2048 \
    -malloc_limit_mb=2048 -timeout="$FUZZ_TIMEOUT" -max_len=65536 -print_final_stats=1 \
    -artifact_prefix="build/fuzz/artifacts/$h/" "$@" >"$log" 2>&1 &
  outer=$!
  stopped=""
  # The fuzzer is the process running build/fuzz/fuzz/fuzz_<h> under $outer (time and nice exec into it).
  while kill -0 "$outer" 2>/dev/null; do
    sleep 2
    pid=$(pgrep -n -f "^build/fuzz/fuzz/fuzz_$h " || true)
    [ -n "$pid" ] && [ -r "/proc/$pid/stat" ] || continue
    ticks=$(awk '{ sub(/^.*\) /, ""); print $12 + $13 }' "/proc/$pid/stat" 2>/dev/null || echo 0)
    if [ "$((ticks / $(getconf CLK_TCK)))" -ge "$FUZZ_CPU_SECONDS" ]; then
      stopped=" stopped=cpu_limit"
      kill -INT "$pid" 2>/dev/null || true
      break
    fi
  done
  wait "$outer" && rc=0 || rc=$?
  # Interrupted at the CPU limit, libFuzzer exits 72 after its final statistics: that is the run's end.
  [ -n "$stopped" ] && [ "$rc" -eq 72 ] && rc=0
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  secs=$(($(date +%s) - start))
  last=$(grep -E '^#[0-9]+' "$log" | tail -1)
  cov=$(printf '%s\n' "$last" | sed -n 's/.* cov: \([0-9]*\) .*/\1/p')
  ft=$(printf '%s\n' "$last" | sed -n 's/.* ft: \([0-9]*\) .*/\1/p')
  cpu=$( [ -f "build/fuzz/$h.cpu" ] && tail -n 1 "build/fuzz/$h.cpu" | awk -F+ '{printf "%.0f", $1 + $2}' )
  crashes=$(find "build/fuzz/artifacts/$h" -type f | wc -l)
  line="$(date -u +%FT%TZ) $h: rc=$rc executions=${execs:-?} seconds=${secs:-?} cpu_seconds=${cpu:-?} cov=${cov:-?} ft=${ft:-?} artifacts=$crashes$stopped"
  echo "$line" | tee -a build/fuzz/summary.txt
  return "$rc"
}

if [ "${1:-}" = "--one" ]; then
  run_one "$2"
  exit $?
fi

if ! command -v "$CXX_FUZZ" >/dev/null 2>&1; then
  echo "fuzz: $CXX_FUZZ not found (make fuzz-deps installs clang-16 and libclang-rt-16-dev)" >&2
  exit 2
fi
flags="-U__cpp_concepts -D__cpp_concepts=202002L -Wno-builtin-macro-redefined -Wno-unknown-warning-option -fsanitize=fuzzer-no-link"
cmake -S . -B build/fuzz -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DCMAKE_C_COMPILER="$CC_FUZZ" -DCMAKE_CXX_COMPILER="$CXX_FUZZ" \
  -DCMAKE_CXX_FLAGS="$flags" -DCMAKE_C_FLAGS="-fsanitize=fuzzer-no-link" \
  -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g1 -DNDEBUG" -DCMAKE_C_FLAGS_RELWITHDEBINFO="-O1 -g1 -DNDEBUG" \
  -DLITHOSCAN_SANITIZE=ON -DLITHOSCAN_UNIT_TESTS_ONLY=ON -DLITHOSCAN_WERROR=OFF \
  -DLITHOSCAN_BUILD_BENCHMARKS=OFF -DLITHOSCAN_FUZZ=ON >/dev/null
targets=""
for h in $HARNESSES; do targets="$targets fuzz_$h"; done
# shellcheck disable=SC2086
ninja -C build/fuzz $targets

status=0
if [ "$FUZZ_JOBS" -le 1 ]; then
  for h in $HARNESSES; do run_one "$h" || status=1; done
else
  # shellcheck disable=SC2086
  printf '%s\n' $HARNESSES | xargs -P "$FUZZ_JOBS" -I{} sh -c '"$0" --one {}' "$here/tools/fuzz.sh" || status=1
fi
exit $status
