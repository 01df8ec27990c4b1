# Segment names must be unique across devices and differ from struct type names.
types:
  Axis:
    members:
      pos: {type: REAL, offset: 0}
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
  robot:
    bus: plc
    unit_id: 2
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
      Axis:
        direction: to_ros
        fields:
          axis: {type: Axis, from: {input: 0}}
  third:
    bus: plc
    unit_id: 3
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
# expect: 20:7: devices.robot.segments.state: segment name 'state' is already used by devices.conveyor.segments.state at 12:7 (a segment name is a shm, semaphore and topic name: unique across all devices)
# expect: 24:7: devices.robot.segments.Axis: segment name 'Axis' is also a type name (types.Axis at 3:3) (both become C struct names, which must differ)
# expect: 32:7: devices.third.segments.state: segment name 'state' is already used by devices.conveyor.segments.state at 12:7 (a segment name is a shm, semaphore and topic name: unique across all devices)
