# A dosing pump: parameters of several types, device defaults, a struct type, a constant.
description: dosing pump on an RS-485 line
parameters:
  max_flow: {type: REAL, default: 5.0, unit: l/min, min: 0, description: highest flow ROS may command}
  deadman: {type: DURATION, default: null, description: none unless the device sets one}
  period: {type: DURATION, default: 200ms}
  start_pulse: {type: BOOL, default: true}
poll: ${period}
write_fc: multiple
types:
  PumpDiag:
    members:
      hours: {type: UDINT, offset: 0}
      faults: {type: UINT, offset: 2}
segments:
  pump_state:
    direction: to_ros
    fields:
      flow: {type: REAL, from: {input: 0}, unit: l/min}
      running: {type: BOOL, from: {discrete: 0}}
      diag: {type: PumpDiag, from: {input: 10}}
      temp: {type: LREAL, from: {input: 4, encoding: int16}, scale: 0.1}
  pump_cmd:
    direction: to_device
    deadman: ${deadman}
    fields:
      flow_setpoint: {type: REAL, to: {holding: 0}, min: 0, max: "${max_flow}", safe: 0}
      start: {type: BOOL, to: {coil: 0}, once: "${start_pulse}"}
      watchdog: {type: UINT, to: {holding: 20}, value: 1000, unit: ms}
