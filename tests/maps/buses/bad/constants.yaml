# Constant fields (`value:`): written to the device, so to_device with `to:`; no once, no safe; in range.
buses:
  tcp: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  dev:
    bus: tcp
    segments:
      st:
        direction: to_ros
        fields:
          a: {type: UINT, from: {holding: 0}, value: 5}
      cmd:
        direction: to_device
        fields:
          b: {type: UINT, value: 5}
          c: {type: UINT, to: {holding: 1}, value: 5, once: true, safe: 5}
          d: {type: UINT, to: {holding: 2}, value: 70000}
          e: {type: UINT, to: {holding: 3}, value: 50, max: 10}
          f: {type: BOOL, to: {coil: 0}, value: 1}
          g: {type: "STRING[4]", to: {holding: 10}, value: "toolong"}
# expect: constants.yaml:11:47: devices.dev.segments.st.fields.a.value: 'value' makes a field a constant setting written to the device, so it applies to to_device fields only
# expect: constants.yaml:15:34: devices.dev.segments.cmd.fields.b.value: a constant 'value' is written to the device, so the field needs 'to:'
# expect: constants.yaml:16:55: devices.dev.segments.cmd.fields.c.once: 'once' does not apply to a constant 'value': it is written at startup and after every reconnect
# expect: constants.yaml:16:67: devices.dev.segments.cmd.fields.c.safe: 'safe' does not apply to a constant 'value': it is all the device ever gets from this field
# expect: constants.yaml:17:52: devices.dev.segments.cmd.fields.d.value: value 70000 is out of UINT's range 0..65535
# expect: constants.yaml:18:52: devices.dev.segments.cmd.fields.e.value: value 50 is outside min..max -inf..10
# expect: constants.yaml:19:49: devices.dev.segments.cmd.fields.f.value: expected true or false for BOOL, got the number 1
# expect: constants.yaml:20:60: devices.dev.segments.cmd.fields.g.value: value text is 7 characters; this field holds 4
