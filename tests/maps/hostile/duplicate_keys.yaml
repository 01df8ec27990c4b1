# Duplicate keys at the top, in an x- key and twice more; the dropped values are not read.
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
x-a: 1
x-a: 2024-02-30
devices: {}
buses: {plc: {kind: modbus_tcp, host: a, host: b, host: !!int c}}
# expect: 13:1: x-a: duplicate key 'x-a' (first at 12:1)
# expect: 14:1: devices: duplicate key 'devices' (first at 4:1)
# expect: 15:1: buses: duplicate key 'buses' (first at 2:1)
