# Encodings that cannot carry what the field's type needs, read and write rules.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        fields:
          fine_lreal: {type: LREAL, from: {holding: 0, encoding: int16}, scale: 0.1}
          fine_byte: {type: USINT, from: {holding: 1}}
          fine_dint: {type: DINT, from: {holding: 2, encoding: uint16}, scale: 10, offset: -5}
          count: {type: INT, from: {input: 4, encoding: uint32}}
          sign: {type: UINT, from: {input: 6, encoding: int16}}
          floaty: {type: DINT, from: {input: 7, encoding: float32}}
          tenths: {type: INT, from: {input: 9}, scale: 0.1}
          half: {type: DINT, from: {input: 10}, offset: 0.5}
          doubled: {type: INT, from: {input: 12}, scale: 2}
          narrow: {type: REAL, from: {input: 13, encoding: float64}}
          text: {type: REAL, from: {input: 17, encoding: string}}
          word: {type: "STRING[4]", from: {input: 18, encoding: uint16}}
          flag: {type: BOOL, from: {input: 19, encoding: float32}}
          nobit: {type: BOOL, from: {input: 21, encoding: bit}}
          bitint: {type: INT, from: {input: 22, bit: 2}}
          big: {type: ULINT, from: {input: 23, encoding: uint64}}
          neg: {type: ULINT, from: {input: 27, encoding: int64}}
          bool_scaled: {type: BOOL, from: {input: 31}, scale: 2}
          time_enc: {type: TIME, from: {input: 32, encoding: uint32}}
          count_int: {type: INT, from: {input: 36, count: 2}}
          arr: {type: "ARRAY[0..3] OF INT", from: {input: 40, encoding: int32}}
      cmd:
        direction: to_device
        fields:
          setpoint: {type: INT, to: {holding: 100, encoding: uint16}}
          setpoint_ok: {type: INT, to: {holding: 101, encoding: uint16}, min: 0, max: 1000}
          wide: {type: DINT, to: {holding: 102, encoding: int16}}
          wide_ok: {type: DINT, to: {holding: 103, encoding: int16}, min: -100, max: 100}
          scaled: {type: REAL, to: {holding: 104, encoding: int16}, scale: 0.001, min: 0, max: 50}
          scaled_ok: {type: REAL, to: {holding: 105, encoding: int16}, scale: 0.01, min: 0, max: 50}
          unbounded_real: {type: REAL, to: {holding: 106, encoding: int16}, scale: 0.1}
          int_to_float: {type: DINT, to: {holding: 108, encoding: float32}}
# expect: 14:57: devices.conveyor.segments.state.fields.count.from.encoding: uint32 values 0..4294967295 do not fit INT (-32768..32767)
# expect: 15:57: devices.conveyor.segments.state.fields.sign.from.encoding: int16 values -32768..32767 do not fit UINT (0..65535)
# expect: 16:59: devices.conveyor.segments.state.fields.floaty.from.encoding: float32 values have fractions; DINT holds integers (use REAL)
# expect: 17:56: devices.conveyor.segments.state.fields.tenths.scale: scale 0.1 makes fractions; INT holds integers (use REAL)
# expect: 18:57: devices.conveyor.segments.state.fields.half.offset: offset 0.5 makes fractions; DINT holds integers (use REAL)
# expect: 19:38: devices.conveyor.segments.state.fields.doubled.from.encoding: int16 values -32768..32767 become -65536..65534 after scale 2 and offset 0, which do not fit INT (-32768..32767)
# expect: 20:60: devices.conveyor.segments.state.fields.narrow.from.encoding: float64 values do not fit REAL (float32); use LREAL or encoding float32
# expect: 21:58: devices.conveyor.segments.state.fields.text.from.encoding: encoding string needs a STRING field, not REAL
# expect: 22:65: devices.conveyor.segments.state.fields.word.from.encoding: a STRING field needs encoding string, not uint16
# expect: 23:58: devices.conveyor.segments.state.fields.flag.from.encoding: a BOOL field takes encoding bit or an integer encoding, not float32
# expect: 24:59: devices.conveyor.segments.state.fields.nobit.from.encoding: encoding bit needs bit: 0..15 to choose the bit
# expect: 25:54: devices.conveyor.segments.state.fields.bitint.from.bit: bit: needs a BOOL field, not INT
# expect: 27:58: devices.conveyor.segments.state.fields.neg.from.encoding: int64 values -9223372036854775808..9223372036854775807 do not fit ULINT (0..18446744073709551615)
# expect: 28:63: devices.conveyor.segments.state.fields.bool_scaled.scale: scale applies to numeric fields, not BOOL; a BOOL is true when its raw value is nonzero
# expect: 29:52: devices.conveyor.segments.state.fields.time_enc.from.encoding: TIME is two uint32 registers (secs, then nsecs); 'encoding' does not apply
# expect: 30:52: devices.conveyor.segments.state.fields.count_int.from.count: count applies to encoding string only
# expect: 31:73: devices.conveyor.segments.state.fields.arr.from.encoding: int32 values -2147483648..2147483647 do not fit INT (-32768..32767)
# expect: 35:62: devices.conveyor.segments.cmd.fields.setpoint.to.encoding: INT commands -32768..32767 need raw values -32768..32767, which uint16 (0..65535) cannot hold; narrow them with min/max or use a wider encoding
# expect: 37:59: devices.conveyor.segments.cmd.fields.wide.to.encoding: DINT commands -2147483648..2147483647 need raw values -2147483648..2147483647, which int16 (-32768..32767) cannot hold; narrow them with min/max or use a wider encoding
# expect: 39:61: devices.conveyor.segments.cmd.fields.scaled.to.encoding: REAL commands 0..50 need raw values 0..50000, which int16 (-32768..32767) cannot hold; narrow them with min/max or use a wider encoding
