# Range errors state the value and the bounds.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 0}
devices:
  conveyor:
    bus: plc
    unit_id: 300
    max_gap: -1
    segments:
      state:
        direction: to_ros
        fields:
          far: {type: REAL, from: {holding: 70000}}
          neg: {type: REAL, from: {input: -1}}
          edge: {type: REAL, from: {input: 65535}}
          arr_edge: {type: "ARRAY[0..9] OF INT", from: {input: 65530}}
          bit16: {type: BOOL, from: {holding: 1, bit: 16}}
          count0: {type: "STRING[8]", from: {holding: 2, count: 0}}
          count_big: {type: "STRING[8]", from: {holding: 2, count: 513}}
          str0: {type: "STRING[0]", from: {holding: 2}}
          str_big: {type: "STRING[2000]", from: {holding: 2}}
          backwards: {type: "ARRAY[5..1] OF INT", from: {holding: 2}}
          huge: {type: "ARRAY[0..70000] OF BOOL", from: {coil: 0}}
          coils_end: {type: "ARRAY[0..15] OF BOOL", from: {coil: 65530}}
# expect: 3:50: buses.plc.port: port 0 is out of range 1..65535
# expect: 7:14: devices.conveyor.unit_id: unit_id 300 is out of range 0..255
# expect: 8:14: devices.conveyor.max_gap: max_gap -1 is out of range 0..65535
# expect: 13:45: devices.conveyor.segments.state.fields.far.from.holding: holding 70000 is out of range 0..65535
# expect: 14:43: devices.conveyor.segments.state.fields.neg.from.input: input -1 is out of range 0..65535
# expect: 15:44: devices.conveyor.segments.state.fields.edge.from.input: input 65535..65536 runs past the last address 65535
# expect: 16:64: devices.conveyor.segments.state.fields.arr_edge.from.input: input 65530..65539 runs past the last address 65535
# expect: 17:55: devices.conveyor.segments.state.fields.bit16.from.bit: bit 16 is out of range 0..15
# expect: 18:65: devices.conveyor.segments.state.fields.count0.from.count: count 0 is out of range 1..512
# expect: 19:68: devices.conveyor.segments.state.fields.count_big.from.count: count 513 is out of range 1..512
# expect: 20:24: devices.conveyor.segments.state.fields.str0.type: STRING length 0 is out of range 1..1024
# expect: 21:27: devices.conveyor.segments.state.fields.str_big.type: STRING length 2000 is out of range 1..1024
# expect: 22:29: devices.conveyor.segments.state.fields.backwards.type: array bounds 5..1 are empty (high < low)
# expect: 23:24: devices.conveyor.segments.state.fields.huge.type: array of 70001 elements is out of range 1..65536
# expect: 24:66: devices.conveyor.segments.state.fields.coils_end.from.coil: coil 65530..65545 runs past the last address 65535
