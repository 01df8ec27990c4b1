gateway: [shm]
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: "1502", timeout: true}
devices:
  conveyor:
    bus: [plc]
    unit_id: 1.5
    write_fc: 16
    max_gap: yes
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: 5, from: {holding: "10"}, unit: 3, scale: fast}
          flag: REAL
      cmd:
        direction: to_device
        fields:
          go: {type: BOOL, to: [coil, 1], once: 1}
# expect: 1:10: gateway: expected a mapping, got a list
# expect: 3:50: buses.plc.port: expected an integer, got the text '1502'
# expect: 3:67: buses.plc.timeout: expected a duration such as 100ms, got true (a boolean)
# expect: 6:10: devices.conveyor.bus: expected text, got a list
# expect: 7:14: devices.conveyor.unit_id: expected an integer, got the number 1.5
# expect: 8:15: devices.conveyor.write_fc: expected one of auto, single, multiple, got the number 16
# expect: 9:14: devices.conveyor.max_gap: expected an integer, got yes (a boolean)
# expect: 14:25: devices.conveyor.segments.state.fields.speed.type: expected a type name, got the number 5
# expect: 14:44: devices.conveyor.segments.state.fields.speed.from.holding: expected an integer, got the text '10'
# expect: 14:57: devices.conveyor.segments.state.fields.speed.unit: expected text, got the number 3
# expect: 14:67: devices.conveyor.segments.state.fields.speed.scale: expected a number, got the text 'fast'
# expect: 15:17: devices.conveyor.segments.state.fields.flag: expected a mapping, got the text 'REAL'
# expect: 19:32: devices.conveyor.segments.cmd.fields.go.to: expected a mapping, got a list
# expect: 19:49: devices.conveyor.segments.cmd.fields.go.once: expected true or false, got the number 1
