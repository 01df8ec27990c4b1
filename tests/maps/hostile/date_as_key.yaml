# A date-like key is a name, never constructed: only the bad value is refused.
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
          2024-02-30: {type: REAL, from: {input: 2}}
          x: {type: REAL, from: {input: 4}, scale: 2023-02-29}
# expect: 12:11: devices.press.segments.press_state.fields.2024-02-30: field name '2024-02-30' is not a C identifier (field names become C struct members and ROS message fields: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 13:52: devices.press.segments.press_state.fields.x.scale: cannot read '2023-02-29' as a date: day is out of range for month (quote it if it is text: "2023-02-29")
