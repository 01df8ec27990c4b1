# Device profile: the conveyor PLC (a Siemens-class PLC exposing its data over Modbus TCP).
# Register map: docs/devices/conveyor.md (zero-based protocol addresses). Format: docs/profiles.md.
# Use it as `{bus: plc, unit_id: 1, profile: conveyor_plc_modbus, prefix: line1_}`; with the prefix the
# segments are line1_conveyor_state and line1_conveyor_cmd.
description: conveyor PLC over Modbus TCP - part sensors, belt drive, motor temperature, packing handshake
parameters:
  max_speed: {type: REAL, default: 2.5, unit: m/s, min: 0, description: highest belt speed ROS may command}
  deadman:
    type: DURATION
    default: 500ms
    description: without a writer advance for this long the belt is stopped (speed_setpoint 0)
poll: 100ms
segments:
  # Device -> ROS. The first five fields are the demo map's conveyor_state, in the same order.
  conveyor_state:
    direction: to_ros
    fields:
      part_present:   {type: BOOL,  from: {coil: 0}}
      belt_speed:     {type: REAL,  from: {holding: 10, encoding: float32}, unit: m/s}
      parts_count:    {type: UDINT, from: {input: 4, encoding: uint32}}
      temperature:    {type: LREAL, from: {holding: 20, encoding: int16}, scale: 0.1, offset: -40, unit: degC}
      label:          {type: "STRING[16]", from: {holding: 30, count: 8}}
      infeed_sensor:  {type: BOOL,  from: {coil: 1}}
      belt_running:   {type: BOOL,  from: {coil: 2}}
      estop_ok:       {type: BOOL,  from: {discrete: 0}}
      guard_closed:   {type: BOOL,  from: {discrete: 1}}
      heartbeat:      {type: UINT,  from: {input: 0}}
      state:          {type: UINT,  from: {input: 1}}
      ramp:           {type: REAL,  from: {holding: 42, encoding: float32}, unit: m/s^2}
  # ROS -> device. packing_done is the handshake pulse (once: never replayed after a reconnect); the
  # deadman stops the belt when the ROS writer goes quiet.
  conveyor_cmd:
    direction: to_device
    deadman: ${deadman}
    fields:
      packing_done:   {type: BOOL, to: {coil: 5}, once: true, safe: false}
      speed_setpoint:
        type: REAL
        to: {holding: 40, encoding: float32}
        unit: m/s
        min: 0
        max: ${max_speed}
        on_range: clamp
        safe: 0
