# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
types:
  Joint:
    members:
      position: {type: REAL, offset: 0, encoding: float32}
      torque: {type: INT, offset: 2, encoding: int16}
      homed: {type: BOOL, offset: 3, bit: 0}
      fault: {type: BOOL, offset: 3, bit: 1}
    span: 4
  Arm:
    members:
      joints: {type: 'ARRAY[1..6] OF Joint', offset: 0}
      stamp: {type: TIME, offset: 24, word_order: little}
      name: {type: 'STRING[6]', offset: 28, encoding: string, count: 3}
    span: 32
buses:
  cell: {kind: modbus_tcp, host: 127.0.0.1, port: 5020, timeout: 250ms, backoff: {min: 50ms, max: 2s}}
devices:
  hc10:
    bus: cell
    unit_id: 0
    poll: 50ms
    write_fc: multiple
    max_gap: 0
    timeout: 100ms
    segments:
      hc10_state:
        direction: to_ros
        stale_after: 1s
        fields:
          arm: {type: Arm, from: {input: 0}}
          status: {type: 'ARRAY[0..15] OF BOOL', from: {discrete: 0}}
          'on': {type: BOOL, from: {holding: 99, bit: 15}}
          uptime: {type: TIME, from: {input: 40}}
          serial: {type: 'STRING[80]', from: {input: 50, encoding: string, count: 40, byte_order: little}}
      hc10_cmd:
        direction: to_device
        deadman: 250ms
        fields:
          target: {type: Joint}
          jog: {type: 'ARRAY[0..5] OF REAL', to: {holding: 110, encoding: float32}, min: -1.0, max: 1.0, on_range: refuse, safe: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}
          mode: {type: UINT, to: {holding: 130, encoding: uint16}, safe: 0}
          lamp: {type: BOOL, to: {coil: 0}}
          horn: {type: BOOL, to: {coil: 1}, once: true}
          enable: {type: BOOL, to: {holding: 131, encoding: uint16}}
          note: {type: 'STRING[8]', to: {holding: 140, encoding: string, count: 4}, safe: idle}
          wait: {type: TIME, to: {holding: 150}, safe: [1, 500000000]}
