# A byte that is not UTF-8, reported where it is.
buses:
  plc: {kind: modbus_tcp, host: plc.ÿþlocal}
devices:
  press:
    bus: plc
    segments:
      press_state:
        direction: to_ros
        fields:
          pressure: {type: REAL, from: {input: 0}}
# expect: 3:37: the map is not UTF-8 text
