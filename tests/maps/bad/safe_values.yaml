# min/max/safe of the wrong type, out of range, or not representable on the wire.
types:
  Twist:
    members:
      linear: {type: REAL, offset: 0}
      angular: {type: REAL, offset: 2}
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      cmd:
        direction: to_device
        deadman: 1s
        fields:
          go: {type: BOOL, to: {coil: 0}, safe: 0}
          speed: {type: REAL, to: {holding: 0}, min: 0, max: 2.5, safe: 3}
          mode: {type: INT, to: {holding: 2}, safe: 1.5}
          small: {type: USINT, to: {holding: 3}, safe: 300}
          backwards: {type: REAL, to: {holding: 4}, min: 5, max: 1}
          flag_limited: {type: BOOL, to: {coil: 1}, min: 0}
          int_min: {type: INT, to: {holding: 6}, min: 0.5, max: 40000}
          text_min: {type: "STRING[4]", to: {holding: 7}, max: 3}
          label: {type: "STRING[4]", to: {holding: 40}, safe: "toolong"}
          cramped: {type: "STRING[8]", to: {holding: 9, count: 1}, safe: "abc"}
          text_num: {type: "STRING[4]", to: {holding: 20}, safe: 5}
          stamp: {type: TIME, to: {holding: 11}, safe: [1, 1000000000]}
          stamp2: {type: TIME, to: {holding: 15}, safe: 5}
          jog: {type: "ARRAY[0..2] OF REAL", to: {holding: 22}, safe: [0, 0]}
          jog2: {type: "ARRAY[0..1] OF REAL", to: {holding: 28}, safe: [0, true]}
          twist: {type: Twist, to: {holding: 32}, safe: {linear: 0, angualr: 0}}
          raw_fit: {type: REAL, to: {holding: 36, encoding: int16}, scale: 0.001, safe: 40}
          str_bool: {type: BOOL, to: {coil: 2}, safe: "false"}
# expect: 17:49: devices.conveyor.segments.cmd.fields.go.safe: expected true or false for BOOL, got the number 0
# expect: 18:73: devices.conveyor.segments.cmd.fields.speed.safe: safe 3 is outside min..max 0..2.5
# expect: 19:53: devices.conveyor.segments.cmd.fields.mode.safe: safe 1.5 is not an integer; INT holds integers
# expect: 20:56: devices.conveyor.segments.cmd.fields.small.safe: safe 300 is out of USINT's range 0..255
# expect: 21:66: devices.conveyor.segments.cmd.fields.backwards.max: min 5 is greater than max 1
# expect: 22:58: devices.conveyor.segments.cmd.fields.flag_limited.min: min applies to numeric fields, not BOOL
# expect: 23:55: devices.conveyor.segments.cmd.fields.int_min.min: min 0.5 is not an integer; INT holds integers
# expect: 23:65: devices.conveyor.segments.cmd.fields.int_min.max: max 40000 is out of INT's range -32768..32767
# expect: 24:64: devices.conveyor.segments.cmd.fields.text_min.max: max applies to numeric fields, not STRING[4]
# expect: 25:63: devices.conveyor.segments.cmd.fields.label.safe: safe text is 7 characters; this field holds 4
# expect: 26:74: devices.conveyor.segments.cmd.fields.cramped.safe: safe text is 3 characters; this field holds 2
# expect: 27:66: devices.conveyor.segments.cmd.fields.text_num.safe: expected text, got the number 5
# expect: 28:60: devices.conveyor.segments.cmd.fields.stamp.safe[1]: nsecs 1000000000 is out of range 0..999999999
# expect: 29:57: devices.conveyor.segments.cmd.fields.stamp2.safe: expected [secs, nsecs], got the number 5
# expect: 30:71: devices.conveyor.segments.cmd.fields.jog.safe: needs 3 values for ARRAY[0..2] OF REAL, got 2
# expect: 31:76: devices.conveyor.segments.cmd.fields.jog2.safe[1]: expected a number, got true (a boolean)
# expect: 32:36: devices.conveyor.segments.cmd.fields.twist.to: struct fields cannot be written yet (give each member its own field)
# expect: 32:57: devices.conveyor.segments.cmd.fields.twist.safe: struct fields cannot be written yet, so they have no safe value
# expect: 33:89: devices.conveyor.segments.cmd.fields.raw_fit.safe: safe 40 needs raw 40000, which int16 (-32768..32767) cannot hold
# expect: 34:55: devices.conveyor.segments.cmd.fields.str_bool.safe: expected true or false for BOOL, got the text 'false'
