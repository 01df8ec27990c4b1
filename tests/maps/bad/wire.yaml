# from:/to: mappings: tables, layout keys, read-only tables.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        fields:
          none: {type: REAL, from: {encoding: float32}}
          two: {type: REAL, from: {holding: 1, input: 1}}
          coil_enc: {type: BOOL, from: {coil: 0, encoding: uint16, word_order: little}}
          coil_real: {type: REAL, from: {discrete: 0}}
          bitenc: {type: BOOL, from: {holding: 3, bit: 2, encoding: uint16}}
          count_num: {type: INT, from: {holding: 4, count: 2}}
          arr_bit: {type: "ARRAY[0..3] OF BOOL", from: {holding: 5, bit: 1}}
          time_count: {type: TIME, from: {holding: 6, count: 2, bit: 1}}
          bad_order: {type: REAL, from: {holding: 10, byte_order: middle}}
          bad_enc: {type: REAL, from: {holding: 12, encoding: float}}
          not_map: {type: REAL, from: 12}
      cmd:
        direction: to_device
        fields:
          ro_input: {type: REAL, to: {input: 0}}
          ro_discrete: {type: BOOL, to: {discrete: 0}}
          one_bit: {type: BOOL, to: {holding: 5, bit: 1}}
          whole_word: {type: BOOL, to: {holding: 6}}
# expect: 11:36: devices.conveyor.segments.state.fields.none.from: needs one of coil, discrete, input, holding with its zero-based address
# expect: 12:48: devices.conveyor.segments.state.fields.two.from.input: 'input' and 'holding' both given; a field has one table
# expect: 13:50: devices.conveyor.segments.state.fields.coil_enc.from.encoding: coils hold single bits; 'encoding' does not apply
# expect: 13:68: devices.conveyor.segments.state.fields.coil_enc.from.word_order: coils hold single bits; 'word_order' does not apply
# expect: 14:41: devices.conveyor.segments.state.fields.coil_real.from: discrete inputs hold single bits; a field of type REAL needs input or holding registers
# expect: 15:69: devices.conveyor.segments.state.fields.bitenc.from.encoding: bit: implies encoding bit, not uint16
# expect: 16:53: devices.conveyor.segments.state.fields.count_num.from.count: count applies to encoding string only
# expect: 17:69: devices.conveyor.segments.state.fields.arr_bit.from.bit: bit selects one bit of one register; an ARRAY cannot use it (map the bits to coils or discrete inputs, or give each bit its own BOOL field)
# expect: 18:55: devices.conveyor.segments.state.fields.time_count.from.count: TIME is two uint32 registers (secs, then nsecs); 'count' does not apply
# expect: 18:65: devices.conveyor.segments.state.fields.time_count.from.bit: TIME is two uint32 registers (secs, then nsecs); 'bit' does not apply
# expect: 19:67: devices.conveyor.segments.state.fields.bad_order.from.byte_order: byte_order 'middle' is not one of big, little
# expect: 20:63: devices.conveyor.segments.state.fields.bad_enc.from.encoding: encoding 'float' is not one of int16, uint16, int32, uint32, int64, uint64, float32, float64, string, bit (did you mean float64?)
# expect: 21:39: devices.conveyor.segments.state.fields.not_map.from: expected a mapping, got the number 12
# expect: 25:39: devices.conveyor.segments.cmd.fields.ro_input.to.input: input registers are read-only; 'to' takes coil or holding
# expect: 26:42: devices.conveyor.segments.cmd.fields.ro_discrete.to.discrete: discrete inputs are read-only; 'to' takes coil or holding
# expect: 27:50: devices.conveyor.segments.cmd.fields.one_bit.to.bit: one bit of a register cannot be written: FC6/FC16 write whole registers (map the command to a coil, or to a whole holding register, which a BOOL sets to 0 or 1)
