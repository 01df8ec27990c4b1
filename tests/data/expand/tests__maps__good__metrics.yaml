# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 502, timeout: 1s, backoff: {min: 100ms, max: 10s}}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 1s
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10, encoding: float32}}
metrics:
  listen: 0.0.0.0:9102
