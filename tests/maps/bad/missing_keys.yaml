# Required keys missing, reported at the mapping that lacks them.
buses:
  plc: {host: 127.0.0.1}
  plc2: {kind: modbus_tcp}
devices:
  conveyor:
    segments:
      state:
        fields:
          speed: {from: {holding: 10}}
      state2:
        direction: to_ros
        fields:
          speed: {type: REAL}
          temp: {type: REAL, from: {encoding: int16}}
      state3:
        direction: to_ros
  empty_device:
    bus: plc2
# expect: 3:8: buses.plc: missing required key 'kind'
# expect: 4:9: buses.plc2: missing required key 'host'
# expect: 7:5: devices.conveyor: missing required key 'bus'
# expect: 9:9: devices.conveyor.segments.state: missing required key 'direction'
# expect: 10:18: devices.conveyor.segments.state.fields.speed: missing required key 'type'
# expect: 14:18: devices.conveyor.segments.state2.fields.speed: missing required key 'from'
# expect: 15:36: devices.conveyor.segments.state2.fields.temp.from: needs one of coil, discrete, input, holding with its zero-based address
# expect: 17:9: devices.conveyor.segments.state3: missing required key 'fields'
# expect: 19:5: devices.empty_device: missing required key 'segments'
