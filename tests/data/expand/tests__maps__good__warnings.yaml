# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 502, timeout: 1s, backoff: {min: 100ms, max: 10s}}
devices:
  fast:
    bus: plc
    unit_id: 1
    poll: 5ms
    segments:
      state:
        direction: to_ros
        fields:
          x: {type: REAL, from: {holding: 0, encoding: float32}}
      _hidden:
        direction: to_ros
        fields:
          x: {type: REAL, from: {holding: 0, encoding: float32}}
      cmd:
        direction: to_device
        deadman: 1s
        fields:
          x: {type: REAL, to: {holding: 10, encoding: float32}}
      cmd_unguarded:
        direction: to_device
        fields:
          y: {type: REAL, to: {holding: 12, encoding: float32}, safe: 0.0}
      cmd_nowhere:
        direction: to_device
        fields:
          z: {type: REAL}
