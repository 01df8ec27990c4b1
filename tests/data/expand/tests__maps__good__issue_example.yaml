# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 1502, timeout: 500ms, backoff: {min: 100ms, max: 10s}}
devices:
  conveyor:
    bus: plc
    unit_id: 1
    poll: 100ms
    segments:
      conveyor_state:
        direction: to_ros
        fields:
          part_present: {type: BOOL, from: {coil: 0}}
          belt_speed: {type: REAL, from: {holding: 10, encoding: float32}, unit: m/s}
          parts_count: {type: UDINT, from: {input: 4, encoding: uint32}}
          temperature: {type: LREAL, from: {holding: 20, encoding: int16}, scale: 0.1, offset: -40.0, unit: degC}
          label: {type: 'STRING[16]', from: {holding: 30, encoding: string, count: 8}}
      conveyor_cmd:
        direction: to_device
        deadman: 500ms
        fields:
          packing_done: {type: BOOL, to: {coil: 5}, once: true, safe: false}
          speed_setpoint: {type: REAL, to: {holding: 40, encoding: float32}, min: 0.0, max: 2.5, safe: 0.0}
