# A user profile with the name of a shipped one: maps next to this profiles.d/ get this one instead.
description: our own conveyor PLC, with its belt speed in mm/s
poll: 250ms
segments:
  conveyor_state:
    direction: to_ros
    fields:
      belt_speed: {type: REAL, from: {holding: 10, encoding: int16}, scale: 0.001, unit: m/s}
