# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
buses:
  plc: {kind: modbus_tcp, host: plc.local, port: 502, timeout: 1s, backoff: {min: 100ms, max: 10s}}
devices:
  press:
    bus: plc
    unit_id: 1
    poll: 1s
    segments:
      press_state:
        direction: to_ros
        fields:
          pressure: {type: REAL, from: {input: 0, encoding: float32}}
