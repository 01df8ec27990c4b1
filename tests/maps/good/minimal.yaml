# Every optional key left out: the defaults documented in docs/config.md.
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
