#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
# Writes BEFORE and AFTER clouds of N points each on the design of config/designs/example-circular.yaml
# (straight axis, circle of radius 5 m cut 3 m below the axis): BEFORE at a smooth over-break field,
# AFTER at that field minus a lining of 0.10-0.30 m with a thin patch, both with 3 mm of noise along
# the normal, and AFTER's true thickness per point (truth.npy) for the error check.
#   make_clouds.py OUT_DIR N_BEFORE N_AFTER
import sys, os
import numpy as np

out, nb, na = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
os.makedirs(out, exist_ok=True)
start = np.array([16.2366, -11.5335, 56.5541]); end = np.array([31.6181, 25.6433, 56.0357]); up = np.array([0.0, 0.0, 1.0])
L = np.linalg.norm(end - start); t = (end - start) / L
v = up - up.dot(t) * t; v /= np.linalg.norm(v); l = np.cross(t, v)
R = 5.0; th0 = np.arcsin(-3.0 / R); th1 = np.pi - th0
rng = np.random.default_rng(22)

def rock(s, th):
    return 0.03 + 0.04 * np.sin(s / 1.3 + 0.5) * np.cos(3 * th) + 0.02 * np.cos(s / 0.7 - 2 * th)

def lining(s, th):
    tt = 0.2 + 0.1 * np.sin(s / 2.1) * np.sin(2 * th + 0.3)
    patch = (np.abs(s - 12.0) < 0.75) & (np.abs(R * (th - np.pi / 3)) < 0.6)
    return np.where(patch, 0.04, tt)

def cloud(n, after):
    s = rng.uniform(0.0, L, n); th = rng.uniform(th0, th1, n)
    d = rock(s, th)
    thick = lining(s, th) if after else np.zeros(n)
    r = R + d - thick + rng.normal(0.0, 0.003, n)
    p = start[None, :] + s[:, None] * t[None, :] + (r * np.cos(th))[:, None] * l[None, :] + (r * np.sin(th))[:, None] * v[None, :]
    return p.astype(np.float32), thick.astype(np.float32)

def write_ply(path, p):
    with open(path, 'wb') as f:
        f.write(b"ply\nformat binary_little_endian 1.0\ncomment unit: m\nelement vertex %d\nproperty float x\nproperty float y\nproperty float z\nend_header\n" % len(p))
        f.write(np.ascontiguousarray(p).tobytes())

b, _ = cloud(nb, False); write_ply(os.path.join(out, 'before.ply'), b); del b
a, truth = cloud(na, True); write_ply(os.path.join(out, 'after.ply'), a)
np.save(os.path.join(out, 'truth.npy'), truth)
