# Several unrelated errors: every one is reported, in file order.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 70000}
devices:
  conveyor:
    bus: plcc
    unit_id: 300
    poll: 100
    segments:
      conveyor_state:
        direction: to_ros
        fields:
          belt_speed: {type: REALL, from: {holding: 10}}
          count: {type: INT, from: {input: 4, encoding: uint32}}
          label: {type: "STRING[16]", frm: {holding: 30}}
      conveyor_cmd:
        direction: to_device
        fields:
          a: {type: REAL, to: {holding: 40}, min: 3, max: 1}
          b: {type: REAL, to: {holding: 41}}
  arm:
    bus: plc
    segments:
      conveyor_state:
        direction: to_ros
        fields:
          x: {type: REAL, from: {holding: 0}}
# expect: 3:50: buses.plc.port: port 70000 is out of range 1..65535
# expect: 6:10: devices.conveyor.bus: unknown bus 'plcc' (did you mean plc?)
# expect: 7:14: devices.conveyor.unit_id: unit_id 300 is out of range 0..255
# expect: 8:11: devices.conveyor.poll: duration 100 has no unit (write 100ms)
# expect: 13:30: devices.conveyor.segments.conveyor_state.fields.belt_speed.type: unknown type 'REALL' (did you mean REAL?)
# expect: 14:57: devices.conveyor.segments.conveyor_state.fields.count.from.encoding: uint32 values 0..4294967295 do not fit INT (-32768..32767)
# expect: 15:18: devices.conveyor.segments.conveyor_state.fields.label: missing required key 'from'
# expect: 15:39: devices.conveyor.segments.conveyor_state.fields.label.frm: unknown key 'frm' (did you mean from?)
# expect: 19:59: devices.conveyor.segments.conveyor_cmd.fields.a.max: min 3 is greater than max 1
# expect: 24:7: devices.arm.segments.conveyor_state: segment name 'conveyor_state' is already used by devices.conveyor.segments.conveyor_state at 10:7 (a segment name is a shm, semaphore and topic name: unique across all devices)
