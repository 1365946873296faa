#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
# The stitch step's fused mosaic read by independent readers: fused.ome.zarr by python3-zarr (NGFF 0.4
# multiscales, level 0 of shape t, c, z, y, x) equal to fused.ome.tif read by tifffile, voxel for voxel.
# Usage: stitch_zarr_check.py RESULTS_DIR (results/stitch/ of a run). Prints the shape; exits 1 on a
# difference, 77 (skipped) when zarr or tifffile is not installed.
import json
import os
import sys

try:
    import numpy as np
    import tifffile
    import zarr
except ImportError as e:
    print(f"{e}: skipping (apt-get install python3-zarr python3-numcodecs python3-tifffile)")
    sys.exit(77)

folder = sys.argv[1]
group = zarr.open_group(os.path.join(folder, "fused.ome.zarr"), mode="r")
attrs = group.attrs.asdict()
ms = attrs["multiscales"][0]
axes = [a["name"] for a in ms["axes"]]
if axes != ["t", "c", "z", "y", "x"]:
    sys.exit(f"axes {axes}")
level0 = np.asarray(group[ms["datasets"][0]["path"]][:])
with tifffile.TiffFile(os.path.join(folder, "fused.ome.tif")) as t:
    tif = t.series[0].asarray()
tif = tif.reshape(level0.shape[2:])  # z, y, x (one channel)
if level0.shape[:2] != (1, 1):
    sys.exit(f"zarr shape {level0.shape}: expected one time point and one channel")
if not np.array_equal(level0[0, 0], tif):
    diff = np.count_nonzero(level0[0, 0] != tif)
    sys.exit(f"fused.ome.zarr differs from fused.ome.tif in {diff} voxels")
if int(tif.max()) == 0:
    sys.exit("the fused mosaic is empty")
print(json.dumps({"shape_zyx": list(tif.shape), "levels": len(ms["datasets"]), "max": int(tif.max())}))
