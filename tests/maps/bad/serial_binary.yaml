# Mistakes in binary frames devices: the record's shape and fields at byte offsets.
buses:
  aux: {kind: serial, device: /dev/ttyS2}
  aux2: {kind: serial, device: /dev/ttyS3}
devices:
  meter:
    bus: aux
    protocol: frames
    frame: {format: binary, start: "AA 5", length: 10, checksum: sum8, checksum_order: middle, end: "\n"}
    segments:
      meter_state:
        direction: to_ros
        fields:
          v: {type: REAL, from: {offset: 2, encoding: uint16}}
  sensor:
    bus: aux2
    protocol: frames
    frame: {format: binary, start: "AA55", length: 8, checksum: crc16_modbus}
    segments:
      sensor_state:
        direction: to_ros
        fields:
          past_end: {type: REAL, from: {offset: 5, encoding: uint16}}
          in_start: {type: REAL, from: {offset: 1, encoding: uint8}}
          wrong_enc: {type: REAL, from: {offset: 2, encoding: u16}}
          float_int: {type: INT, from: {offset: 2, encoding: float32}}
          by_index: {type: REAL, from: {index: 0, encoding: uint8, offset: 2}}
          order: {type: REAL, from: {offset: 2, encoding: uint8, byte_order: middle}}
          text: {type: "STRING[4]", from: {offset: 2, encoding: uint8}}
  tiny:
    bus: aux2
    protocol: frames
    frame: {format: bin, start: "AA"}
    segments:
      tiny_state: {direction: to_ros, fields: {x: {type: REAL, from: {offset: 1, encoding: uint8}}}}
# expect: 9:36: devices.meter.frame.start: a binary record's start is its first bytes in hex (e.g. start: "AA 55")
# expect: 9:88: devices.meter.frame.checksum_order: checksum_order 'middle' is not one of big, little
# expect: 9:96: devices.meter.frame.end: 'end' applies to text records (format: text)
# expect: 23:49: devices.sensor.segments.sensor_state.fields.past_end.from.offset: offset 5 and 2 byte(s) of uint16 do not fit between the record's start (2 byte(s)) and its checksum (from byte 6)
# expect: 24:49: devices.sensor.segments.sensor_state.fields.in_start.from.offset: offset 1 and 1 byte(s) of uint8 do not fit between the record's start (2 byte(s)) and its checksum (from byte 6)
# expect: 25:63: devices.sensor.segments.sensor_state.fields.wrong_enc.from.encoding: encoding 'u16' is not one of int8, uint8, int16, uint16, int32, uint32, int64, uint64, float32, float64 (did you mean uint16?)
# expect: 26:62: devices.sensor.segments.sensor_state.fields.float_int.from.encoding: float32 does not fit INT (use REAL or LREAL)
# expect: 27:41: devices.sensor.segments.sensor_state.fields.by_index.from.index: 'index' locates a field in a text record
# expect: 28:78: devices.sensor.segments.sensor_state.fields.order.from.byte_order: byte_order 'middle' is not one of big, little
# expect: 29:17: devices.sensor.segments.sensor_state.fields.text: a binary field is a number or BOOL (or an array of them)
# expect: 33:12: devices.tiny.frame: missing required key 'length'
# expect: 33:21: devices.tiny.frame.format: format 'bin' is not one of text, binary (did you mean binary?)
