# An invalid date as the value of a real key.
buses:
  plc: {kind: modbus_tcp, host: 2024-13-01}
devices:
  press:
    bus: plc
    segments:
      press_state:
        direction: to_ros
        fields:
          pressure: {type: REAL, from: {input: 0}}
# expect: 3:33: buses.plc.host: cannot read '2024-13-01' as a date: month must be in 1..12 (quote it if it is text: "2024-13-01")
# expect: 3:33: buses.plc.host: 'host' is required; got null
