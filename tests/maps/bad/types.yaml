# Type names: unknown (with hints), malformed, multidimensional; struct declarations and use.
types:
  Axis:
    members:
      pos: {type: REAL, offset: 0}
      sub: {type: Joint, offset: 2}
  Joint:
    members:
      back: {type: Axis, offset: 0}
  Tight:
    members:
      a: {type: LREAL, offset: 0}
      b: {type: INT, offset: 4}
    span: 3
  Empty:
    members: {}
  Bad:
    members:
      w: {type: DINT, offset: 0, encoding: float32}
      x: {type: WORD, offset: 2}
      y: {type: INT}
  REAL:
    members:
      a: {type: INT, offset: 0}
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        fields:
          a: {type: REALL, from: {holding: 0}}
          b: {type: real, from: {holding: 0}}
          c: {type: "string[8]", from: {holding: 0}}
          d: {type: "STRING(8)", from: {holding: 0}}
          e: {type: "ARRAY[0..2, 0..3] OF REAL", from: {holding: 0}}
          f: {type: "ARRAY[0..2] OF ARRAY[0..3] OF REAL", from: {holding: 0}}
          g: {type: "ARRAY[0..2] OF REALL", from: {holding: 0}}
          h: {type: "ARRAY[a..b] OF REAL", from: {holding: 0}}
          i: {type: "ARRAY OF REAL", from: {holding: 0}}
          j: {type: Axiss, from: {holding: 0}}
          k: {type: Tight, from: {coil: 0}}
          l: {type: Tight, from: {holding: 0, word_order: little}}
          m: {type: DURATION, from: {holding: 0}}
          n: {type: "STRING[8]", from: {coil: 0}}
      cmd:
        direction: to_device
        fields:
          o: {type: Tight, to: {holding: 0}}
          p: {type: "ARRAY[0..1] OF Tight", to: {holding: 10}}
# expect: 9:20: types.Joint.members.back.type: type 'Axis' contains itself (Axis -> Joint -> Axis)
# expect: 14:11: types.Tight.span: span 3 is smaller than the 5 its members need
# expect: 16:14: types.Empty.members: type Empty needs at least one member
# expect: 19:44: types.Bad.members.w.encoding: float32 values have fractions; DINT holds integers (use REAL)
# expect: 20:17: types.Bad.members.x.type: unknown type 'WORD'
# expect: 21:10: types.Bad.members.y: missing required key 'offset'
# expect: 22:3: types.REAL: type name 'REAL' is a built-in type
# expect: 34:21: devices.conveyor.segments.state.fields.a.type: unknown type 'REALL' (did you mean REAL?)
# expect: 35:21: devices.conveyor.segments.state.fields.b.type: unknown type 'real' (did you mean REAL?)
# expect: 36:21: devices.conveyor.segments.state.fields.c.type: unknown type 'string[8]' (did you mean STRING[8]?)
# expect: 37:21: devices.conveyor.segments.state.fields.d.type: unknown type 'STRING(8)' (write STRING[8])
# expect: 38:21: devices.conveyor.segments.state.fields.e.type: 'ARRAY[0..2, 0..3] OF REAL' is multidimensional; ROBIN does not support multidimensional arrays
# expect: 39:21: devices.conveyor.segments.state.fields.f.type: 'ARRAY[0..2] OF ARRAY[0..3] OF REAL' is an array of arrays; ROBIN does not support multidimensional arrays (flatten it to one ARRAY)
# expect: 40:21: devices.conveyor.segments.state.fields.g.type: unknown type 'REALL' (did you mean REAL?)
# expect: 41:21: devices.conveyor.segments.state.fields.h.type: array bounds '[a..b]' are not low..high (write ARRAY[0..9] OF REAL)
# expect: 42:21: devices.conveyor.segments.state.fields.i.type: unknown type 'ARRAY OF REAL' (write ARRAY[0..9] OF REAL)
# expect: 43:21: devices.conveyor.segments.state.fields.j.type: unknown type 'Axiss' (did you mean Axis?)
# expect: 44:34: devices.conveyor.segments.state.fields.k.from: coils hold single bits; a field of type Tight needs input or holding registers
# expect: 45:47: devices.conveyor.segments.state.fields.l.from.word_order: a struct field takes its encodings from its members (types.Tight); 'word_order' does not apply
# expect: 47:40: devices.conveyor.segments.state.fields.n.from: coils hold single bits; a field of type STRING[8] needs input or holding registers
# expect: 51:32: devices.conveyor.segments.cmd.fields.o.to: struct fields cannot be written yet (give each member its own field)
# expect: 52:49: devices.conveyor.segments.cmd.fields.p.to: struct fields cannot be written yet (give each member its own field)
