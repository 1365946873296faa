#!/bin/sh
# SPDX-License-Identifier: GPL-3.0-or-later
# Reproduces the "Lining thickness" row of BENCHMARKS.md (a release build; the peer needs `make bench-deps`):
#   bench/thickness/run.sh [OUT_DIR] [N_BEFORE] [N_AFTER]     (default bench-out/thickness, 10 M + 10 M points)
# 1. make_clouds.py: BEFORE and AFTER on the example design with a known lining (3 mm noise);
# 2. `lithoscan thickness` on them, timed (wall time and peak RSS), the error against the true thickness;
# 3. the peer beside it on the same files: Open3D's compute_point_cloud_distance (AFTER to BEFORE, nearest
#    neighbour, unsigned) through /usr/bin/python3, its wall time including the reads (PEER=0 skips it).
set -eu
out=${1:-bench-out/thickness}
nb=${2:-10000000}
na=${3:-10000000}
bin=build/release/bin
mkdir -p "$out"
log() { echo "bench/thickness: $*" >&2; }
if [ ! -f "$out/after.ply" ] || [ "$(cat "$out/n.txt" 2>/dev/null)" != "$nb $na" ]; then
  log "writing $nb + $na points"
  /usr/bin/python3 bench/thickness/make_clouds.py "$out" "$nb" "$na"
  echo "$nb $na" > "$out/n.txt"
fi
log "lithoscan thickness"
rm -rf "$out/result"
/usr/bin/time -f "%e %M %U %S" -o "$out/time.txt" $bin/lithoscan thickness "$out/before.ply" "$out/after.ply" \
  --design config/designs/example-circular.yaml --min-thickness 0.08 --quiet --out "$out/result" > "$out/stdout.txt"
cat "$out/stdout.txt"
/usr/bin/python3 - "$out" <<'PY'
import json, struct, sys
import numpy as np
out = sys.argv[1]
wall, rss, usr, sys_ = open(out + "/time.txt").read().split()
r = json.load(open(out + "/result/report.json"))
print(f"lithoscan thickness: {r['counts']['before_input'] + r['counts']['after_input']} points "
      f"({r['counts']['before_input']} BEFORE + {r['counts']['after_input']} AFTER), wall {float(wall):.1f} s (CPU {float(usr) + float(sys_):.1f} s), peak RSS {int(rss) // 1024} MB; "
      f"timings {json.dumps(r['timings_s'])}")
# Error against the truth: thickness.ply keeps AFTER's order for the points it measured; match them by position.
d = open(out + "/result/thickness.ply", "rb").read()
h = d.index(b"end_header\n") + 11
head = d[:h].decode("latin1").split("\n")
props = [w.split()[1:] for w in head if w.startswith("property")]
dt = np.dtype([(name, {"float": "<f4", "double": "<f8", "uchar": "u1"}[t]) for t, name in props])
n = int([w for w in head if w.startswith("element vertex")][0].split()[2])
v = np.frombuffer(d, dtype=dt, count=n, offset=h)
a = open(out + "/after.ply", "rb").read()
ha = a.index(b"end_header\n") + 11
after = np.frombuffer(a, dtype="<f4", offset=ha).reshape(-1, 3)
truth = np.load(out + "/truth.npy")
bits = lambda x: np.asarray(x, "<f4").view("<u4").astype(np.uint64)
ka = (bits(after[:, 0]) << np.uint64(32)) | bits(after[:, 1]); order = np.argsort(ka, kind="stable")
kt = (bits(v["x"]) << np.uint64(32)) | bits(v["y"]); pos = np.clip(np.searchsorted(ka[order], kt), 0, len(order) - 1)
ok = (ka[order][pos] == kt) & (after[order][pos][:, 2] == np.asarray(v["z"], "<f4"))
err = v["thickness"][ok] - truth[order][pos][ok]
print(f"  thickness error against the truth: RMS {np.sqrt(np.mean(err.astype(np.float64) ** 2)) * 1000:.2f} mm over {ok.sum()} points "
      f"(noise 3 mm on each cloud); area below 0.08 m {r['areas_m2']['below_min']:.3f} m2 (patch 1.5 x 1.2 = 1.8 m2)")
PY
log "Open3D compute_point_cloud_distance"
if [ "${PEER:-1}" != 1 ]; then
  echo "Open3D: skipped (PEER=0)"
elif /usr/bin/python3 -c "import open3d" 2>/dev/null; then
  /usr/bin/python3 - "$out" <<'PY'
import sys, time
import numpy as np
import open3d as o3d
out = sys.argv[1]
t0 = time.time()
b = o3d.io.read_point_cloud(out + "/before.ply"); a = o3d.io.read_point_cloud(out + "/after.ply")
t1 = time.time()
dist = np.asarray(a.compute_point_cloud_distance(b))
t2 = time.time()
print(f"Open3D {o3d.__version__} compute_point_cloud_distance: {len(a.points)} AFTER to {len(b.points)} BEFORE points, "
      f"read {t1 - t0:.1f} s + distance {t2 - t1:.1f} s = {t2 - t0:.1f} s; mean distance {dist.mean() * 1000:.1f} mm (unsigned, nearest point, not along the normal)")
PY
else
  echo "Open3D: not installed (make bench-deps installs python3-open3d)"
fi
