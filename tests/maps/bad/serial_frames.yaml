# Mistakes in frames devices: the frame, segment directions and fields taken from records.
buses:
  aux: {kind: serial, device: /dev/ttyS2, baudrate: 115200}
devices:
  noframe:
    bus: aux
    protocol: frames
    cells: 4
    segments:
      nf_state:
        direction: to_ros
        fields:
          v: {type: REAL, from: {index: 0}}
  sensor:
    bus: aux
    protocol: frames
    frame: {start: "#", separator: ",", checksum: crc16, stop: "\n"}
    segments:
      commands:
        direction: to_device
        fields:
          x: {type: REAL, from: {index: 0}}
      readings:
        direction: to_ros
        fields:
          both: {type: REAL, from: {index: 0, regex: "a=(\\d+)"}}
          none: {type: REAL, from: {}}
          nogroup: {type: REAL, from: {regex: "a=\\d+"}}
          badre: {type: REAL, from: {regex: "a=(\\d+"}}
          arr_re: {type: "ARRAY[0..2] OF REAL", from: {regex: "a=(\\d+)"}}
          tm: {type: TIME, from: {index: 1}}
          flag: {type: BOOL, from: {index: 2}, scale: 2}
          count: {type: INT, from: {index: 3}, scale: 0.5}
          zero: {type: REAL, from: {index: 4}, scale: 0}
          far: {type: REAL, from: {index: 2000}}
          lim: {type: REAL, from: {index: 1}, min: 0}
  empty:
    bus: aux
    protocol: frames
    frame: {end: "\n", checksum: none, max_length: 0}
    segments: {}
# expect: 6:5: devices.noframe: missing required key 'frame'
# expect: 8:5: devices.noframe.cells: 'cells' applies to jbd and daly devices
# expect: 17:12: devices.sensor.frame: missing required key 'end'
# expect: 17:51: devices.sensor.frame.checksum: checksum 'crc16' is not one of none, sum8, xor8, crc16_modbus
# expect: 17:58: devices.sensor.frame.stop: unknown key 'stop'
# expect: 20:20: devices.sensor.segments.commands.direction: direction 'to_device' is not possible here (a frames device only reads: its segments are to_ros)
# expect: 26:36: devices.sensor.segments.readings.fields.both.from: give exactly one of index, regex (index: the field's position after splitting at the separator; regex: a pattern with a group)
# expect: 27:36: devices.sensor.segments.readings.fields.none.from: missing 'index' or 'regex' (index: the field's position after splitting at the separator; regex: a pattern with a group)
# expect: 28:47: devices.sensor.segments.readings.fields.nogroup.from.regex: the pattern has no group (put the value in parentheses: 'SOC=(\d+)')
# expect: 29:45: devices.sensor.segments.readings.fields.badre.from.regex: not a regular expression: missing ), unterminated subpattern at position 2
# expect: 30:63: devices.sensor.segments.readings.fields.arr_re.from.regex: a regex gives one value; an array field needs 'index'
# expect: 31:15: devices.sensor.segments.readings.fields.tm: a frames field is a number, BOOL or STRING (or an array of numbers or BOOLs)
# expect: 32:55: devices.sensor.segments.readings.fields.flag.scale: scale applies to numeric fields
# expect: 33:55: devices.sensor.segments.readings.fields.count.scale: scale 0.5 would not give whole numbers for INT (use REAL or LREAL)
# expect: 34:55: devices.sensor.segments.readings.fields.zero.scale: scale must not be 0
# expect: 35:43: devices.sensor.segments.readings.fields.far.from.index: index 2000 is out of range 0..1023
# expect: 36:47: devices.sensor.segments.readings.fields.lim.min: unknown key 'min'
# expect: 40:52: devices.empty.frame.max_length: max_length 0 is out of range 1..4096
# expect: 41:15: devices.empty.segments: a device needs at least one segment
