# SPDX-License-Identifier: GPL-3.0-or-later
# A camera-based confocal (spinning disk) built from parts: a GenICam camera through Aravis is the
# detector, and the focus drive, the objective turret and the laser combiner sit on one Modbus
# controller. The camera-scan-head back end makes the camera a scan head, so the same plans, the same
# acquisition engine and the same processing run as on the simulated microscope. Keys: docs/hardware.md.
#
# As shipped it runs without hardware: the camera is Aravis's in-process fake camera (Fake_1) and the
# controller is the simulator, started first in another terminal:
#   lithoscan-modbus-sim --description config/modbus/example-controller.yaml --port 1502
#   lithoscan acquire --profile config/camera-confocal.yaml --plan config/plans/camera-zstack.yaml --out run1
# For the real instrument: device_id of the camera (arv-tool-0.8 lists them; gige:ADDRESS opens a GigE
# camera without discovery), interfaces [GigEVision] or [USB3Vision], the controller's host and port, and
# a device description written from the controller's manual.
name: Camera confocal (spinning disk)
kind: confocal
devices:
  - {name: camera, role: camera, backend: aravis, device_id: Fake_1, buffers: 16,
     settings: {pixel_format: Mono8, exposure_us: 10000, gain: 0, trigger: software, pixel_pitch_um: 6.5, timeout_ms: 2000}}
  # Both channels are exposures of the one camera, taken one after the other (fluorescence through the
  # disk; transmission with the transmitted-light lamp).
  - {name: scanner, role: scan_head, backend: camera-scan-head, channels: {fluorescence: camera, transmission: camera},
     relay_magnification: 1.0, retries: 2}
  - {name: fluorescence, role: detector, backend: camera-scan-head, channel: fluorescence}
  - {name: transmission, role: detector, backend: camera-scan-head, channel: transmission}
  - {name: focus, role: focus_drive, backend: modbus, map: focus, settings: {speed_um_s: 1000, settle_ms: 5, timeout_ms: 2000}}
  - {name: objectives, role: objective_turret, backend: modbus, map: turret, settings: {timeout_ms: 3000}}
  - {name: laser, role: laser_source, backend: modbus, map: laser, settings: {power_pct: 20}}
  # The USB focus drive instead of the controller's (Thorlabs APT over the FTDI bulk interface, or the
  # ftdi_sio serial port): replace the focus entry above with
  # - {name: focus, role: focus_drive, backend: apt, transport: usb, serial: "27000001", counts_per_um: 34.55496,
  #    travel_um: [0, 25000]}
backends:
  aravis: {interfaces: [Fake]}
  modbus: {description: modbus/example-controller.yaml, transport: tcp, host: 127.0.0.1, port: 1502, unit_id: 1,
           timeout_ms: 200, retries: 2}
