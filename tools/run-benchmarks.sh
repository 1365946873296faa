#!/usr/bin/env bash
# SPDX-License-Identifier: GPL-3.0-or-later
# `make bench`: every benchmark of BENCHMARKS.md, after `make build` (the Makefile builds first). Each
# suite writes under bench-out/ and prints its table; a suite that fails is reported and the others
# still run. Long: the confocal suite alone is about an hour on 2 shared cores. One suite:
#   tools/run-benchmarks.sh confocal|tunnel|traces|stitch|drivers|acquisition|daemon|console|batch
set -u
cd "$(dirname "$0")/.."
bin=build/release/bin
bench=build/release/bench
mkdir -p bench-out
failed=""

run() {  # name command...
  local name=$1
  shift
  echo "== $name: $*"
  if ! "$@" 2>&1 | tee "bench-out/$name.log"; then failed="$failed $name"; fi
}

suites=("$@")
sel() { [ ${#suites[@]} -eq 0 ] || [[ " ${suites[*]} " == *" $1 "* ]]; }

sel acquisition && run acquisition "$bench/bench_acquisition" --benchmark_repetitions=3
sel daemon && run daemon "$bench/bench_daemon" --slices 200 --format 256 --pollers 50 --streams 10 --interval-ms 100 --repeat 3
sel drivers && run drivers bench/drivers/run.sh
sel confocal && run confocal bench/confocal/run.sh
sel tunnel && run tunnel bench/tunnel/run.sh bench-out/tunnel
sel traces && run traces bench/traces/run.sh bench-out/traces
sel stitch && run stitch bench/stitch/run.sh
sel batch && run batch bench/batch/run.sh 8 3
sel console && run console node bench/console/latency.mjs --lithoscand "$bin/lithoscand" --seconds 8
sel console && run console-camera bench/console/camera.sh 8
sel console && run console-pages node bench/console/consoles.mjs --lithoscand "$bin/lithoscand" --repeat 2 --slices 24
sel console && run console-load node bench/console/load.mjs --lithoscand "$bin/lithoscand" --repeat 5

if [ -n "$failed" ]; then
  echo "benchmarks that failed:$failed (logs in bench-out/)" >&2
  exit 1
fi
