# A tab in indentation.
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
# expect: 6:1: YAML syntax error: while scanning for the next token, found character '\t' that cannot start any token
