# Unknown keys at several levels, each with a did-you-mean.
gatway: {}
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, prot: 1502}
devices:
  conveyor:
    bus: plc
    pol: 100ms
    segments:
      state:
        direction: to_ros
        feilds: {}
        fields:
          speed: {type: REAL, from: {holding: 10, encodng: float32}, units: m/s}
# expect: 2:1: gatway: unknown key 'gatway' (did you mean gateway?)
# expect: 4:44: buses.plc.prot: unknown key 'prot' (did you mean port?)
# expect: 8:5: devices.conveyor.pol: unknown key 'pol' (did you mean poll?)
# expect: 12:9: devices.conveyor.segments.state.feilds: unknown key 'feilds' (did you mean fields?)
# expect: 14:51: devices.conveyor.segments.state.fields.speed.from.encodng: unknown key 'encodng' (did you mean encoding?)
# expect: 14:70: devices.conveyor.segments.state.fields.speed.units: unknown key 'units' (did you mean unit?)
