# Serial-line settings out of range, parity read as a YAML boolean, keys of another bus kind.
buses:
  s1: {kind: modbus_rtu, device: /dev/ttyS1, baudrate: 100, parity: no, stopbits: 3, bytesize: 9}
  s2: {kind: modbus_rtu, device: /dev/ttyS2, parity: off}
  s3: {kind: modbus_rtu, device: /dev/ttyS3, parity: yes}
  s4: {kind: modbus_rtu, device: /dev/ttyS4, parity: X, silence: 2, timeout: 0ms}
  s5: {kind: modbus_rtu, host: 10.0.0.1}
  s6:
    kind: modbus_rtu
    device: /dev/ttyS6
    rs485: {mode: gpio, rts_active_low: true}
  s7: {kind: modbus_rtu, device: /dev/ttyS7, rs485: auto}
  s8: {kind: modbus_rtu_over_tcp, host: 10.0.0.8, baudrate: 9600}
  s9: {kind: modbus_udp, port: 70000}
  s10: {kind: modbus_rtu, device: /dev/ttyS10, backoff: {min: 2s, max: 1s}}
devices:
  d1:
    bus: s1
    segments:
      st: {direction: to_ros, fields: {a: {type: BOOL, from: {coil: 0}}}}
# expect: rtu_keys.yaml:3:56: buses.s1.baudrate: baudrate 100 is out of range 300..4000000
# expect: rtu_keys.yaml:3:69: buses.s1.parity: parity no is read as the boolean false, as YAML 1.1 reads unquoted no (write N for no parity)
# expect: rtu_keys.yaml:3:83: buses.s1.stopbits: stopbits 3 is out of range 1..2
# expect: rtu_keys.yaml:3:96: buses.s1.bytesize: bytesize 9 is out of range 7..8
# expect: rtu_keys.yaml:4:54: buses.s2.parity: parity off is read as the boolean false, as YAML 1.1 reads unquoted off (write N for no parity)
# expect: rtu_keys.yaml:5:54: buses.s3.parity: parity yes is read as the boolean true, as YAML 1.1 reads unquoted yes (write E for even or O for odd parity)
# expect: rtu_keys.yaml:6:54: buses.s4.parity: parity 'X' is not one of N, E, O (N none, E even, O odd)
# expect: rtu_keys.yaml:6:66: buses.s4.silence: duration 2 has no unit (write 2ms)
# expect: rtu_keys.yaml:6:78: buses.s4.timeout: duration 0ms must be positive
# expect: rtu_keys.yaml:7:7: buses.s5: missing required key 'device'
# expect: rtu_keys.yaml:7:26: buses.s5.host: unknown key 'host'
# expect: rtu_keys.yaml:11:19: buses.s6.rs485.mode: mode 'gpio' is not one of auto, ioctl, rts
# expect: rtu_keys.yaml:11:25: buses.s6.rs485.rts_active_low: unknown key 'rts_active_low' (did you mean rts_active_high?)
# expect: rtu_keys.yaml:12:53: buses.s7.rs485: expected a mapping, got the text 'auto'
# expect: rtu_keys.yaml:13:51: buses.s8.baudrate: unknown key 'baudrate'
# expect: rtu_keys.yaml:14:7: buses.s9: missing required key 'host'
# expect: rtu_keys.yaml:14:32: buses.s9.port: port 70000 is out of range 1..65535
# expect: rtu_keys.yaml:15:72: buses.s10.backoff: backoff min 2s is greater than max 1s
