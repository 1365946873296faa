# SPDX-License-Identifier: GPL-3.0-or-later
# Register map of a microscope controller on Modbus: a focus drive, an objective turret, a laser
# combiner and a stage heater.  lToayehut is an example, not a vendor's: a real controller gets its own
# file, written from its manual, in this format (docs/hardware.md, "Modbus device descriptions").
# The modbus driver and lithoscan-modbus-sim both read it.
format: lithoscan-modbus-device
name: Example microscope controller (focus, turret, laser combiner, stage heater)
word_order: big
devices:
  focus:
    kind: focus_drive
    busy_bit: 0
    registers:
      target:   {table: holding, address: 0, type: s32, scale: 0.01, unit: um, min: -100, max: 800, description: Focus target}
      speed:    {table: holding, address: 2, type: u16, unit: um/s, min: 1, max: 5000, description: Travel speed}
      position: {table: input, address: 0, type: s32, scale: 0.01, unit: um, description: Measured focus position}
      status:s:
      position: {table: holding, address: 10, type: u16, min: 0, max: 5, description: Turret position}
      status:   {table: input, address: 10, type: u16, description: "Status bits (bit 0: rotating)"}
      error:    {table: input, address: 11, type: u16, codes: {1: no such position, 2: turret jammed}}
    simulation: {move_ms: 300}
  laser:
    kind: laser_source
    lines:
      - {wavelength_nm: 405, source: 405 Diode}
      - {wavelength_nm: 488, source: Argon}
      - {wavelength_nm: 561, source: DPSS 561}
      - {wavelength_nm: 633, source: HeNe 633}
    registers:
      line:    {table: holding, address: 20, type: u16, min: 0, max: 3, description: Selected line}
      power:   {table: holding, address: 21, type: u16, scale: 0.1, unit: "%", min: 0, max: 100, description: Power}
      shutter: {table: coil, address: 0, description: Shutter open}
      error:   {table: input, address: 20, type: u16, codes: {1: no such line, 2: interlock open, 3: over temperature}}
  stage_heater:
    kind: generic
    registers:
      setpoint_c:    {table: holding, address: 30, type: s16, scale: 0.1, unit: degC, min: 15, max: 40, description: Sample temperature setpoint}
      temperature_c: {table: input, address: 30, type: s16, scale: 0.1, unit: degC, description: Measured sample temperature}
      heating:       {table: discrete, address: 0, description: Heater on}
    simulation: {initial: {temperature_c: 21.5, setpoint_c: 25}}
