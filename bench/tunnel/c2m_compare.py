# SPDX-License-Identifier: GPL-3.0-or-later
# Compares CloudCompare's signed C2M distances (ASC export, same point order) with our deviations.
import struct, sys, math
ply, asc = sys.argv[1], sys.argv[2]
d = open(ply, 'rb').read()
h = d.index(b'end_header\n') + 11
header = d[:h].decode('latin1').split('\n')
props = []; n = 0
for line in header:
    w = line.split()
    if len(w) >= 3 and w[0] == 'element' and w[1] == 'vertex': n = int(w[2])
    if len(w) == 3 and w[0] == 'property': props.append((w[1], w[2]))
fmt = '<' + ''.join({'float': 'f', 'double': 'd', 'uchar': 'B'}[t] for t, _ in props)
size = struct.calcsize(fmt)
di = [name for _, name in props].index('deviation')
ours = [struct.unpack_from(fmt, d, h + i * size)[di] for i in range(n)]
cc = []
with open(asc) as f:
    f.readline()
    for line in f:
        cc.append(float(line.rsplit(' ', 1)[1]))
assert len(cc) == n, (len(cc), n)
diff = sorted(abs(a - b) for a, b in zip(ours, cc))
rms = math.sqrt(sum(x * x for x in diff) / n)
mean = sum(a - b for a, b in zip(ours, cc)) / n
print(f"points {n}: ours - CloudCompare C2M: RMS {rms*1000:.3f} mm, mean {mean*1000:+.3f} mm, median |diff| {diff[n//2]*1000:.3f} mm, p99 {diff[int(0.99*n)]*1000:.3f} mm, max {diff[-1]*1000:.3f} mm")
