# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
buses:
  line: {kind: modbus_rtu, device: /dev/ttyS4, baudrate: 9600, parity: O, stopbits: 2, bytesize: 8, timeout: 300ms, silence: 5ms, turnaround: 250ms, rs485: {mode: rts, rts_active_high: false, delay_before_tx: 200us, delay_before_rx: 1ms}, backoff: {min: 50ms, max: 2s}}
  fast: {kind: modbus_rtu, device: /dev/ttyS5, baudrate: 115200, parity: E, stopbits: 1, bytesize: 8, timeout: 200ms, silence: 1ms, turnaround: 100ms, rs485: {mode: auto, delay_before_tx: 1ms}, backoff: {min: 100ms, max: 10s}}
  defaults: {kind: modbus_rtu, device: /dev/ttyUSB0, baudrate: 19200, parity: E, stopbits: 1, bytesize: 8, timeout: 200ms, turnaround: 100ms, backoff: {min: 100ms, max: 10s}}
  gw: {kind: modbus_rtu_over_tcp, host: 10.0.0.2, port: 4001, timeout: 2s, backoff: {min: 1s, max: 30s}}
  udp: {kind: modbus_udp, host: 10.0.0.3, port: 502, timeout: 1s, backoff: {min: 100ms, max: 10s}}
devices:
  meter:
    bus: line
    unit_id: 247
    poll: 1s
    segments:
      meter_state:
        direction: to_ros
        fields:
          power: {type: REAL, from: {input: 0, encoding: float32}}
  behind_gw:
    bus: gw
    unit_id: 12
    poll: 1s
    segments:
      gw_state:
        direction: to_ros
        fields:
          a: {type: BOOL, from: {coil: 0}}
  over_udp:
    bus: udp
    unit_id: 0
    poll: 1s
    segments:
      udp_state:
        direction: to_ros
        fields:
          a: {type: BOOL, from: {coil: 0}}
  everyone:
    bus: defaults
    unit_id: 0
    poll: 1s
    segments:
      all_cmd:
        direction: to_device
        fields:
          reset: {type: BOOL, to: {coil: 9}}
