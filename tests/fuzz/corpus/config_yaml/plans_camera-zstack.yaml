# SPDX-License-Identifier: GPL-3.0-or-later
# A z-stack for config/camera-confocal.yaml: 40 slices at 20x / 488 nm, fluorescence and transmission,
# 512 x 512 pixels (the camera's region of interest, centred on the sensor).
kind: zstack
name: camera-demo
settings: {objective: 20x, laser_nm: 488, format: 512, scan_hz: 400, bit_depth: 8,
           channels: [fluorescence, transmission]}
zstack: {start_um: 0.0, step_um: 1.0, slices: 40}
processing: []
