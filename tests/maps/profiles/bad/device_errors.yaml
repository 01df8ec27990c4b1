# Problems on the map's side of a profile device: located in the map.
types:
  Pair:
    members:
      a: {type: INT, offset: 0}
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  w1: {bus: plc, profile: widget, wait: 500ms, span_max: -1, channel: 9}
  w2: {bus: plc, profile: widget}
  w3:
    bus: plc
    profile: widget
    wait: 500
    spanmax: 3
    segments: {}
  w4:
    bus: plc
    profile: widget
    wait: 1s
    prefix: "4w_"
    base: 70000
  w5:
    bus: plc
    unit_id: 5
    profile: widget
    wait: 1s
    base: 10
    overrides:
      widget_state: {pressure: {scale: 0, unit: null}, presure: {}}
      widget_stat: {}
      widget_cmd: {setpoint: {max: 20, safe: 30}, select: 3}
  w6: {bus: plc, unit_id: 6, profile: widget, wait: 1s}
  w7: {bus: plc, unit_id: 7, profile: widget, wait: 1s}
  pairs1: {bus: plc, profile: pairs}
  plain: {bus: plc, prefix: x_, segments: {plain_state: {direction: to_ros, fields: {a: {type: BOOL, from: {coil: 0}}}}}}
# expect: device_errors.yaml:9:58: devices.w1.span_max: span_max -1 is out of range 0..inf
# expect: device_errors.yaml:9:71: devices.w1.channel: channel 9 is out of range 0..7
# expect: device_errors.yaml:10:7: devices.w2: profile widget needs parameter 'wait' (DURATION) (how long commands may go quiet)
# expect: device_errors.yaml:14:11: devices.w3.wait: parameter wait is DURATION: expected a duration such as 500ms, got the number 500
# expect: device_errors.yaml:15:5: devices.w3.spanmax: unknown key 'spanmax' (did you mean span_max?)
# expect: device_errors.yaml:16:5: devices.w3.segments: a device with a profile takes its segments from the profile; change them with overrides:, or drop profile: and write every segment
# expect: device_errors.yaml:21:13: devices.w4.prefix: prefix '4w_' cannot start a segment name (letters, digits and _, not starting with a digit, at most 100)
# expect: device_errors.yaml:22:11: devices.w4.base: base 70000 is out of range 0..65535
# expect: profiles.d/widget.yaml:15:14: warning: (via devices.w5) segments.widget_cmd.deadman: deadman 1s arms only once the writer advances the writer sequence; an unmodified ROBIN writer never advances the writer sequence, so for such a writer the deadman never arms and its commands pass unguarded (gatewayctl write and writers built for gatewayd advance it)
# expect: device_errors.yaml:28:11: devices.w5.base: base 10 moves segments.widget_cmd.fields.select.to.holding 65533 past the last address 65535
# expect: device_errors.yaml:30:40: devices.w5.overrides.widget_state.pressure.scale: scale must not be 0
# expect: device_errors.yaml:30:56: devices.w5.overrides.widget_state.presure: segment widget_state of profile widget has no field 'presure' (did you mean pressure?)
# expect: device_errors.yaml:31:7: devices.w5.overrides.widget_stat: profile widget has no segment 'widget_stat' (did you mean widget_state?)
# expect: device_errors.yaml:32:46: devices.w5.overrides.widget_cmd.setpoint.safe: safe 30 is outside min..max 0..20
# expect: device_errors.yaml:32:59: devices.w5.overrides.widget_cmd.select: expected a mapping, got the number 3
# expect: device_errors.yaml:33:39: devices.w6.segments.widget_state: segment name 'widget_state' is already used by devices.w5.segments.widget_state at 26:14 (a segment name is a shm, semaphore and topic name: unique across all devices; give the device a prefix:)
# expect: device_errors.yaml:33:39: devices.w6.segments.widget_cmd: segment name 'widget_cmd' is already used by devices.w5.segments.widget_cmd at 26:14 (a segment name is a shm, semaphore and topic name: unique across all devices; give the device a prefix:)
# expect: profiles.d/widget.yaml:15:14: warning: (via devices.w6) segments.widget_cmd.deadman: deadman 1s arms only once the writer advances the writer sequence; an unmodified ROBIN writer never advances the writer sequence, so for such a writer the deadman never arms and its commands pass unguarded (gatewayctl write and writers built for gatewayd advance it)
# expect: device_errors.yaml:34:39: devices.w7.segments.widget_state: segment name 'widget_state' is already used by devices.w5.segments.widget_state at 26:14 (a segment name is a shm, semaphore and topic name: unique across all devices; give the device a prefix:)
# expect: device_errors.yaml:34:39: devices.w7.segments.widget_cmd: segment name 'widget_cmd' is already used by devices.w5.segments.widget_cmd at 26:14 (a segment name is a shm, semaphore and topic name: unique across all devices; give the device a prefix:)
# expect: profiles.d/widget.yaml:15:14: warning: (via devices.w7) segments.widget_cmd.deadman: deadman 1s arms only once the writer advances the writer sequence; an unmodified ROBIN writer never advances the writer sequence, so for such a writer the deadman never arms and its commands pass unguarded (gatewayctl write and writers built for gatewayd advance it)
# expect: profiles.d/pairs.yaml:3:3: (via devices.pairs1) types.Pair: type name 'Pair' is already declared at device_errors.yaml:3:3 (struct names are global: each becomes a C struct)
# expect: profiles.d/pairs.yaml:10:17: (via devices.pairs1) segments.pair_state.fields.p.type: unknown type 'Pair'
# expect: device_errors.yaml:36:21: devices.plain.prefix: 'prefix' applies to devices with a profile: (docs/profiles.md)
