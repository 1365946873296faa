#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""How rough a mesh.ply is at the scale of a voxel: for each vertex, the distance along its normal from
the centroid of its neighbours (the umbrella offset), in lateral voxels. On a smooth surface of radius R
voxels with edges of about a voxel this is about 1 / (4 R) (0.03 at R = 9); a vertex much further from its
neighbours' plane than the decimation's tolerance cannot be removed without moving the surface by about
that much, so the share of vertices above the tolerance bounds what `lithoscan reconstruct --tolerance`
can remove (docs/processing-confocal.md, "Performance").

  tools/mesh_roughness.py OUT/mesh.ply LATERAL_VOXEL_UM [TOLERANCE_VOXELS=0.1]

Reads the binary little-endian PLY that lithoscan writes (float x y z nx ny nz, uchar colours optional,
triangles as uchar-counted int lists). Needs python3-numpy and python3-scipy.
"""
import sys

import numpy as np
import scipy.sparse as sp

PLY_TYPES = {"float": "<f4", "double": "<f8", "uchar": "u1", "int": "<i4", "uint": "<u4"}


def read_ply(path):
    with open(path, "rb") as f:
        header = []
        while True:
            line = f.readline()
            if not line:
                raise SystemExit(f"{path}: no end_header")
            header.append(line.decode("ascii").strip())
            if header[-1] == "end_header":
                break
        if "format binary_little_endian 1.0" not in header:
            raise SystemExit(f"{path}: not a binary little-endian PLY")
        vertices = faces = 0
        props, element = [], None
        for line in header:
            words = line.split()
            if words[:1] == ["element"]:
                element = words[1]
                if element == "vertex":
                    vertices = int(words[2])
                elif element == "face":
                    faces = int(words[2])
            elif words[:1] == ["property"] and element == "vertex":
                props.append((words[2], PLY_TYPES[words[1]]))
        vertex = np.frombuffer(f.read(vertices * np.dtype(props).itemsize), dtype=np.dtype(props))
        face = np.frombuffer(f.read(faces * 13), dtype=np.dtype([("n", "u1"), ("i", "<i4", 3)]))
    if faces and not np.all(face["n"] == 3):
        raise SystemExit(f"{path}: faces that are not triangles")
    return vertex, face["i"]


def main():
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    path, voxel = sys.argv[1], float(sys.argv[2])
    tolerance = float(sys.argv[3]) if len(sys.argv) > 3 else 0.1
    vertex, faces = read_ply(path)
    if "nx" not in vertex.dtype.names:
        raise SystemExit(f"{path}: no vertex normals")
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
