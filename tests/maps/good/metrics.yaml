# The metrics endpoint on every IPv4 interface: allowed, and warned about (it opens a port to the network).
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
  listen: 0.0.0.0:9102
# expect: 13:11: warning: metrics.listen: gatewayd will serve its metrics to the network on 0.0.0.0:9102 (it shows every device, bus and segment to anyone who connects: listen on 127.0.0.1 behind a local agent or tunnel, or let only the scraper in (the unit's IPAddressAllow, docs/metrics.md))
