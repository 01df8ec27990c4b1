# Duplicate YAML keys at every level, each naming the first.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, host: 10.0.0.1}
devices:
  conveyor:
    bus: plc
    poll: 100ms
    poll: 200ms
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
          speed: {type: REAL, from: {holding: 12}}
  conveyor:
    bus: plc
    segments: {}
# expect: 3:44: buses.plc.host: duplicate key 'host' (first at 3:27)
# expect: 8:5: devices.conveyor.poll: duplicate key 'poll' (first at 7:5)
# expect: 14:11: devices.conveyor.segments.state.fields.speed: duplicate key 'speed' (first at 13:11)
# expect: 15:3: devices.conveyor: duplicate key 'conveyor' (first at 5:3)
