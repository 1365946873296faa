# SPDX-License-Identifier: GPL-3.0-or-later
# The README's two commands: `make demo` and `make test`. Both install the Debian packages first
# (idempotent and quick when they are present), then build with CMake presets.
.PHONY: all deps bench-deps build demo test test-release test-asan bench clean

all: build

deps:
	@./tools/install-deps.sh

bench-deps:
	@./tools/install-deps.sh --bench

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

clean:
	rm -rf build demo-out
