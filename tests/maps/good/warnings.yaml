# Loads despite its warnings: warnings never make a map fail.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  fast:
    bus: plc
    poll: 5ms
    segments:
      state:
        direction: to_ros
        fields:
          x: {type: REAL, from: {holding: 0}}
      _hidden:
        direction: to_ros
        fields:
          x: {type: REAL, from: {holding: 0}}
      cmd:
        direction: to_device
        deadman: 1s
        fields:
          x: {type: REAL, to: {holding: 10}}
      cmd_unguarded:
        direction: to_device
        fields:
          y: {type: REAL, to: {holding: 12}, safe: 0}
      cmd_nowhere:
        direction: to_device
        fields:
          z: {type: REAL}
# expect: 7:11: warning: devices.fast.poll: poll 5ms is faster than 10ms (few devices and links keep up; the achieved period will be longer)
# expect: 13:7: warning: devices.fast.segments._hidden: segment name '_hidden' does not start with a letter (ROS 1 topic names must)
# expect: 19:18: warning: devices.fast.segments.cmd.deadman: deadman 1s arms only once the writer advances the writer sequence; an unmodified ROBIN writer never advances the writer sequence, so for such a writer the deadman never arms and its commands pass unguarded (gatewayctl write and writers built for gatewayd advance it)
# expect: 23:9: warning: devices.fast.segments.cmd_unguarded: safe values are set but the segment has no deadman, so they are not written when commands stop (the same holds with a deadman: an unmodified ROBIN writer never advances the writer sequence, so for such a writer the deadman never arms and its commands pass unguarded)
# expect: 27:9: warning: devices.fast.segments.cmd_nowhere: no field has 'to:', so nothing in this segment reaches the device
