# The issue's serial example (issue 5), verbatim: a JBD BMS and a frames device on two UARTs.
buses:
  bms_uart: {kind: serial, device: /dev/ttyS1, baudrate: 9600}
  aux_uart: {kind: serial, device: /dev/ttyS2, baudrate: 115200}
devices:
  bms:
    bus: bms_uart
    protocol: jbd          # jbd | daly | frames
    poll: 1s
    cells: 16
    temperatures: 3
    segment: bms_state     # the segment's name; bms_state by default
    overcurrent: 60        # A, alarm threshold
  aux_bms:
    bus: aux_uart
    protocol: frames
    frame: {start: "#", end: "\r\n", separator: ",", checksum: xor8}
    segments:
      aux_bms_state:
        direction: to_ros
        fields:
          voltage: {type: REAL, from: {index: 0}, scale: 0.01, unit: V}
          current: {type: REAL, from: {index: 1}, scale: 0.01, unit: A}
          soc:     {type: USINT, from: {regex: "SOC=(\\d+)"}, unit: "%"}
