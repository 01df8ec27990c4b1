# The metrics section: a host name where an IP address belongs, and a key it does not have.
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
metrics:
  listen: localhost:9102
  path: /metrics
# expect: 13:11: metrics.listen: 'localhost' is not an IP address (write 127.0.0.1 or [::1]: gatewayd binds one address and resolves no names)
# expect: 14:3: metrics.path: unknown key 'path'
