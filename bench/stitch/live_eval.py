#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Figures of one `lithoscan acquire` tile-scan run for bench/stitch/live.sh: the acquisition rate
(slices stored between the first and the last slice event of events.jsonl, per second), and with the
stitch step: the time from the last slice stored to the fused mosaic ready (the newest file of
results/stitch/, report.json written last), report.json's timings, and the refined positions against
truth.json (relative to tile 0, in pixels)."""
import json
import os
import sys

run = sys.argv[1]
times = []
with open(os.path.join(run, "events.jsonl")) as f:
    for line in f:
        d = json.loads(line)
        data = d.get("doc", d).get("data") if isinstance(d.get("doc", d), dict) else None
        if isinstance(data, dict) and "stored_unix_us" in data:
            times.append(data["stored_unix_us"] / 1e6)
out = {"run": run, "slices": len(times)}
if len(times) > 1:
    out["acquisition_s"] = times[-1] - times[0]
    out["slices_per_s"] = (len(times) - 1) / (times[-1] - times[0])
res = os.path.join(run, "results", "stitch")
if os.path.isdir(res):
    newest = 0.0
    for root, _, files in os.walk(res):
        for n in files:
            newest = max(newest, os.stat(os.path.join(root, n)).st_mtime)
    out["last_tile_to_fused_s"] = newest - times[-1]
    with open(os.path.join(res, "report.json")) as f:
        rep = json.load(f)
    out["step_seconds"] = rep["seconds"]
    out["fused_px"] = rep["fused"]["size_px"]
    out["links"] = len(rep["links"])
    out["links_dropped"] = rep["links_dropped"]
    px = rep["voxel_um"][0]
    refined = {}
    with open(os.path.join(res, "positions.csv")) as f:
        next(f)
        for line in f:
            name, x, y, _ = line.strip().split(",")
            refined[name] = (float(x), float(y))
    with open(os.path.join(run, "truth.json")) as f:
        truth = {t["file"]: t for t in json.load(f)["tiles"]}
    t0 = truth["tiles/t000_tile000.ome.tif"]
    r0 = refined["tiles/t000_tile000.ome.tif"]
    err, nominal = [], []
    for name, r in refined.items():
        t = truth[name]
        for a in range(2):
            want = t["true_um"][a] - t0["true_um"][a]
            err.append(abs((r[a] - r0[a]) - want) / px)
            nominal.append(abs((t["nominal_um"][a] - t0["nominal_um"][a]) - want) / px)
    out["worst_error_px"] = max(err)
    out["rms_error_px"] = (sum(e * e for e in err) / len(err)) ** 0.5
    out["nominal_worst_px"] = max(nominal)
print(json.dumps(out))
