# A mode that locks the daemon itself out.
gateway:
  shm: {mode: "0440"}
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
# expect: 3:15: gateway.shm.mode: mode 0440 does not let gatewayd (the owner) read and write
