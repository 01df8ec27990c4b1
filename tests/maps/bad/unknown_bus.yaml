# Unknown bus kinds and bus references.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
  arm: {kind: modbus, host: 127.0.0.1}
  can0: {kind: canbus}
devices:
  conveyor:
    bus: plcc
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
  robot:
    bus: arm
    segments:
      robot_state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
  drive:
    bus: elsewhere
    segments:
      drive_state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
# expect: 4:15: buses.arm.kind: unknown bus kind 'modbus'; known kinds: modbus_tcp, modbus_rtu, modbus_rtu_over_tcp, modbus_udp, serial, canopen, can (did you mean modbus_udp?)
# expect: 5:16: buses.can0.kind: unknown bus kind 'canbus'; known kinds: modbus_tcp, modbus_rtu, modbus_rtu_over_tcp, modbus_udp, serial, canopen, can (did you mean can?)
# expect: 8:10: devices.conveyor.bus: unknown bus 'plcc' (did you mean plc?)
# expect: 22:10: devices.drive.bus: unknown bus 'elsewhere' (buses: arm, can0, plc)
