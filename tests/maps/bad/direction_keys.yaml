# Keys of one direction used on the other, each saying why; an unknown direction.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        deadman: 500ms
        fields:
          speed: {type: REAL, from: {holding: 10}, to: {holding: 10}, min: 0, max: 1, safe: 0, once: true, on_range: clamp}
      cmd:
        direction: to_device
        stale_after: 1s
        fields:
          speed: {type: REAL, from: {holding: 20}, to: {holding: 20}}
      which:
        direction: sideways
        fields:
          speed: {type: REAL, from: {holding: 30}}
# expect: 10:9: devices.conveyor.segments.state.deadman: 'deadman' guards commands, so it applies to to_device segments only
# expect: 12:52: devices.conveyor.segments.state.fields.speed.to: 'to' is where a to_device field is written; a to_ros field is read: use 'from'
# expect: 12:71: devices.conveyor.segments.state.fields.speed.min: 'min' limits commands, so it applies to to_device fields only
# expect: 12:79: devices.conveyor.segments.state.fields.speed.max: 'max' limits commands, so it applies to to_device fields only
# expect: 12:87: devices.conveyor.segments.state.fields.speed.safe: 'safe' is written to the device when commands stop, so it applies to to_device fields only
# expect: 12:96: devices.conveyor.segments.state.fields.speed.once: 'once' marks a command that is never replayed, so it applies to to_device fields only
# expect: 12:108: devices.conveyor.segments.state.fields.speed.on_range: 'on_range' says what an out-of-range command does, so it applies to to_device fields only
# expect: 15:9: devices.conveyor.segments.cmd.stale_after: 'stale_after' ages samples read from the device, so it applies to to_ros segments only
# expect: 17:31: devices.conveyor.segments.cmd.fields.speed.from: 'from' is where a to_ros field is read; a to_device field is written: use 'to'
# expect: 19:20: devices.conveyor.segments.which.direction: direction 'sideways' is not one of to_ros, to_device
