#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""Writes the fuzz harnesses' seed corpus, tests/fuzz/corpus/<harness>/, from the real files of
tests/data and config/ (cropped or cut down so that the corpus stays small and the fuzzer fast), and,
where the repository has no sample (VLP-16 packets, APT messages, OBJ), from the published formats.
Run from anywhere: /usr/bin/python3 tests/fuzz/make_seeds.py. Deterministic but for the UUID tifffile
puts in its OME-XML; the output is committed."""
import json
import struct
from pathlib import Path

import numpy
import tifffile
import yaml

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
OUT = ROOT / "tests" / "fuzz" / "corpus"


def put(harness, name, data):
    d = OUT / harness
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data if isinstance(data, bytes) else data.encode())


# --- TIFF and OME-XML -------------------------------------------------------------------------------
def project_ome_xml(w, h, z, c, ptype):
    # The layout of formats/src/ome_xml.cpp's make_ome_xml (XYCZT, instrument, planes, annotations).
    um = "\u00b5m"
    x = '<?xml version="1.0" encoding="UTF-8"?>\n'
    x += ('<OME xmlns="http://www.openmicroscopy.org/Schemas/OME/2016-06" Creator="lithoscan 0.1.0">'
          '<Instrument ID="Instrument:0"><Microscope Model="sim" Type="Upright"/>'
          '<Laser ID="LightSource:0" Wavelength="488" WavelengthUnit="nm"/>'
          '<Objective ID="Objective:0" Model="20x" NominalMagnification="20" LensNA="0.8" Immersion="Air"/>'
          '</Instrument><Image ID="Image:0" Name="stack"><AcquisitionDate>2026-01-02T03:04:05</AcquisitionDate>'
          '<InstrumentRef ID="Instrument:0"/><ObjectiveSettings ID="Objective:0"/>')
    x += (f'<Pixels ID="Pixels:0" DimensionOrder="XYCZT" Type="{ptype}" SignificantBits="{16 if ptype == "uint16" else 8}" '
          f'SizeX="{w}" SizeY="{h}" SizeZ="{z}" SizeC="{c}" SizeT="1" PhysicalSizeX="0.5" PhysicalSizeXUnit="{um}" '
          f'PhysicalSizeY="0.5" PhysicalSizeYUnit="{um}" PhysicalSizeZ="1.25" PhysicalSizeZUnit="{um}" '
          'BigEndian="false" Interleaved="false">')
    for k in range(c):
        x += (f'<Channel ID="Channel:0:{k}" Name="ch{k}" SamplesPerPixel="1" ExcitationWavelength="488" '
              'ExcitationWavelengthUnit="nm"><LightSourceSettings ID="LightSource:0"/></Channel>')
    x += f'<TiffData IFD="0" PlaneCount="{z * c}"/>'
    for zz in range(z):
        for k in range(c):
            x += (f'<Plane TheZ="{zz}" TheC="{k}" TheT="0" DeltaT="{0.1 * zz:.6f}" DeltaTUnit="s" '
                  f'PositionZ="{1.25 * zz}" PositionZUnit="{um}"/>')
    x += ('</Pixels><AnnotationRef ID="Annotation:0"/></Image><StructuredAnnotations><MapAnnotation ID="Annotation:0" '
          'Namespace="lithoscan.org/acquisition"><Value><M K="scan_hz">400</M><M K="zoom">1.5</M></Value>'
          '</MapAnnotation></StructuredAnnotations></OME>\n')
    return x


def tiff_bytes(data, **kw):
    import io
    b = io.BytesIO()
    tifffile.imwrite(b, data, **kw)
    return b.getvalue()


def tiff_seeds():
    bead = tifffile.imread(DATA / "Bead_Image1_crop.tif")            # (41, 150, 150) u8, ImageJ
    deconv = tifffile.imread(DATA / "DeconvolutionSampleVerticalGrid1AU-crop.tif")
    crop = numpy.ascontiguousarray(bead[18:21, 67:83, 67:83])
    put("tiff", "imagej_bead_3x16x16.tif",
        tiff_bytes(crop, imagej=True, resolution=(8.0, 8.0), metadata={"spacing": 0.125, "unit": "um", "axes": "ZYX"}))
    two = numpy.stack([deconv[8:11, 60:72, 60:72], bead[18:21, 60:72, 60:72]], axis=1).astype(numpy.uint16) * 50
    put("tiff", "ome_tifffile_3z2c_u16.tif",
        tiff_bytes(two, ome=True, metadata={"axes": "ZCYX", "PhysicalSizeX": 0.5, "PhysicalSizeY": 0.5,
                                             "PhysicalSizeZ": 1.25, "Channel": {"Name": ["deconv", "bead"]}}))
    xml = project_ome_xml(12, 12, 3, 2, "uint16")
    pages = two.reshape(6, 12, 12)
    put("tiff", "ome_lithoscan_3z2c_u16.tif", tiff_bytes(pages, description=xml.encode(), metadata=None))
    put("tiff", "plain_deflate_u8.tif", tiff_bytes(crop, photometric="minisblack", compression="zlib", metadata=None))
    # (without photometric, tifffile takes a first axis of 3 for separate RGB planes: regressions/tiff/)
    rgb = numpy.stack([crop[0], crop[1], crop[2]], axis=-1)
    put("tiff", "plain_rgb_u8.tif", tiff_bytes(rgb, photometric="rgb", metadata=None))
    put("tiff", "plain_float32.tif", tiff_bytes(crop[:2].astype(numpy.float32) / 255.0, metadata=None))
    put("tiff", "plain_tiled_u16.tif", tiff_bytes((crop[:1] * 200).astype(numpy.uint16), tile=(16, 16), metadata=None))
    put("ome_xml", "lithoscan_3z2c.xml", xml)
    put("ome_xml", "lithoscan_1z1c_u8.xml", project_ome_xml(4, 3, 1, 1, "uint8"))
    t = tifffile.TiffFile(OUT / "tiff" / "ome_tifffile_3z2c_u16.tif")
    put("ome_xml", "tifffile_3z2c.xml", t.pages[0].description)
    put("ome_xml", "minimal.xml", '<OME><Image><Pixels SizeX="2" SizeY="2" SizeZ="1" SizeC="1" Type="uint8" '
        'DimensionOrder="XYCZT"/></Image></OME>')


# --- PLY and OBJ ------------------------------------------------------------------------------------
def cube():
    raw = (DATA / "cube.ply").read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    body = raw[end:]
    verts = [struct.unpack_from("<3f", body, 12 * i) for i in range(24)]
    faces, off = [], 24 * 12
    for _ in range(12):
        n = body[off]
        faces.append(struct.unpack_from(f"<{n}i", body, off + 1))
        off += 1 + 4 * n
    return raw, verts, faces


def ply_obj_seeds():
    raw, verts, faces = cube()
    put("ply", "cube_binary_le.ply", raw)
    head = ("ply\nformat {} 1.0\ncomment from tests/data/cube.ply\nelement vertex 24\nproperty float x\n"
            "property float y\nproperty float z\nelement face 12\nproperty list uchar int vertex_indices\nend_header\n")
    txt = head.format("ascii") + "".join(f"{x} {y} {z}\n" for x, y, z in verts)
    txt += "".join(f"{len(f)} " + " ".join(map(str, f)) + "\n" for f in faces)
    put("ply", "cube_ascii.ply", txt)
    be = head.format("binary_big_endian").encode()
    be += b"".join(struct.pack(">3f", *v) for v in verts)
    be += b"".join(struct.pack(">B", len(f)) + struct.pack(f">{len(f)}i", *f) for f in faces)
    put("ply", "cube_binary_be.ply", be)
    pts = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\n"
           "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty float quality\nend_header\n"
           "0 0 0 255 0 0 0.5\n1 0 0 0 255 0 1.5\n0 1 0 0 0 255 2\n0 0 1 9 9 9 -1\n")
    put("ply", "points_colour_scalar.ply", pts)
    edges = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
             "element edge 2\nproperty int vertex1\nproperty int vertex2\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1\n1 2\n")
    put("ply", "polyline_edges.ply", edges)
    obj = "# from tests/data/cube.ply\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in verts)
    obj += "".join("f " + " ".join(str(i + 1) for i in f) + "\n" for f in faces)
    put("obj", "cube.obj", obj)
    obj2 = "o quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"
    obj2 += "f 1/1/1 2/2/1 3/3/1 4/4/1\nf -4//1 -2//1 -1//1\ns off\ng side\nusemtl rock\n"
    put("obj", "quad_vt_vn_negative.obj", obj2)
    put("obj", "crlf_comments.obj", "v 0 0 0\r\nv 1 0 0 1.0\r\nv 0 1 0\r\n# c\r\nf 1 2 3\r\n\r\nl 1 2\r\n")


# --- PCD, LZF, XYZ ----------------------------------------------------------------------------------
def lzf_decompress(src, size):
    # LZF (Marc Lehmann's liblzf format): control byte < 32: a literal run of ctrl+1 bytes; otherwise a
    # back reference of length (ctrl >> 5) + 2 (7: plus the next byte) at distance ((ctrl & 31) << 8 | next) + 1.
    out, i = bytearray(), 0
    while i < len(src):
        c = src[i]
        i += 1
        if c < 32:
            out += src[i:i + c + 1]
            i += c + 1
        else:
            n = c >> 5
            if n == 7:
                n += src[i]
                i += 1
            ref = len(out) - ((c & 31) << 8) - src[i] - 1
            i += 1
            for _ in range(n + 2):
                out.append(out[ref])
                ref += 1
    assert len(out) == size
    return bytes(out)


def lzf_compress(data):
    # A greedy LZF encoder (3-byte hash of the last position), valid input for any LZF decoder.
    out, lit, i, table = bytearray(), bytearray(), 0, {}

    def flush():
        nonlocal lit
        while lit:
            chunk, lit = lit[:32], lit[32:]
            out.append(len(chunk) - 1)
            out.extend(chunk)

    while i < len(data):
        key = data[i:i + 3]
        ref = table.get(key) if len(key) == 3 else None
        table[key] = i
        if ref is not None and i - ref - 1 < 8192:
            n = 3
            while i + n < len(data) and n < 264 and data[ref + n] == data[i + n]:
                n += 1
            flush()
            dist, ln = i - ref - 1, n - 2
            if ln < 7:
                out.append((ln << 5) | (dist >> 8))
            else:
                out.append((7 << 5) | (dist >> 8))
                out.append(ln - 7)
            out.append(dist & 0xFF)
            i += n
        else:
            lit.append(data[i])
            i += 1
    flush()
    return bytes(out)


def pcd_header(fields, sizes, types, n, data):
    return (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {' '.join(fields)}\n"
            f"SIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\nCOUNT {' '.join('1' for _ in fields)}\n"
            f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n").encode()


def pcd_xyz_seeds():
    bun = (DATA / "bun0.pcd").read_text().splitlines()
    start = next(i for i, l in enumerate(bun) if l.startswith("DATA")) + 1
    rows = bun[start:start + 40]
    fields = ["x", "y", "z", "normal_x", "normal_y", "normal_z", "curvature"]
    put("pcd", "bun0_40_ascii.pcd", pcd_header(fields, [4] * 7, ["F"] * 7, 40, "ascii") + ("\n".join(rows) + "\n").encode())
    vals = [[float(v) for v in r.split()] for r in rows]
    put("pcd", "bun0_40_binary.pcd",
        pcd_header(fields, [4] * 7, ["F"] * 7, 40, "binary") + b"".join(struct.pack("<7f", *v) for v in vals))
    milk = (DATA / "milk_color.pcd").read_bytes()
    end = milk.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    csize, usize = struct.unpack_from("<II", milk, end)
    points = lzf_decompress(milk[end + 8:end + 8 + csize], usize)
    total, n = usize // 16, 48
    cols = [points[k * 4 * total:(k + 1) * 4 * total] for k in range(4)]   # field-major: x..., y..., z..., rgba...
    sub = b"".join(c[:4 * n] for c in cols)
    comp = lzf_compress(sub)
    assert lzf_decompress(comp, len(sub)) == sub
    head = pcd_header(["x", "y", "z", "rgba"], [4, 4, 4, 4], ["F", "F", "F", "U"], n, "binary_compressed")
    put("pcd", "milk_color_48_compressed.pcd", head + struct.pack("<II", len(comp), len(sub)) + comp)
    put("pcd", "milk_color_48_binary.pcd",
        pcd_header(["x", "y", "z", "rgb"], [4, 4, 4, 4], ["F", "F", "F", "F"], n, "binary")
        + b"".join(b"".join(c[4 * i:4 * i + 4] for c in cols) for i in range(n)))
    ints = pcd_header(["x", "y", "z", "intensity", "label"], [8, 8, 8, 2, 1], ["F", "F", "F", "U", "I"], 2, "ascii")
    put("pcd", "mixed_types_ascii.pcd", ints + b"1.5 2.5 3.5 700 -3\nnan nan nan 0 0\n")
    put("lzf", "milk_color_48.lzf", struct.pack("<I", len(sub)) + comp)
    put("lzf", "text_repeats.lzf", (lambda s: struct.pack("<I", len(s)) + lzf_compress(s))(b"lithoscan " * 40 + bytes(range(64))))
    put("lzf", "literal_only.lzf", struct.pack("<I", 8) + b"\x07abcdefgh")
    xyz = (DATA / "jfm_test_rockmass_xyzrgb.txt").read_text().splitlines()
    put("xyz", "rockmass_xyzrgb_30.txt", "\n".join(xyz[:31]) + "\n")
    put("xyz", "rockmass_xyz_comma.xyz", "\n".join(",".join(l.split()[:3]) for l in xyz[1:21]) + "\n")
    put("xyz", "rockmass_xyz_scalar.xyz", "# x y z r g b i\n" + "\n".join(l + " 0.25" for l in xyz[1:16]) + "\n")
    put("xyz", "design_curve_2col.txt", "\n".join((DATA / "rmtsa_design_curve_first_lining.txt").read_bytes().decode("latin-1").splitlines()[:20]) + "\n")


# --- LAS, LAZ, E57 ----------------------------------------------------------------------------------
def las_cut(raw, n):
    # Keeps the header, the VLRs and the first n point records; patches the counts (LAS 1.2-1.4 header).
    minor = raw[25]
    offset, = struct.unpack_from("<I", raw, 96)
    length, = struct.unpack_from("<H", raw, 105)
    b = bytearray(raw[:offset + n * length])
    struct.pack_into("<I", b, 107, n)
    struct.pack_into("<5I", b, 111, n, 0, 0, 0, 0)
    if minor >= 4:
        struct.pack_into("<Q", b, 235, 0)   # no EVLRs kept
        struct.pack_into("<I", b, 243, 0)
        struct.pack_into("<Q", b, 247, n)
        struct.pack_into("<15Q", b, 255, n, *([0] * 14))
    return bytes(b)


def las_e57_seeds():
    for name in ["simple.las", "simple1_1.las", "test1_4.las", "extrabytes.las"]:
        put("las", name.replace(".las", "_20pts.las"), las_cut((DATA / name).read_bytes(), 20))
    # LAZ (fuzz_laz): the real file, its header claiming fewer points (the decoder stops early: a fast
    # seed), and the file cut inside its first chunk.
    laz = (DATA / "simple.laz").read_bytes()
    put("laz", "simple.laz", laz)
    fewer = bytearray(laz)
    struct.pack_into("<I", fewer, 107, 50)
    struct.pack_into("<5I", fewer, 111, 50, 0, 0, 0, 0)
    put("laz", "simple_claims_50pts.laz", bytes(fewer))
    put("laz", "simple_cut_4000.laz", laz[:4000])
    for name in ["ColourRepresentation.e57", "InvalidCVHeader.e57", "ZeroPoints.e57", "bad-crc.e57", "empty.e57"]:
        put("e57", name, (DATA / name).read_bytes())


# --- VLP-16 and APT (published packet layouts) -------------------------------------------------------
def vlp16_packet(mode, seed):
    # VLP-16 User Manual, "Data packet": 12 blocks of flag 0xFFEE, azimuth (0.01 deg), 32 x (distance in
    # 2 mm, reflectivity); then a u32 timestamp (us past the hour), return mode, product id 0x22.
    b = bytearray()
    for k in range(12):
        az = (seed * 1000 + (k // 2 if mode == 0x39 else k) * 40) % 36000
        b += struct.pack("<HH", 0xEEFF, az)
        for j in range(32):
            dist = 0 if (j + k + seed) % 11 == 0 else 1000 + 37 * j + 5 * k
            b += struct.pack("<HB", dist, (j * 7 + k) % 256)
    b += struct.pack("<IBB", 123456 + seed, mode, 0x22)
    assert len(b) == 1206
    return bytes(b)


def apt_seeds():
    def long_msg(mid, data, dest=0x01, src=0x50):
        return struct.pack("<HHBB", mid, len(data), dest | 0x80, src) + data

    def short_msg(mid, p1=0, p2=0, dest=0x01, src=0x50):
        return struct.pack("<HBBBB", mid, p1, p2, dest, src)

    status = long_msg(0x0491, struct.pack("<HiHhI", 1, 12345, 0, 0, 0x80000410))
    pos = long_msg(0x0412, struct.pack("<Hi", 1, -5000))
    info = long_msg(0x0006, struct.pack("<I8sH", 83000001, b"KDC101\0\0", 16) + bytes([2, 0, 3, 0]) + bytes(64) + struct.pack("<HHH", 1, 0, 1))
    rich = long_msg(0x0081, struct.pack("<HH", 0x0453, 42) + b"Move out of range".ljust(64, b"\0"))
    done = long_msg(0x0464, struct.pack("<HiHhI", 1, 2000, 0, 0, 0x80000400))
    stream = status + pos + short_msg(0x0444, 1) + done
    put("apt", "raw_status_pos_homed_done.bin", b"\x00" + stream)
    put("apt", "raw_hw_info.bin", b"\x00" + info + rich)
    # FTDI bulk IN: every 64-byte packet starts with two modem-status bytes (0x31 0x60).
    framed = b"".join(b"\x31\x60" + stream[i:i + 62] for i in range(0, len(stream), 62))
    put("apt", "ftdi_64_status_stream.bin", bytes([0x40 | 62]) + framed)
    put("apt", "garbage_then_status.bin", b"\x00" + b"\xff\x13\x00" + status)


def config_seeds():
    for f in sorted((ROOT / "config").rglob("*.yaml")):
        put("config_yaml", f.relative_to(ROOT / "config").as_posix().replace("/", "_"), f.read_bytes())
    example = (ROOT / "config" / "modbus" / "example-controller.yaml").read_text()
    put("modbus_map", "example-controller.yaml", example)
    put("modbus_map", "example-controller-little.yaml", example.replace("word_order: big", "word_order: little"))
    put("modbus_map", "generic-every-type.yaml",
        "format: lithoscan-modbus-device\nname: every register type\nword_order: little\ndevices:\n"
        "  heater:\n    kind: generic\n    registers:\n"
        "      a: {table: holding, address: 0, type: u16, min: 0, max: 100}\n"
        "      b: {table: holding, address: 1, type: s16, scale: 0.5, offset: -10}\n"
        "      c: {table: holding, address: 2, type: u32}\n"
        "      d: {table: input, address: 0, type: s32, scale: 0.001, unit: degC}\n"
        "      e: {table: input, address: 2, type: f32}\n"
        "      f: {table: holding, address: 4, type: bool, bit: 3}\n"
        "      g: {table: coil, address: 0, access: r}\n"
        "      h: {table: discrete, address: 1}\n"
        "      i: {table: input, address: 4, type: u16, codes: {1: open, 2: short}}\n")
    for f in sorted((ROOT / "config" / "plans").glob("*.yaml")):
        put("json_api", f.stem + ".json", json.dumps(yaml.safe_load(f.read_text()), indent=1))
    put("json_api", "property_value.json", '{"value": 12.5}')
    put("json_api", "live_mode.json", '{"on": true, "channel": "ch0", "channels": ["ch0", "ch1"]}')
    put("json_api", "process_steps.json", '{"steps": ["summary", {"reconstruct": {"threshold": 0.5}}]}')


if __name__ == "__main__":
    tiff_seeds()
    ply_obj_seeds()
    pcd_xyz_seeds()
    las_e57_seeds()
    for i, mode in enumerate([0x37, 0x38, 0x39]):
        put("vlp16", f"packet_mode_{mode:02x}.bin", vlp16_packet(mode, i))
    apt_seeds()
    config_seeds()
    total = sum(p.stat().st_size for p in OUT.rglob("*") if p.is_file())
    print(f"{sum(1 for p in OUT.rglob('*') if p.is_file())} seeds, {total} bytes")
