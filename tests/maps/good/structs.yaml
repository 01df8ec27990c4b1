# Struct types, arrays, TIME, strings, anchors and merge keys; `on` stays a field name.
# A to_device struct field without `to:` is allowed (it never reaches the device).
x-arm-device: &arm_device
  bus: cell
  poll: 50ms
  write_fc: multiple
types:
  Joint:
    members:
      position: {type: REAL, offset: 0}
      torque: {type: INT, offset: 2, encoding: int16}
      homed: {type: BOOL, offset: 3, bit: 0}
      fault: {type: BOOL, offset: 3, bit: 1}
  Arm:
    members:
      joints: {type: "ARRAY[1..6] OF Joint", offset: 0}
      stamp: {type: DURATION, offset: 24, word_order: little}
      name: {type: "STRING[6]", offset: 28}
    span: 32
buses:
  cell: {kind: modbus_tcp, host: 127.0.0.1, port: 5020, timeout: 250ms, backoff: {min: 50ms, max: 2s}}
devices:
  hc10:
    <<: *arm_device
    unit_id: 0
    max_gap: 0
    timeout: 100ms
    segments:
      hc10_state:
        direction: to_ros
        stale_after: 1s
        fields:
          arm: {type: Arm, from: {input: 0}}
          status: {type: "ARRAY[0..15] OF BOOL", from: {discrete: 0}}
          on: {type: BOOL, from: {holding: 99, bit: 15}}
          uptime: {type: TIME, from: {input: 40}}
          serial: {type: STRING, from: {input: 50, byte_order: little}}
      hc10_cmd:
        direction: to_device
        deadman: 250ms
        fields:
          target: {type: Joint}
          jog: {type: "ARRAY[0..5] OF REAL", to: {holding: 110}, min: -1, max: 1, on_range: refuse, safe: 0}
          mode: {type: UINT, to: {holding: 130}, safe: 0}
          lamp: {type: BOOL, to: {coil: 0}}
          horn: {type: BOOL, to: {coil: 1}, once: true}
          enable: {type: BOOL, to: {holding: 131}}
          note: {type: "STRING[8]", to: {holding: 140}, safe: "idle"}
          wait: {type: TIME, to: {holding: 150}, safe: [1, 500000000]}
# expect: 40:18: warning: devices.hc10.segments.hc10_cmd.deadman: deadman 250ms arms only once the writer advances the writer sequence; an unmodified ROBIN writer never advances the writer sequence, so for such a writer the deadman never arms and its commands pass unguarded (gatewayctl write and writers built for gatewayd advance it)
