buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 1502}
devices:
  conveyor: {bus: plc, profile: conveyor_plc_modbus}
