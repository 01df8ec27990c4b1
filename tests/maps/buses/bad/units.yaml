# Unit ids on serial lines: 1..247, and 0 (broadcast) only for a device with only to_device segments.
buses:
  line: {kind: modbus_rtu, device: /dev/ttyS1, baudrate: 19200}
  gw: {kind: modbus_rtu_over_tcp, host: 10.0.0.2, port: 4001}
  tcp: {kind: modbus_tcp, host: 127.0.0.1}
x-read: &read {direction: to_ros, fields: {a: {type: BOOL, from: {coil: 0}}}}
devices:
  high: {bus: line, unit_id: 248, segments: {high_state: *read}}
  listen:
    bus: line
    unit_id: 0
    segments:
      listen_cmd: {direction: to_device, fields: {a: {type: BOOL, to: {coil: 20}}}}
      listen_state: *read
  via_gw: {bus: gw, unit_id: 0, segments: {gw_state: *read}}
  broadcast: {bus: line, unit_id: 0, segments: {all_cmd: {direction: to_device, fields: {a: {type: BOOL, to: {coil: 21}}}}}}
  tcp_zero: {bus: tcp, unit_id: 0, segments: {tcp0_state: *read}}
  tcp_high: {bus: tcp, unit_id: 255, segments: {tcp255_state: *read}}
  io: {bus: line, unit_id: 0, profile: modbus_io_8di8do}
# expect: units.yaml:8:30: devices.high.unit_id: unit_id 248 is out of range 1..247 on modbus_rtu bus 'line' (a serial line addresses units 1..247 (248..255 are reserved); 0 broadcasts commands)
# expect: units.yaml:11:14: devices.listen.unit_id: unit_id 0 is the broadcast address: no device answers it, so to_ros segment 'listen_state' can never be read (broadcast suits devices with only to_device segments; give this device its own unit id 1..247)
# expect: units.yaml:15:30: devices.via_gw.unit_id: unit_id 0 is the broadcast address: no device answers it, so to_ros segment 'gw_state' can never be read (broadcast suits devices with only to_device segments; give this device its own unit id 1..247)
# expect: units.yaml:19:28: devices.io.unit_id: unit_id 0 is the broadcast address: no device answers it, so to_ros segment 'io_state' can never be read (broadcast suits devices with only to_device segments; give this device its own unit id 1..247)
# expect: gatewayd/profiles/modbus_io_8di8do.yaml:43:14: warning: (via devices.io) segments.io_cmd.deadman: deadman 500ms arms only once the writer advances the writer sequence; an unmodified ROBIN writer never advances the writer sequence, so for such a writer the deadman never arms and its commands pass unguarded (gatewayctl write and writers built for gatewayd advance it)
