# Every key of the new bus kinds; rs485 delays in mode auto and a short silence are warned about.
buses:
  line:
    kind: modbus_rtu
    device: /dev/ttyS4
    baudrate: 9600
    parity: O
    stopbits: 2
    bytesize: 8
    timeout: 300ms
    silence: 5ms
    turnaround: 250ms
    rs485: {mode: rts, rts_active_high: false, delay_before_tx: 200us, delay_before_rx: 1ms}
    backoff: {min: 50ms, max: 2s}
  fast: {kind: modbus_rtu, device: /dev/ttyS5, baudrate: 115200, parity: even, silence: 1ms,
         rs485: {delay_before_tx: 1ms}}
  defaults: {kind: modbus_rtu, device: /dev/ttyUSB0}
  gw: {kind: modbus_rtu_over_tcp, host: 10.0.0.2, port: 4001, timeout: 2s, backoff: {min: 1s, max: 30s}}
  udp: {kind: modbus_udp, host: 10.0.0.3}
devices:
  meter:
    bus: line
    unit_id: 247
    poll: 1s
    segments:
      meter_state: {direction: to_ros, fields: {power: {type: REAL, from: {input: 0}}}}
  behind_gw: {bus: gw, unit_id: 12, segments: {gw_state: {direction: to_ros, fields: {a: {type: BOOL, from: {coil: 0}}}}}}
  over_udp: {bus: udp, unit_id: 0, segments: {udp_state: {direction: to_ros, fields: {a: {type: BOOL, from: {coil: 0}}}}}}
  everyone: {bus: defaults, unit_id: 0, segments: {all_cmd: {direction: to_device, fields: {reset: {type: BOOL, to: {coil: 9}}}}}}
# expect: rtu_full.yaml:15:89: warning: buses.fast.silence: silence 1ms is shorter than the 1.75ms Modbus RTU asks for at 115200 baud (devices may take two frames for one; keep it unless every device on the line copes)
# expect: rtu_full.yaml:16:18: warning: buses.fast.rs485.delay_before_tx: delay_before_tx has no effect in rs485 mode auto (it applies to mode ioctl or rts)
