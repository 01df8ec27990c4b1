# The health segment: a period out of range, an unknown key, a name that is not a C identifier.
gateway:
  health:
    segment: 9lives
    period: 50ms
    rate: 1s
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
# expect: 4:14: gateway.health.segment: segment name '9lives' is not a C identifier (segment names become shm, semaphore, C struct and ROS topic names: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 5:13: gateway.health.period: the health period must be between 100ms and 60s (diagnostics are read about once a second)
# expect: 6:5: gateway.health.rate: unknown key 'rate'
