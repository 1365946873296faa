#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
# Lithoscan's OME-Zarr read by an independent reader (python3-zarr and numcodecs, Debian's), against the
# OME-TIFF of the same run read by tifffile:
#  1. a simulated z-stack with `output: [ome-tiff, ome-zarr]`: NGFF 0.4 metadata (axes, units, scale
#     transforms, omero channels), the shape of every level, level 0 equal to the OME-TIFF and every
#     lower level equal to the 2 x 2 mean (rounded) of the one above;
#  2. the same plan at real timing: while it runs, every chunk file present is decoded and the arrays
#     are read as zarr describes them; then kill -9, `acquire --resume`, and the resumed stack equals the
#     uninterrupted one, and every chunk seen during the run equals the final data;
#  3. `lithoscan inspect` and `lithoscan reconstruct` read the OME-Zarr.
# Exits 77 (skipped) when zarr, numcodecs or tifffile is not installed.
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

try:
    import numcodecs
    import numpy as np
    import tifffile
    import zarr
except ImportError as e:
    print(f"{e}: skipping (apt-get install python3-zarr python3-numcodecs python3-tifffile)")
    sys.exit(77)

cli = sys.argv[1]
SLICES = 40
W, H = 100, 80
CHANNELS = ["fluorescence", "reflection", "transmission"]
OME = "{http://www.openmicroscopy.org/Schemas/OME/2016-06}"


def plan(folder, time_scale):
    path = os.path.join(folder, f"plan-{time_scale}.yaml")
    with open(path, "w") as f:
        f.write(f"""kind: zstack
name: zarr-interop
settings: {{objective: 20x, laser_nm: 488, format: {W}x{H}, scan_hz: 400, bit_depth: 16,
           channels: [{", ".join(CHANNELS)}]}}
zstack: {{start_um: 0.0, step_um: 1.0, slices: {SLICES}}}
time_scale: {time_scale}
output: [ome-tiff, ome-zarr]
""")
    return path


def tiff_czyx(folder):
    with tifffile.TiffFile(os.path.join(folder, "stack.ome.tif")) as t:
        series = t.series[0]
        assert series.axes == "ZCYX", series.axes
        return np.ascontiguousarray(series.asarray().transpose(1, 0, 2, 3))


def halve(a):
    """The 2 x 2 mean over the last two axes, rounded to nearest, odd edges averaging what they have."""
    h, w = a.shape[-2:]
    a = a.astype(np.uint64)
    ph, pw = h % 2, w % 2
    pad = [(0, 0)] * (a.ndim - 2) + [(0, ph), (0, pw)]
    s = np.pad(a, pad)
    n = np.pad(np.ones((h, w), np.uint64), [(0, ph), (0, pw)])
    sums = s[..., 0::2, 0::2] + s[..., 1::2, 0::2] + s[..., 0::2, 1::2] + s[..., 1::2, 1::2]
    counts = n[0::2, 0::2] + n[1::2, 0::2] + n[0::2, 1::2] + n[1::2, 1::2]
    return ((sums + counts // 2) // counts).astype(np.uint16)


def pyramid(czyx, levels):
    out = [czyx]
    for _ in range(1, levels):
        out.append(halve(out[-1]))
    return out


def physical_sizes(folder):
    with tifffile.TiffFile(os.path.join(folder, "stack.ome.tif")) as t:
        root = ET.fromstring(t.ome_metadata)
    pixels = root.find(f"{OME}Image/{OME}Pixels")
    return [float(pixels.get(f"PhysicalSize{a}")) for a in "ZYX"]


def check_metadata(store):
    group = zarr.open_group(store, mode="r")
    attrs = group.attrs.asdict()
    ms = attrs["multiscales"][0]
    assert ms["version"] == "0.4", ms["version"]
    assert [a["name"] for a in ms["axes"]] == ["t", "c", "z", "y", "x"], ms["axes"]
    assert [a["type"] for a in ms["axes"]] == ["time", "channel", "space", "space", "space"], ms["axes"]
    assert all(a["unit"] == "micrometer" for a in ms["axes"][2:]), ms["axes"]
    paths = [d["path"] for d in ms["datasets"]]
    assert paths == ["0", "1"], paths  # 100 x 80 halves once to at most 64 pixels
    dz, dy, dx = physical_sizes(os.path.dirname(store))  # the OME-TIFF's, in um
    assert abs(dx - 777.817 / W) < 1e-3, dx  # the 20x objective's field at zoom 1, as ome_interop.py checks
    for k, d in enumerate(ms["datasets"]):
        (t,) = d["coordinateTransformations"]
        assert t["type"] == "scale"
        s = t["scale"]
        assert s[:2] == [1.0, 1.0], s
        want = [dz, dy * 2**k, dx * 2**k]
        assert all(abs(a - b) <= 1e-5 * b for a, b in zip(s[2:], want)), (s, want)
    assert [c["label"] for c in attrs["omero"]["channels"]] == CHANNELS, attrs["omero"]
    assert attrs["omero"]["channels"][0]["window"]["end"] == 65535, attrs["omero"]["channels"][0]
    return group, attrs


def check_complete(folder, expected):
    store = os.path.join(folder, "stack.ome.zarr")
    group, attrs = check_metadata(store)
    assert attrs["lithoscan"]["complete"] is True, attrs["lithoscan"]
    levels = pyramid(expected, 2)
    for k, want in enumerate(levels):
        arr = group[str(k)]
        assert arr.dtype == np.uint16, arr.dtype
        assert arr.shape == (1, 3) + want.shape[1:], (k, arr.shape)
        assert arr.chunks[:3] == (1, 1, 16), arr.chunks
        assert isinstance(arr.compressor, numcodecs.Blosc), arr.compressor
        assert arr.compressor.cname == "zstd", arr.compressor
        got = arr[0]
        assert np.array_equal(got, want), f"level {k} differs from the OME-TIFF ({np.count_nonzero(got != want)} pixels)"
    assert levels[0].max() > 0


def snapshot(store, seen):
    """Reads what a running writer has stored: every chunk file (decoded by numcodecs from the bytes on
    disk) and the arrays as their .zarray describes them. Returns level 0's published slice count."""
    published = 0
    for k in ("0", "1"):
        meta = json.load(open(os.path.join(store, k, ".zarray")))
        codec = numcodecs.get_codec(meta["compressor"])
        chunk_shape = tuple(meta["chunks"])
        for root, _dirs, files in os.walk(os.path.join(store, k)):
            for name in files:
                if name.startswith("."):
                    continue  # .zarray, and a temporary being written
                path = os.path.join(root, name)
                key = os.path.relpath(path, os.path.join(store, k))
                raw = codec.decode(open(path, "rb").read())
                data = np.frombuffer(raw, dtype="<u2").reshape(chunk_shape)
                seen[(k, key)] = data
        arr = zarr.open_array(os.path.join(store, k), mode="r")
        if arr.shape[2] > 0:
            seen[(k, "array")] = arr[0]  # every published slice reads back
        if k == "0":
            published = arr.shape[2]
    return published


def check_seen(seen, expected):
    levels = pyramid(expected, 2)
    for (k, key), data in seen.items():
        want = levels[int(k)]
        if key == "array":
            assert np.array_equal(data, want[:, : data.shape[1]]), f"level {k}: a published slice changed"
            continue
        t, c, z, y, x = (int(i) for i in key.split("/"))
        _, _, cz, cy, cx = data.shape
        part = want[c, z * cz : (z + 1) * cz, y * cy : (y + 1) * cy, x * cx : (x + 1) * cx]
        got = data[0, 0, : part.shape[0], : part.shape[1], : part.shape[2]]
        assert np.array_equal(got, part), f"chunk {k}/{key} seen during the run differs from the final stack"


with tempfile.TemporaryDirectory() as tmp:
    # 1. As fast as possible, to the end.
    whole = os.path.join(tmp, "whole")
    r = subprocess.run([cli, "acquire", "--sim", "--quiet", "--plan", plan(tmp, 0), "--out", whole], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    expected = tiff_czyx(whole)
    assert expected.shape == (3, SLICES, H, W), expected.shape
    check_complete(whole, expected)
    run_json = json.load(open(os.path.join(whole, "run.json")))
    assert "stack.ome.zarr" in run_json["files"], run_json["files"]
    assert run_json["plan"]["output"] == ["ome-tiff", "ome-zarr"], run_json["plan"]

    # 2. Real timing, read while it runs, kill -9, resume.
    slow = os.path.join(tmp, "slow")
    store = os.path.join(slow, "stack.ome.zarr")
    log = open(os.path.join(tmp, "slow.log"), "w")
    proc = subprocess.Popen([cli, "acquire", "--sim", "--quiet", "--plan", plan(tmp, 1), "--out", slow], stdout=log, stderr=log)
    seen = {}
    published = 0
    deadline = time.time() + 120
    while published < 16 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
        if os.path.exists(os.path.join(store, "1", ".zarray")):
            published = snapshot(store, seen)
    assert published >= 16, f"no z-row of 16 slices was published in time ({published})"
    # A few slices into the next z-row, then kill -9: chunks of the second row are in memory only.
    time.sleep(0.6)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    published = snapshot(store, seen)
    stored = tifffile.TiffFile(os.path.join(slow, "stack.ome.tif")).series[0].shape[0]
    assert stored < SLICES, f"the kill came too late ({stored} slices stored)"
    assert published <= stored, (published, stored)
    assert any(key[1].startswith("0/0/0/") for key in seen), sorted(seen)
    # What the killed run left is readable but not finished: inspect says so, reconstruct refuses it.
    r = subprocess.run([cli, "inspect", store], capture_output=True, text=True)
    assert r.returncode == 0 and "incomplete" in r.stdout and f"{published} slices" in r.stdout, (r.returncode, r.stdout, r.stderr)
    r = subprocess.run([cli, "reconstruct", store, "--out", os.path.join(tmp, "partial"), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 2 and "incomplete" in r.stderr, (r.returncode, r.stderr)
    r = subprocess.run([cli, "acquire", "--sim", "--quiet", "--resume", "--time-scale", "0", "--plan", plan(tmp, 0), "--out", slow],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    resumed = tiff_czyx(slow)
    assert np.array_equal(resumed, expected), "the resumed OME-TIFF differs from the uninterrupted one"
    check_complete(slow, expected)
    check_seen(seen, expected)

    # 3. The CLI reads it.
    r = subprocess.run([cli, "inspect", store, "--channel", "reflection", "--level", "1", "--png", os.path.join(tmp, "s.png")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "OME-Zarr" in r.stdout and f"{W} x {H} pixels, {SLICES} slices, 3 channels" in r.stdout, r.stdout
    assert "level 1: 50 x 40 x 40" in r.stdout, r.stdout
    assert os.path.getsize(os.path.join(tmp, "s.png")) > 0
    models = {}
    # The same voxel size for both (the OME-XML prints 10 digits, the Zarr scale all 17), so that the
    # models are byte-identical exactly when the pixels read are.
    dz, dy, dx = physical_sizes(whole)
    voxel = f"{dx!r},{dy!r},{dz!r}"
    for name, stack in (("tif", os.path.join(whole, "stack.ome.tif")), ("zarr", os.path.join(whole, "stack.ome.zarr"))):
        out = os.path.join(tmp, "model-" + name)
        r = subprocess.run([cli, "reconstruct", stack, "--out", out, "--quiet", "--voxel-size", voxel], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        models[name] = open(os.path.join(out, "mesh.ply"), "rb").read()
    assert models["tif"] == models["zarr"], "reconstruct gives another model from the OME-Zarr than from the OME-TIFF"
    # A damaged store is refused with exit 2, naming the chunk.
    os.remove(os.path.join(whole, "stack.ome.zarr", "0", "0", "0", "1", "0", "0"))
    r = subprocess.run([cli, "reconstruct", os.path.join(whole, "stack.ome.zarr"), "--out", os.path.join(tmp, "bad"), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "stack.ome.zarr/0/0/0/1/0/0: missing chunk" in r.stderr, r.stderr
print("ok")
