buses:
  rs485: {kind: modbus_rtu, device: /dev/ttyS4, baudrate: 115200, parity: N, stopbits: 1, timeout: 200ms}
  arm:   {kind: modbus_tcp, host: 127.0.0.1, port: 1503}
  plc:   {kind: modbus_tcp, host: 127.0.0.1, port: 1502}
devices:
  io1:      {bus: rs485, unit_id: 3, profile: modbus_io_8di8do, poll: 10ms}
  zones:    {bus: rs485, unit_id: 4, profile: safety_zone_selector}
  hc10:     {bus: arm, unit_id: 1, profile: yaskawa_hc10_modbus, poll: 20ms}
  conveyor: {bus: plc, unit_id: 1, profile: conveyor_plc_modbus, poll: 100ms, prefix: line1_,
             overrides: {conveyor_state: {belt_speed: {scale: 0.001}}}}
