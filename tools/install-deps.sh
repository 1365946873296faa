#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# Installs the Debian 12 packages Lithoscan builds and tests with. Idempotent: when every
# package is already present it only runs dpkg-query and returns within a second.
set -eu

PACKAGES="build-essential cmake ninja-build ccache pkg-config git
libeigen3-dev libspdlog-dev libfmt-dev libtiff-dev libpng-dev libsqlite3-dev sqlite3
nlohmann-json3-dev libyaml-cpp-dev libcli11-dev libcpp-httplib-dev
libdxflib-dev python3-ezdxf
libpcl-dev libcgal-dev libopencv-dev libopencv-contrib-dev
libaravis-dev aravis-tools libmodbus-dev libv4l-dev libusb-1.0-0-dev
libgtest-dev libgmock-dev libbenchmark-dev iproute2 procps curl
python3-tifffile python3-jsonschema python3-numpy python3-yaml python3-setuptools python3-venv
libsystemd-dev libpugixml-dev libblosc-dev libzstd-dev python3-zarr python3-numcodecs libfftw3-dev
libproj-dev proj-data
chromium libjs-three slurm-wlm munge"

# The console's browser tests: node and npm (Debian's, unless a node with npm is already installed).
if ! command -v npm >/dev/null 2>&1; then
  PACKAGES="$PACKAGES nodejs npm"
fi

# Peers for side-by-side benchmarks only (make bench-deps).
if [ "${1:-}" = "--bench" ]; then
  PACKAGES="$PACKAGES python3-open3d cloudcompare hyperfine xvfb python3-skimage fio"
fi

# The libFuzzer build of make fuzz only (make test replays the fuzz corpus without clang).
if [ "${1:-}" = "--fuzz" ]; then
  PACKAGES="$PACKAGES clang-16 libclang-rt-16-dev"
fi

missing=""
for p in $PACKAGES; do
  status=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
  case "$status" in
    "install ok installed") ;;
    *) missing="$missing $p" ;;
  esac
done

# puppeteer-core for tests/browser, at the version package-lock.json pins, in tests/browser/node_modules.
browser_tools() {
  here=$(cd "$(dirname "$0")/.." && pwd)
  if [ ! -d "$here/tests/browser/node_modules/puppeteer-core" ] && command -v npm >/dev/null 2>&1; then
    echo "lithoscan: installing the browser-test tools (npm ci in tests/browser)" >&2
    (cd "$here/tests/browser" && npm ci --no-audit --no-fund --ignore-scripts >/dev/null) ||
      echo "lithoscan: npm ci failed: the browser tests will skip" >&2
  fi
}

if [ -z "$missing" ]; then
  browser_tools
  exit 0
fi

echo "lithoscan: installing Debian packages:$missing" >&2
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
# shellcheck disable=SC2086
$SUDO apt-get install -y -qq --no-install-recommends $missing >/dev/null
browser_tools
