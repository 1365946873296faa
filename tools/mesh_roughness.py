#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""How rough a mesh.ply is at the scale of a voxel: for each vertex, the distance along its normal from
the centroid of its neighbours (the umbrella offset), in lateral voxels. On a smooth surface of radius R
voxels with edges of about a voxel this is about 1 / (4 R) (0.03 at R = 9); a vertex much further from its
neighbours' plane than the decimation's tolerance cannot be removed without moving the surface by about
that much, so the share of vertices above the tolerance bounds what `lithoscan reconstruct --tolerance`
can remove (docs/processing-confocal.md, "Performance").

  tools/mesh_roughness.py OUT/mesh.ply LATERAL_VOXEL_UM [TOLERANCE_VOXELS=0.1]

Reads the PLY with the Python client's reader (clients/python/lithoscan/ply.py); needs vertex normals,
python3-numpy and python3-scipy.
"""
import sys
from pathlib import Path

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "clients" / "python"))
from lithoscan.ply import read_ply  # noqa: E402  (the Python client's reader of Lithoscan's PLY files)


def main():
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    path, voxel = sys.argv[1], float(sys.argv[2])
    tolerance = float(sys.argv[3]) if len(sys.argv) > 3 else 0.1
    ply = read_ply(path)
    vertex, faces = ply["vertex"], ply["face"]
    if "nx" not in vertex:
        raise SystemExit(f"{path}: no vertex normals")
    if not isinstance(faces, np.ndarray) or faces.shape[1] != 3:
        raise SystemExit(f"{path}: faces that are not all triangles")
    p = np.stack([vertex["x"], vertex["y"], vertex["z"]], 1).astype(np.float64)
    n = np.stack([vertex["nx"], vertex["ny"], vertex["nz"]], 1).astype(np.float64)
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    rows = np.concatenate([a, b, c, b, c, a])
    cols = np.concatenate([b, c, a, a, b, c])
    adjacency = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(p), len(p)))
    adjacency.data[:] = 1.0  # each neighbour once, however many faces it shares
    degree = np.asarray(adjacency.sum(1)).ravel()
    used = degree > 0
    centroid = (adjacency @ p)[used] / degree[used, None]
    offset = np.abs(np.einsum("ij,ij->i", p[used] - centroid, n[used])) / voxel
    print(f"{path}: {len(p)} vertices, {len(faces)} faces")
    print("umbrella offset along the normal, lateral voxels: p50 {:.3f}, p75 {:.3f}, p90 {:.3f}".format(
        *np.percentile(offset, [50, 75, 90])))
    print(f"vertices further than {tolerance} voxel from their neighbours' plane: {100 * np.mean(offset > tolerance):.1f} %")


if __name__ == "__main__":
    main()
