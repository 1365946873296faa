#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
# Peers of the surface stage, in the same run: Open3D's screened Poisson reconstruction and ball pivoting on
# the oriented points of a lithoscan model (the marching-cubes vertices with their normals, mesh.ply of
# DIR), timed over REPS repetitions (median). Also the distance of each peer surface to ours (Open3D
# RaycastingScene, from 200,000 points sampled uniformly on the peer's surface), a plausibility check
# rather than accuracy (our metrics need the analytic truth). Poisson at depth 10 takes minutes: REPS 1
# is the default.
# Usage: peers.py DIR [REPS]
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d

d = Path(sys.argv[1])
reps = int(sys.argv[2]) if len(sys.argv) > 2 else 1
report = json.loads((d / "report.json").read_text())
voxel = report["stack"]["voxel_size_um"][0]
stages = {s["name"]: s["seconds"] for s in report["stages"]}
ours = o3d.io.read_triangle_mesh(str(d / "mesh.ply"))
pcd = o3d.geometry.PointCloud(ours.vertices)
pcd.normals = ours.vertex_normals
print(f"# {len(pcd.points)} oriented points from {d}/mesh.ply, lateral voxel {voxel:.3f} um, Open3D {o3d.__version__}", file=sys.stderr)

scene = o3d.t.geometry.RaycastingScene()
scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(ours))


def to_ours(mesh):
    if len(mesh.triangles) == 0:
        return float("nan"), float("nan")
    v = np.asarray(mesh.sample_points_uniformly(200_000).points, dtype=np.float32)
    dist = scene.compute_distance(o3d.core.Tensor(v)).numpy()
    return float(np.median(dist)), float(np.percentile(dist, 95))


def timed(fn):
    times, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


peers = {
    "open3d-poisson-depth9": lambda: o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=9)[0],
    "open3d-ball-pivoting-r1.5-3vox": lambda: o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(
        pcd, o3d.utility.DoubleVector([1.5 * voxel, 3.0 * voxel])),
}
print("method\tseconds_median\ttriangles\tmedian_dist_to_ours_um\tp95_dist_to_ours_um")
mc_s = stages.get("marching_cubes", float("nan"))
print(f"lithoscan-mc (report, consume + finish)\t{mc_s:.3f}\t{report['counts']['faces']}\t0\t0")
for name, fn in peers.items():
    s, mesh = timed(fn)
    med, p95 = to_ours(mesh)
    print(f"{name}\t{s:.3f}\t{len(mesh.triangles)}\t{med:.3f}\t{p95:.3f}", flush=True)
