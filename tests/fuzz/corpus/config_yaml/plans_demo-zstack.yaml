# SPDX-License-Identifier: GPL-3.0-or-later
# The demo plan: 40 slices of the built-in rock phantom at 20x / 488 nm, three channels, processed as they are stored.
kind: zstack
name: demo
settings: {objective: 20x, laser_nm: 488, format: 512, scan_hz: 400,
           channels: [fluorescence, reflection, transmission]}
zstack: {start_um: 0.0, step_um: 1.0, slices: 40}
processing: [summary, reconstruct]   # statistics and projections; the pore-surface model with its accuracy
time_scale: 0.2
