# The health segment may not take the name of one of the map's segments: both would be one shm object.
gateway:
  health: {segment: state, period: 2s}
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
# expect: 3:11: gateway.health: the health segment 'state' has the name of a segment of the map (give `gateway.health.segment` another name)
