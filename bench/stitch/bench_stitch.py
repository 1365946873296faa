#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Benchmark of `lithoscan stitch` (issue 21) for BENCHMARKS.md.

  make    DIR [--grid 5] [--size 512] [--depth 80] [--overlap 102] [--error-um 20] [--seed 1]
          a synthetic textured volume (band-limited noise at two scales, a rock-like grain), cut into a
          grid of tiles at true positions = nominal + stage errors uniform in +-error-um per axis (xy
          pixel 1 um, z step 2 um; fractional positions by linear interpolation), Gaussian noise on each
          tile; OME-TIFFs (tifffile) with Plane PositionX/Y/Z = the nominal stage positions, truth.json.
  eval    DIR OUT  positions.csv of `lithoscan stitch` against truth.json (after removing the mean
          translation: the absolute place is not observable; tile 0 is anchored at its nominal place),
          the naive mosaic (nominal positions) as the baseline, the pairwise shifts of report.json
          against the truth, and scikit-image's phase_cross_correlation on the same pairs (the same
          windows: the nominal overlap boxes), accuracy and time.
"""
import json
import os
import sys
import time

import numpy as np

PX_UM = 1.0
DZ_UM = 2.0


def make(d, grid=5, size=512, depth=80, overlap=102, error_um=20.0, seed=1):
    from scipy import ndimage
    import tifffile

    rng = np.random.default_rng(seed)
    os.makedirs(d, exist_ok=True)
    step = size - overlap
    margin_xy = int(np.ceil(error_um / PX_UM)) + 4
    margin_z = int(np.ceil(error_um / DZ_UM)) + 4
    nx = (grid - 1) * step + size + 2 * margin_xy
    nz = depth + 2 * margin_z
    t0 = time.time()
    # Grains: coarse noise smoothed and upsampled; detail: fine noise smoothed; a threshold-like
    # contrast gives rock-like boundaries.
    coarse = ndimage.gaussian_filter(rng.standard_normal((nz // 4 + 2, nx // 8 + 2, nx // 8 + 2)).astype(np.float32), 1.0)
    vol = ndimage.zoom(coarse, (4, 8, 8), order=1)[:nz, :nx, :nx]
    vol = np.tanh(3.0 * vol / vol.std()).astype(np.float32)
    fine = rng.standard_normal((nz, nx, nx)).astype(np.float32)
    ndimage.gaussian_filter(fine, (1.0, 1.5, 1.5), output=fine)
    vol += 0.5 * fine / fine.std()
    del fine
    vol = (20000 + 8000 * vol).astype(np.float32)
    print(f"volume {nx} x {nx} x {nz} in {time.time() - t0:.1f} s", file=sys.stderr)
    tiles = []
    for r in range(grid):
        for c in range(grid):
            nominal = np.array([c * step * PX_UM, r * step * PX_UM, 0.0])
            err = rng.uniform(-error_um, error_um, 3)
            true = nominal + err
            # Voxel origin of the tile in the volume (fractional).
            o = np.array([true[2] / DZ_UM + margin_z, true[1] / PX_UM + margin_xy, true[0] / PX_UM + margin_xy])
            i0 = np.floor(o).astype(int)
            frac = o - i0
            block = vol[i0[0]:i0[0] + depth + 1, i0[1]:i0[1] + size + 1, i0[2]:i0[2] + size + 1]
            tile = ndimage.shift(block, -frac, order=1, mode="nearest")[:depth, :size, :size]
            tile = tile + rng.normal(0, 600, tile.shape).astype(np.float32)
            tile = np.clip(np.rint(tile), 0, 65535).astype(np.uint16)
            name = f"tile_r{r}_c{c}.ome.tif"
            meta = {
                "axes": "ZYX",
                "PhysicalSizeX": PX_UM, "PhysicalSizeXUnit": "µm",
                "PhysicalSizeY": PX_UM, "PhysicalSizeYUnit": "µm",
                "PhysicalSizeZ": DZ_UM, "PhysicalSizeZUnit": "µm",
                "Plane": {
                    "PositionX": [float(nominal[0])] * depth, "PositionXUnit": ["µm"] * depth,
                    "PositionY": [float(nominal[1])] * depth, "PositionYUnit": ["µm"] * depth,
                    "PositionZ": [float(nominal[2] + k * DZ_UM) for k in range(depth)], "PositionZUnit": ["µm"] * depth,
                },
            }
            tifffile.imwrite(os.path.join(d, name), tile, ome=True, metadata=meta, photometric="minisblack")
            tiles.append({"file": name, "nominal_um": nominal.tolist(), "true_um": true.tolist()})
    with open(os.path.join(d, "truth.json"), "w") as f:
        json.dump({"px_um": PX_UM, "dz_um": DZ_UM, "size": size, "depth": depth, "overlap": overlap,
                   "error_um": error_um, "tiles": tiles}, f, indent=1)
    print(f"{len(tiles)} tiles in {time.time() - t0:.1f} s", file=sys.stderr)


def rms_after_mean(err):
    err = err - err.mean(axis=0)
    return np.sqrt((err ** 2).mean(axis=0)), np.abs(err).max(axis=0)


def evaluate(d, out):
    import tifffile
    from skimage.registration import phase_cross_correlation

    truth = json.load(open(os.path.join(d, "truth.json")))
    scale = np.array([truth["px_um"], truth["px_um"], truth["dz_um"]])
    by_name = {t["file"]: t for t in truth["tiles"]}
    refined = {}
    for line in open(os.path.join(out, "positions.csv")).read().splitlines()[1:]:
        f, x, y, z = line.split(",")
        refined[os.path.basename(f)] = np.array([float(x), float(y), float(z)])
    names = [t["file"] for t in truth["tiles"]]
    true = np.array([by_name[n]["true_um"] for n in names]) / scale
    nominal = np.array([by_name[n]["nominal_um"] for n in names]) / scale
    ours = np.array([refined[n] for n in names]) / scale
    res = {}
    for label, pos in (("ours", ours), ("naive", nominal)):
        rms, mx = rms_after_mean(pos - true)
        res[label] = {"rms_px": rms.tolist(), "max_px": mx.tolist()}
    report = json.load(open(os.path.join(out, "report.json")))
    res["ours"]["seconds"] = report["seconds"]
    res["ours"]["links"] = len(report["links"])
    res["ours"]["dropped"] = report["links_dropped"]
    # Pairwise: ours (report.json) and scikit-image on the same windows.
    files = [os.path.basename(t["file"]) for t in report["tiles"]]
    idx = [names.index(f) for f in files]
    stacks = {}

    def stack(i):
        if i not in stacks:
            stacks[i] = tifffile.imread(os.path.join(d, names[i])).astype(np.float32)
        return stacks[i]

    pe_ours, pe_sk, sk_seconds = [], [], 0.0
    size = np.array([truth["size"], truth["size"], truth["depth"]], dtype=float)
    for link in report["links"]:
        a, b = idx[link["a"]], idx[link["b"]]
        tr = true[b] - true[a]
        nom = nominal[b] - nominal[a]
        pe_ours.append(nom + np.array(link["shift_px"]) - tr)
        lo = np.maximum(nominal[a], nominal[b])
        hi = np.minimum(nominal[a] + size, nominal[b] + size)
        oa = np.round(lo - nominal[a]).astype(int)
        ob = np.round(lo - nominal[b]).astype(int)
        n = np.floor(hi - lo).astype(int)
        n = np.minimum(n, np.minimum(size.astype(int) - oa, size.astype(int) - ob))
        wa = stack(a)[oa[2]:oa[2] + n[2], oa[1]:oa[1] + n[1], oa[0]:oa[0] + n[0]]
        wb = stack(b)[ob[2]:ob[2] + n[2], ob[1]:ob[1] + n[1], ob[0]:ob[0] + n[0]]
        t0 = time.time()
        shift, _, _ = phase_cross_correlation(wa, wb, upsample_factor=10)
        sk_seconds += time.time() - t0
        s = np.array([shift[2], shift[1], shift[0]])  # zyx -> xyz; b(x) = a(x + s)
        pe_sk.append((oa - ob) + s - tr)
    for label, pe, secs in (("ours_pairs", pe_ours, report["seconds"]["register"]), ("skimage_pairs", pe_sk, sk_seconds)):
        pe = np.array(pe)
        res[label] = {"rms_px": np.sqrt((pe ** 2).mean(axis=0)).tolist(), "max_px": np.abs(pe).max(axis=0).tolist(),
                      "over_1px": int((np.abs(pe) > 1).any(axis=1).sum()), "pairs": len(pe), "seconds": secs}
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "make":
        kw = {}
        args = sys.argv[3:]
        for k, v in zip(args[::2], args[1::2]):
            key = k.lstrip("-").replace("-", "_")
            kw[key] = float(v) if key == "error_um" else int(v)
        make(sys.argv[2], **kw)
    elif len(sys.argv) == 4 and sys.argv[1] == "eval":
        evaluate(sys.argv[2], sys.argv[3])
    else:
        print(__doc__)
        sys.exit(2)
