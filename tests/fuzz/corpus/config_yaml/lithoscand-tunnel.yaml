# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscand with the simulated tunnel scanner (laser-scan plans: config/plans/demo-tunnel.yaml). The
# keys are those of config/lithoscand.yaml (docs/configuration.md); relative paths are relative to this
# file's folder. For the VLP-16 UDP driver use profile: tunnel-vlp16.yaml.
profile: sim-tunnel.yaml
storage: ../runs
listen: 127.0.0.1:8470
