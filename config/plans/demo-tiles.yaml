# SPDX-License-Identifier: GPL-3.0-or-later
# A 2 x 2 tile scan for config/sim-confocal-stage.yaml: 20x, zoom 2 (389 um fields), 10 % overlap,
# 20 slices per tile from 2 um below the surface that the focus map finds, twice, 90 s apart.
kind: zstack
name: demo-tiles
settings: {objective: 20x, laser_nm: 488, format: 256, scan_hz: 400, zoom: 2,
           channels: [fluorescence, reflection]}
tiles: {grid: [2, 2], overlap: 0.10, order: snake}
timelapse: {every_s: 90, count: 2}
focus_map: {method: reflection_peak, points: 4, range_um: [-20, 30], step_um: 1}
zstack: {start_um: 2.0, step_um: 1.0, slices: 20}
