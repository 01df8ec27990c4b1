# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
types:
  Hc10Pose:
    members:
      x: {type: REAL, offset: 0, encoding: float32}
      y: {type: REAL, offset: 2, encoding: float32}
      z: {type: REAL, offset: 4, encoding: float32}
      rx: {type: REAL, offset: 6, encoding: float32}
      ry: {type: REAL, offset: 8, encoding: float32}
      rz: {type: REAL, offset: 10, encoding: float32}
    span: 12
buses:
  rs485: {kind: modbus_rtu, device: /dev/ttyS4, baudrate: 115200, parity: N, stopbits: 1, bytesize: 8, timeout: 200ms, turnaround: 100ms, backoff: {min: 100ms, max: 10s}}
  arm: {kind: modbus_tcp, host: 127.0.0.1, port: 1503, timeout: 1s, backoff: {min: 100ms, max: 10s}}
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 1502, timeout: 1s, backoff: {min: 100ms, max: 10s}}
devices:
  io1:
    bus: rs485
    unit_id: 3
    poll: 10ms
    segments:
      io_state:
        direction: to_ros
        fields:
          di0: {type: BOOL, from: {input: 0, bit: 0}}
          di1: {type: BOOL, from: {input: 0, bit: 1}}
          di2: {type: BOOL, from: {input: 0, bit: 2}}
          di3: {type: BOOL, from: {input: 0, bit: 3}}
          di4: {type: BOOL, from: {input: 0, bit: 4}}
          di5: {type: BOOL, from: {input: 0, bit: 5}}
          di6: {type: BOOL, from: {input: 0, bit: 6}}
          di7: {type: BOOL, from: {input: 0, bit: 7}}
          do0: {type: BOOL, from: {input: 2, bit: 0}}
          do1: {type: BOOL, from: {input: 2, bit: 1}}
          do2: {type: BOOL, from: {input: 2, bit: 2}}
          do3: {type: BOOL, from: {input: 2, bit: 3}}
          do4: {type: BOOL, from: {input: 2, bit: 4}}
          do5: {type: BOOL, from: {input: 2, bit: 5}}
          do6: {type: BOOL, from: {input: 2, bit: 6}}
          do7: {type: BOOL, from: {input: 2, bit: 7}}
          watchdog_expired: {type: BOOL, from: {input: 1, bit: 0}, restores_outputs: true}
      io_cmd:
        direction: to_device
        deadman: 500ms
        fields:
          do0: {type: BOOL, to: {coil: 0}, safe: false}
          do1: {type: BOOL, to: {coil: 1}, safe: false}
          do2: {type: BOOL, to: {coil: 2}, safe: false}
          do3: {type: BOOL, to: {coil: 3}, safe: false}
          do4: {type: BOOL, to: {coil: 4}, safe: false}
          do5: {type: BOOL, to: {coil: 5}, safe: false}
          do6: {type: BOOL, to: {coil: 6}, safe: false}
          do7: {type: BOOL, to: {coil: 7}, safe: false}
          watchdog_ms: {type: UINT, to: {holding: 16, encoding: uint16}, unit: ms, value: 500}
  zones:
    bus: rs485
    unit_id: 4
    poll: 50ms
    segments:
      zone_request:
        direction: to_device
        deadman: 300ms
        fields:
          field: {type: UINT, to: {holding: 0, encoding: uint16}, min: 0, max: 3, on_range: refuse, safe: 0}
          watchdog_ms: {type: UINT, to: {holding: 16, encoding: uint16}, unit: ms, value: 300}
      zone_state:
        direction: to_ros
        fields:
          requested_field: {type: UINT, from: {input: 2, encoding: uint16}}
          protective_clear: {type: BOOL, from: {input: 0, bit: 0}}
          warning_clear: {type: BOOL, from: {input: 0, bit: 1}}
          scanner_ok: {type: BOOL, from: {input: 0, bit: 2}}
          watchdog_expired: {type: BOOL, from: {input: 1, bit: 0}, restores_outputs: true}
  hc10:
    bus: arm
    unit_id: 1
    poll: 20ms
    segments:
      hc10_state:
        direction: to_ros
        fields:
          joints: {type: 'ARRAY[0..5] OF REAL', from: {input: 0, encoding: float32}, unit: rad}
          velocities: {type: 'ARRAY[0..5] OF REAL', from: {input: 12, encoding: float32}, unit: rad/s}
          tcp: {type: Hc10Pose, from: {input: 30}}
          heartbeat: {type: UINT, from: {input: 28, encoding: uint16}}
      hc10_status:
        direction: to_ros
        fields:
          status_word: {type: UINT, from: {input: 24, encoding: uint16}}
          servo_on: {type: BOOL, from: {input: 24, bit: 0}}
          running: {type: BOOL, from: {input: 24, bit: 1}}
          alarm: {type: BOOL, from: {input: 24, bit: 2}}
          estop: {type: BOOL, from: {input: 24, bit: 3}}
          in_position: {type: BOOL, from: {input: 24, bit: 4}}
          remote: {type: BOOL, from: {input: 24, bit: 5}}
          hold: {type: BOOL, from: {input: 24, bit: 6}}
          busy: {type: BOOL, from: {input: 24, bit: 7}}
          alarm_code: {type: UINT, from: {input: 25, encoding: uint16}}
          job: {type: UINT, from: {input: 26, encoding: uint16}}
          speed_override: {type: UINT, from: {input: 27, encoding: uint16}, unit: '%'}
          accepted_id: {type: UINT, from: {input: 42, encoding: uint16}}
          done_id: {type: UINT, from: {input: 43, encoding: uint16}}
          cmd_state: {type: UINT, from: {input: 44, encoding: uint16}}
          cmd_error: {type: UINT, from: {input: 45, encoding: uint16}}
      hc10_cmd:
        direction: to_device
        deadman: 500ms
        fields:
          servo_on: {type: BOOL, to: {holding: 100, encoding: uint16}}
          speed_override: {type: UINT, to: {holding: 103, encoding: uint16}, unit: '%', min: 0, max: 100, safe: 0}
          hold: {type: BOOL, to: {holding: 105, encoding: uint16}, safe: true}
      hc10_motion:
        direction: to_device
        fields:
          cmd_action: {type: UINT, to: {holding: 130, encoding: uint16}, min: 1, max: 4, on_range: refuse, once: true}
          cmd_job: {type: UINT, to: {holding: 131, encoding: uint16}, min: 0, max: 3, on_range: refuse, once: true}
          cmd_target: {type: 'ARRAY[0..5] OF REAL', to: {holding: 132, encoding: float32}, unit: rad, min: -3.66, max: 3.66, on_range: refuse, once: true}
          cmd_id: {type: UINT, to: {holding: 144, encoding: uint16}, once: true}
  conveyor:
    bus: plc
    unit_id: 1
    poll: 100ms
    segments:
      line1_conveyor_state:
        direction: to_ros
        fields:
          part_present: {type: BOOL, from: {coil: 0}}
          belt_speed: {type: REAL, from: {holding: 10, encoding: float32}, scale: 0.001, unit: m/s}
          parts_count: {type: UDINT, from: {input: 4, encoding: uint32}}
          temperature: {type: LREAL, from: {holding: 20, encoding: int16}, scale: 0.1, offset: -40.0, unit: degC}
          label: {type: 'STRING[16]', from: {holding: 30, encoding: string, count: 8}}
          infeed_sensor: {type: BOOL, from: {coil: 1}}
          belt_running: {type: BOOL, from: {coil: 2}}
          estop_ok: {type: BOOL, from: {discrete: 0}}
          guard_closed: {type: BOOL, from: {discrete: 1}}
          heartbeat: {type: UINT, from: {input: 0, encoding: uint16}}
          state: {type: UINT, from: {input: 1, encoding: uint16}}
          ramp: {type: REAL, from: {holding: 42, encoding: float32}, unit: m/s^2}
      line1_conveyor_cmd:
        direction: to_device
        deadman: 500ms
        fields:
          packing_done: {type: BOOL, to: {coil: 5}, once: true, safe: false}
          speed_setpoint: {type: REAL, to: {holding: 40, encoding: float32}, unit: m/s, min: 0.0, max: 2.5, safe: 0.0}
