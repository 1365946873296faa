#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# The console's live view on config/camera-confocal.yaml with Aravis's fake camera (issue 18's target:
# >= 20 frames/s shown at 512 x 512): bench/console/latency.mjs with --profile, the Modbus controller
# simulator on the profile's port, all inside a network namespace of its own (unshare -rn, loopback
# only), so that no GigE Vision discovery Aravis may try can leave the machine. From the repository
# root after building lithoscand and lithoscan-modbus-sim:
#   bench/console/camera.sh [SECONDS]
set -eu
SECONDS_LIVE=${1:-8}
BIN=${BIN:-build/release/bin}
if [ -z "${LITHOSCAN_IN_NETNS:-}" ]; then
  if unshare -rn true 2>/dev/null; then exec env LITHOSCAN_IN_NETNS=1 unshare -rn "$0" "$@"; fi
  echo "skipped: needs a network namespace (unshare -rn) for Aravis's fake camera" >&2
  exit 77
fi
ip link set lo up
work=$(mktemp -d)
trap 'kill "$sim" 2>/dev/null || true; rm -rf "$work"' EXIT
# The register description by its path in this tree (the profile names it relative to config/).
sed "s|description: modbus/|description: $(pwd)/config/modbus/|" config/camera-confocal.yaml > "$work/profile.yaml"
"$BIN/lithoscan-modbus-sim" --description config/modbus/example-controller.yaml --port 1502 >"$work/sim.log" 2>&1 &
sim=$!
sleep 0.5
node bench/console/latency.mjs --lithoscand "$BIN/lithoscand" --profile "$work/profile.yaml" --seconds "$SECONDS_LIVE"
