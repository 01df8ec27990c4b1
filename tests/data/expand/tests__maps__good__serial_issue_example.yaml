# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
buses:
  bms_uart: {kind: serial, device: /dev/ttyS1, baudrate: 9600, parity: N, stopbits: 1, bytesize: 8, timeout: 500ms, backoff: {min: 500ms, max: 10s}}
  aux_uart: {kind: serial, device: /dev/ttyS2, baudrate: 115200, parity: N, stopbits: 1, bytesize: 8, timeout: 500ms, backoff: {min: 500ms, max: 10s}}
devices:
  bms:
    bus: bms_uart
    protocol: jbd
    poll: 1s
    cells: 16
    temperatures: 3
    technology: unknown
    overcurrent: 60.0
    segment: bms_state
  aux_bms:
    bus: aux_uart
    protocol: frames
    poll: 1s
    frame:
      start: '#'
      end: "\r\n"
      separator: ','
      checksum: xor8
    segments:
      aux_bms_state:
        direction: to_ros
        fields:
          voltage:
            type: REAL
            from:
              index: 0
            scale: 0.01
            unit: V
          current:
            type: REAL
            from:
              index: 1
            scale: 0.01
            unit: A
          soc:
            type: USINT
            from:
              regex: SOC=(\d+)
            unit: '%'
