# A profile with a misspelt type: the problem is located here and names the device that used it.
description: eight digital inputs
segments:
  io_state:
    direction: to_ros
    fields:
      di0: {type: BOOLL, from: {discrete: 0}}
      di1: {type: BOOL, from: {discrete: 1}}
