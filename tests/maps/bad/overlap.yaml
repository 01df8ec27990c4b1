# Writes to overlapping registers/bits of one bus and unit; other units, buses and reads are fine.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
  other: {kind: modbus_tcp, host: 127.0.0.2}
devices:
  conveyor:
    bus: plc
    segments:
      cmd_a:
        direction: to_device
        fields:
          speed: {type: REAL, to: {holding: 40}}
          mode: {type: INT, to: {holding: 41}}
          lamp: {type: BOOL, to: {coil: 5}}
          enable: {type: BOOL, to: {holding: 50}}
      cmd_b:
        direction: to_device
        fields:
          also_speed: {type: LREAL, to: {holding: 38, encoding: float64}}
          lamps: {type: "ARRAY[0..3] OF BOOL", to: {coil: 2}}
          word50: {type: UINT, to: {holding: 50}}
          spare: {type: REAL, to: {holding: 60}}
      state:
        direction: to_ros
        fields:
          speed_read: {type: REAL, from: {holding: 40}}
  same_unit:
    bus: plc
    unit_id: 1
    segments:
      cmd_c:
        direction: to_device
        fields:
          label: {type: "STRING[10]", to: {holding: 58}}
  other_unit:
    bus: plc
    unit_id: 2
    segments:
      cmd_d:
        direction: to_device
        fields:
          speed: {type: REAL, to: {holding: 40}}
  other_bus:
    bus: other
    segments:
      cmd_e:
        direction: to_device
        fields:
          speed: {type: REAL, to: {holding: 40}}
# expect: 13:33: devices.conveyor.segments.cmd_a.fields.mode.to: writes holding 41 of plc unit 1, which devices.conveyor.segments.cmd_a.fields.speed.to at 12:35 also writes (holding 40..41) (two commands to one register would overwrite each other)
# expect: 19:41: devices.conveyor.segments.cmd_b.fields.also_speed.to: writes holding 38..41 of plc unit 1, which devices.conveyor.segments.cmd_a.fields.speed.to at 12:35 also writes (holding 40..41) (two commands to one register would overwrite each other)
# expect: 20:52: devices.conveyor.segments.cmd_b.fields.lamps.to: writes coil 2..5 of plc unit 1, which devices.conveyor.segments.cmd_a.fields.lamp.to at 14:34 also writes (coil 5) (two commands to one register would overwrite each other)
# expect: 21:36: devices.conveyor.segments.cmd_b.fields.word50.to: writes holding 50 of plc unit 1, which devices.conveyor.segments.cmd_a.fields.enable.to at 15:36 also writes (holding 50) (two commands to one register would overwrite each other)
# expect: 34:43: devices.same_unit.segments.cmd_c.fields.label.to: writes holding 58..62 of plc unit 1, which devices.conveyor.segments.cmd_b.fields.spare.to at 22:35 also writes (holding 60..61) (two commands to one register would overwrite each other)
