# Device profile: a generic Modbus I/O module with 8 digital inputs and 8 digital outputs (RS-485 or TCP).
# Register map: docs/devices/modbus_io_8di8do.md (zero-based protocol addresses). Format: docs/profiles.md.
# The module's communication watchdog is written at startup and after every loss of contact (a constant
# field, `value:`), so its outputs drop when gatewayd dies or the line breaks.
description: generic 8 DI / 8 DO Modbus I/O module with a communication watchdog
parameters:
  watchdog_ms:
    type: UINT
    default: 500
    unit: ms
    max: 60000
    description: outputs drop when no request reaches the module for this long (0 switches the watchdog off)
  deadman:
    type: DURATION
    default: 500ms
    description: without a writer advance for this long every output is switched off
poll: 100ms
segments:
  # Device -> ROS: one read of input registers 0..2 (input image, status, output image).
  io_state:
    direction: to_ros
    fields:
      di0: {type: BOOL, from: {input: 0, bit: 0}}
      di1: {type: BOOL, from: {input: 0, bit: 1}}
      di2: {type: BOOL, from: {input: 0, bit: 2}}
      di3: {type: BOOL, from: {input: 0, bit: 3}}
      di4: {type: BOOL, from: {input: 0, bit: 4}}
      di5: {type: BOOL, from: {input: 0, bit: 5}}
      di6: {type: BOOL, from: {input: 0, bit: 6}}
      di7: {type: BOOL, from: {input: 0, bit: 7}}
      do0: {type: BOOL, from: {input: 2, bit: 0}}
      do1: {type: BOOL, from: {input: 2, bit: 1}}
      do2: {type: BOOL, from: {input: 2, bit: 2}}
      do3: {type: BOOL, from: {input: 2, bit: 3}}
      do4: {type: BOOL, from: {input: 2, bit: 4}}
      do5: {type: BOOL, from: {input: 2, bit: 5}}
      do6: {type: BOOL, from: {input: 2, bit: 6}}
      do7: {type: BOOL, from: {input: 2, bit: 7}}
      watchdog_expired: {type: BOOL, from: {input: 1, bit: 0}, restores_outputs: true}
  # ROS -> device: the outputs as coils (one FC15 when several change), off when commands stop.
  io_cmd:
    direction: to_device
    deadman: ${deadman}
    fields:
      do0: {type: BOOL, to: {coil: 0}, safe: false}
      do1: {type: BOOL, to: {coil: 1}, safe: false}
      do2: {type: BOOL, to: {coil: 2}, safe: false}
      do3: {type: BOOL, to: {coil: 3}, safe: false}
      do4: {type: BOOL, to: {coil: 4}, safe: false}
      do5: {type: BOOL, to: {coil: 5}, safe: false}
      do6: {type: BOOL, to: {coil: 6}, safe: false}
      do7: {type: BOOL, to: {coil: 7}, safe: false}
      watchdog_ms: {type: UINT, to: {holding: 16}, value: "${watchdog_ms}", unit: ms}
