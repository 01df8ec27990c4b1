# An invalid date in an ignored x- key is still read, and refused where it is.
x-note: 2024-02-30
buses:
  plc: {kind: modbus_tcp, host: plc.local}
devices:
  press:
    bus: plc
    segments:
      press_state:
        direction: to_ros
        fields:
          pressure: {type: REAL, from: {input: 0}}
# expect: 2:9: x-note: cannot read '2024-02-30' as a date: day is out of range for month (quote it if it is text: "2024-02-30")
