# SPDX-License-Identifier: GPL-3.0-or-later
# The README's two commands: `make demo` and `make test`. Both install the Debian packages first
# (idempotent and quick when they are present), then build with CMake presets.
.PHONY: all deps bench-deps fuzz-deps build demo test test-release test-asan bench fuzz soak clean

all: build

deps:
	@./tools/install-deps.sh

bench-deps:
	@./tools/install-deps.sh --bench

fuzz-deps:
	@./tools/install-deps.sh --fuzz

build: deps
	cmake --preset release -DLITHOSCAN_BUILD_BENCHMARKS=ON
	cmake --build --preset release

demo: build
	./tools/demo.sh

test: deps test-release test-asan

# The test build leaves out the benchmarks (their PCL/CGAL peers cost minutes of CI); `make build`,
# `make demo` and `make bench` build them in the same tree.
test-release:
	cmake --preset release -DLITHOSCAN_BUILD_BENCHMARKS=OFF
	cmake --build --preset release
	ctest --preset release

test-asan:
	cmake --preset asan
	cmake --build --preset asan
	ctest --preset asan

bench: bench-deps build
	./tools/run-benchmarks.sh

# The coverage-guided fuzzers (clang 16 libFuzzer + ASan/UBSan in build/fuzz), FUZZ_CPU_SECONDS of CPU each
# (default 1800) or 10 million executions; FUZZ_HARNESSES="tiff las" for some. docs/reliability.md, "Fuzzing".
fuzz: fuzz-deps
	./tools/fuzz.sh

# The soak (tools/soak.py): SOAK_RUNS (default 500) mixed runs on the simulators with random faults and
# daemon restarts (SIGTERM, kill -9), then the checks; resources must stay within 5 %. Its work folder
# and summary are in build/soak/. docs/reliability.md, "Soak".
SOAK_RUNS ?= 500
soak: deps
	cmake --preset release -DLITHOSCAN_BUILD_BENCHMARKS=OFF
	cmake --build --preset release --target lithoscand lithoscan-modbus-sim lithoscan-vlp16-sim
	rm -rf build/soak
	/usr/bin/python3 tools/soak.py --lithoscand build/release/bin/lithoscand --runs $(SOAK_RUNS) --check-resources \
	  --work build/soak --summary build/soak/summary.json

clean:
	rm -rf build demo-out
