# SPDX-License-Identifier: GPL-3.0-or-later
# Register map of a motorised xy stage on Modbus (an example layout, not a vendor's: a real controller
# gets its own file, written from its manual; docs/hardware.md, "Modbus device descriptions"). The
# modbus driver (role xy_stage) and lithoscan-modbus-sim both read it.
format: lithoscan-modbus-device
name: Example xy stage controller
word_order: big
devices:
  stage:
    kind: xy_stage
    busy_bit: 0
    registers:
      x_target:   {table: holding, address: 0, type: s32, scale: 0.01, unit: um, min: -50000, max: 50000, description: X target}
      y_target:   {table: holding, address: 2, type: s32, scale: 0.01, unit: um, min: -35000, max: 35000, description: Y target}
      speed:      {table: holding, address: 4, type: u16, unit: um/s, min: 1, max: 20000, description: Travel speed of each axis}
      x_position: {table: input, address: 0, type: s32, scale: 0.01, unit: um, description: Measured x}
      y_position: {table: input, address: 2, type: s32, scale: 0.01, unit: um, description: Measured y}
      status:     {table: input, address: 4, type: u16, description: "Status bits (bit 0: moving)"}
      error:      {table: input, address: 5, type: u16, description: Fault code (0 = none),
                   codes: {1: limit switch, 2: motor stalled}}
      stop:       {table: coil, address: 0, description: "Stop both axes where they are (write 1; reads back 0)"}
      home:       {table: coil, address: 1, description: "Reference run to (0, 0) (write 1; reads 1 until done)"}
    simulation: {speed_um_s: 10000, settle_ms: 2}
