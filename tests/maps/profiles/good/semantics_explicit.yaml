# semantics.yaml with the profile expanded by hand: prefix before every segment name, base added to every
# address (override addresses included, struct member offsets not), parameters and overrides in place.
types:
  PumpDiag:
    members:
      hours: {type: UDINT, offset: 0}
      faults: {type: UINT, offset: 2}
buses:
  line: {kind: modbus_rtu, device: /dev/ttyUSB0, baudrate: 38400, parity: E}
devices:
  pump_a:
    bus: line
    unit_id: 2
    poll: 200ms
    write_fc: multiple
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
        fields:
          flow_setpoint: {type: REAL, to: {holding: 0}, min: 0, max: 5, safe: 0}
          start: {type: BOOL, to: {coil: 0}, once: true}
          watchdog: {type: UINT, to: {holding: 20}, value: 1000, unit: ms}
  pump_b:
    bus: line
    unit_id: 3
    poll: 500ms
    write_fc: multiple
    segments:
      b_pump_state:
        direction: to_ros
        fields:
          flow: {type: REAL, from: {input: 101}, unit: l/min}
          running: {type: BOOL, from: {discrete: 100}}
          diag: {type: PumpDiag, from: {input: 110}}
          temp: {type: LREAL, from: {input: 104, encoding: int16}, scale: 0.01, unit: degC}
      b_pump_cmd:
        direction: to_device
        deadman: 1s
        fields:
          flow_setpoint: {type: REAL, to: {holding: 100}, min: 0, max: 8, on_range: refuse}
          start: {type: BOOL, to: {coil: 100}}
          watchdog: {type: UINT, to: {holding: 120}, value: 1000, unit: ms}
