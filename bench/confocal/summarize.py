#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
# Summarises lithoscan reconstruct runs for BENCHMARKS.md: one TSV row per run folder (report.json, and the
# /usr/bin/time -v log written beside it as time.txt), or the median over repetitions with --median.
# Usage: summarize.py [--median] LABEL=DIR[,DIR...] ...
import json
import re
import statistics
import sys
from pathlib import Path


def cpu_v(path):
    """User + system CPU seconds from a /usr/bin/time -v log."""
    try:
        text = Path(path).read_text()
    except OSError:
        return float("nan")
    u = re.search(r"User time \(seconds\): (\S+)", text)
    s = re.search(r"System time \(seconds\): (\S+)", text)
    return float(u.group(1)) + float(s.group(1)) if u and s else float("nan")


def time_v(path):
    """Wall seconds and peak RSS (MB) from a /usr/bin/time -v log."""
    wall = rss = float("nan")
    try:
        text = Path(path).read_text()
    except OSError:
        return wall, rss
    m = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (\S+)", text)
    if m:
        parts = [float(p) for p in m.group(1).split(":")]
        wall = sum(p * 60 ** i for i, p in enumerate(reversed(parts)))
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    if m:
        rss = int(m.group(1)) / 1024.0
    return wall, rss


def row(d):
    d = Path(d)
    r = json.loads((d / "report.json").read_text())
    wall, rss = time_v(d.parent / (d.name + ".time"))
    st = {s["name"]: s["seconds"] for s in r["stages"]}
    q, s, m = r["quality"], r["streaming"], r.get("metrics") or {}
    vox = r["stack"]["voxel_size_um"]
    out = {
        "stack": f'{r["stack"]["width"]}x{r["stack"]["height"]}x{r["stack"]["slices"]}',
        "voxel_um": f"{vox[0]:.3f}",
        "wall_s": wall, "cpu_s": cpu_v(d.parent / (d.name + ".time")), "rss_MB": rss, "PT_s": r["PT_s"], "input_s": r["input_s"],
        "consume_ms_slice": s["consume_ms_per_slice"], "consume_ms_max": s["consume_ms_max"], "finish_s": s["finish_s"],
        "faces": r["counts"]["faces"], "min_angle": q["min_angle_deg"], "mean_min_angle": q["mean_min_angle_deg"],
        "lt10": 100 * q["share_min_angle_below_10deg"], "lt20": 100 * q["share_min_angle_below_20deg"],
        "mean_aspect": q["mean_aspect_ratio"], "p99_aspect": q["p99_aspect_ratio"], "nonmanifold": q["non_manifold_edges"],
        "holes_before": (r.get("holes") or {}).get("holes_before", 0), "holes_after": (r.get("holes") or {}).get("holes_after", 0),
        "porosity": 100 * r["segmentation"]["porosity"],
    }
    for k in ("segmentation", "marching_cubes", "point_cloud", "triangulation", "hole_filling", "subdivision", "optimization", "texture", "writing"):
        if k in st:
            out[k + "_s"] = st[k]
    dec = r.get("decimation")
    if dec:
        # Issue 23: the decimated model beside its full resolution.
        out.update({"cpu_s": cpu_v(d.parent / (d.name + ".time")), "full_faces": r["counts"]["full_resolution_faces"],
                    "face_ratio": dec["face_ratio"], "decimation_s": st.get("decimation", float("nan")),
                    "blocks": dec.get("blocks", 1), "hausdorff_um": dec["hausdorff_um"]["symmetric_max"],
                    "tolerance_um": dec["tolerance_um"]})
    if m:
        out.update({"RA": 100 * m["RA"], "MC": 100 * m["MC"], "GE_um": m["GE_um"], "GE_vox": m["GE_um"] / vox[0],
                    "P": m["precision"], "R": m["recall"], "F": m["f_score"], "metrics_s": r["metrics_s"]})
    return out


def fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def main(argv):
    median = "--median" in argv
    rows = []
    for arg in (a for a in argv if a != "--median"):
        label, _, dirs = arg.partition("=")
        runs = [row(x) for x in dirs.split(",") if (Path(x) / "report.json").exists()]
        if not runs:
            print(f"{label}\tmissing", file=sys.stderr)
            continue
        if median:
            merged = dict(runs[0])
            for k, v in runs[0].items():
                if isinstance(v, (int, float)):
                    merged[k] = statistics.median(r[k] for r in runs)
            merged["n"] = len(runs)
            runs = [merged]
        for r in runs:
            rows.append({"label": label, **r})
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    print("\t".join(keys))
    for r in rows:
        print("\t".join(fmt(r.get(k, "")) for k in keys))


if __name__ == "__main__":
    main(sys.argv[1:])
