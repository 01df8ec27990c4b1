# Two devices from one profile: defaults only, and every device key (semantics_explicit.yaml is the same
# map written out by hand).
buses:
  line: {kind: modbus_rtu, device: /dev/ttyUSB0, baudrate: 38400, parity: E}
devices:
  pump_a: {bus: line, unit_id: 2, profile: pump}
  pump_b:
    bus: line
    unit_id: 3
    profile: pump
    prefix: b_
    base: 100
    poll: 500ms
    max_flow: 8
    deadman: 1s
    period: 50ms
    start_pulse: false
    overrides:
      pump_state: {temp: {scale: 0.01, unit: degC}, flow: {from: {input: 1}}}
      pump_cmd: {flow_setpoint: {safe: null, on_range: refuse}}
