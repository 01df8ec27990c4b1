# A YAML syntax error is a located problem too.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1
devices:
  conveyor:
    bus: plc
# expect: 4:8: YAML syntax error: while parsing a flow mapping, expected ',' or '}', but got ':'
