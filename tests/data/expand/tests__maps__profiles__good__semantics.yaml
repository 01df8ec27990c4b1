# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
types:
  PumpDiag:
    members:
      hours: {type: UDINT, offset: 0, encoding: uint32}
      faults: {type: UINT, offset: 2, encoding: uint16}
    span: 3
buses:
  line: {kind: modbus_rtu, device: /dev/ttyUSB0, baudrate: 38400, parity: E, stopbits: 1, bytesize: 8, timeout: 200ms, turnaround: 100ms, backoff: {min: 100ms, max: 10s}}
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
          flow: {type: REAL, from: {input: 0, encoding: float32}, unit: l/min}
          running: {type: BOOL, from: {discrete: 0}}
          diag: {type: PumpDiag, from: {input: 10}}
          temp: {type: LREAL, from: {input: 4, encoding: int16}, scale: 0.1}
      pump_cmd:
        direction: to_device
        fields:
          flow_setpoint: {type: REAL, to: {holding: 0, encoding: float32}, min: 0.0, max: 5.0, safe: 0.0}
          start: {type: BOOL, to: {coil: 0}, once: true}
          watchdog: {type: UINT, to: {holding: 20, encoding: uint16}, unit: ms, value: 1000}
  pump_b:
    bus: line
    unit_id: 3
    poll: 500ms
    write_fc: multiple
    segments:
      b_pump_state:
        direction: to_ros
        fields:
          flow: {type: REAL, from: {input: 101, encoding: float32}, unit: l/min}
          running: {type: BOOL, from: {discrete: 100}}
          diag: {type: PumpDiag, from: {input: 110}}
          temp: {type: LREAL, from: {input: 104, encoding: int16}, scale: 0.01, unit: degC}
      b_pump_cmd:
        direction: to_device
        deadman: 1s
        fields:
          flow_setpoint: {type: REAL, to: {holding: 100, encoding: float32}, min: 0.0, max: 8.0, on_range: refuse}
          start: {type: BOOL, to: {coil: 100}}
          watchdog: {type: UINT, to: {holding: 120, encoding: uint16}, unit: ms, value: 1000}
