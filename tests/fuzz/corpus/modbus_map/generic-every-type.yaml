format: lithoscan-modbus-device
name: every register type
word_order: little
devices:
  heater:
    kind: generic
    registers:
      a: {table: holding, address: 0, type: u16, min: 0, max: 100}
      b: {table: holding, address: 1, type: s16, scale: 0.5, offset: -10}
      c: {table: holding, address: 2, type: u32}
      d: {table: input, address: 0, type: s32, scale: 0.001, unit: degC}
      e: {table: input, address: 2, type: f32}
      f: {table: holding, address: 4, type: bool, bit: 3}
      g: {table: coil, address: 0, access: r}
      h: {table: discrete, address: 1}
      i: {table: input, address: 4, type: u16, codes: {1: open, 2: short}}
