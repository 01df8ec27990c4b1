# Durations need a unit and must be positive.
gateway:
  shm: {lock_timeout: 0ms}
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, timeout: 1.5, backoff: {min: 10 ms, max: 1m}}
devices:
  conveyor:
    bus: plc
    poll: 100
    timeout: -5ms
    segments:
      state:
        direction: to_ros
        stale_after: 3 seconds
        fields:
          speed: {type: REAL, from: {holding: 10}}
      cmd:
        direction: to_device
        deadman: fast
        fields:
          speed: {type: REAL, to: {holding: 10}}
  arm:
    bus: plc
    unit_id: 2
    poll: true
    segments:
      arm_state:
        direction: to_ros
        stale_after: 2h
        fields:
          speed: {type: REAL, from: {holding: 10}}
# expect: 3:23: gateway.shm.lock_timeout: duration 0ms must be positive
# expect: 5:53: buses.plc.timeout: duration 1.5 has no unit (write 1.5s)
# expect: 5:85: buses.plc.backoff.max: unknown unit 'm' in duration '1m' (write min for minutes or ms for milliseconds)
# expect: 9:11: devices.conveyor.poll: duration 100 has no unit (write 100ms)
# expect: 10:14: devices.conveyor.timeout: duration -5ms must be positive
# expect: 14:22: devices.conveyor.segments.state.stale_after: unknown unit 'seconds' in duration '3 seconds' (units: us, ms, s, min, h)
# expect: 19:18: devices.conveyor.segments.cmd.deadman: 'fast' is not a duration (write a number and a unit: us, ms, s, min or h)
# expect: 25:11: devices.arm.poll: expected a duration such as 100ms, got true (a boolean)
