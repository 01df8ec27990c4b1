# Problems inside profiles: located in the profile file (relative to it) and naming the device.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  io1: {bus: plc, profile: typo}
  p1: {bus: plc, profile: params}
  s1: {bus: plc, profile: structure}
  f1: {bus: plc, profile: flow}
  e1: {bus: plc, profile: empty}
  u1: {bus: plc, profile: wigdet}
  n1: {bus: plc, profile: nothing_like_it}
# expect: profiles.d/typo.yaml:7:19: (via devices.io1) segments.io_state.fields.di0.type: unknown type 'BOOLL' (did you mean BOOL?)
# expect: profiles.d/params.yaml:3:3: (via devices.p1) parameters.poll: parameter name 'poll' is a device key (parameters are set among the device's own keys)
# expect: profiles.d/params.yaml:4:17: (via devices.p1) parameters.count.type: unknown parameter type 'UNIT'; known: BOOL, BYTE, SINT, USINT, INT, UINT, DINT, UDINT, LINT, ULINT, REAL, LREAL, CHAR, STRING, DURATION (did you mean UINT?)
# expect: profiles.d/params.yaml:5:30: (via devices.p1) parameters.label.min: min applies to numeric parameters, not STRING
# expect: profiles.d/params.yaml:6:31: (via devices.p1) parameters.limit.default: limit 70000 is out of range -32768..32767
# expect: profiles.d/params.yaml:8:3: (via devices.p1) parameters.9lives: parameter name '9lives' is not a C identifier (parameter names are keys of the devices that use the profile: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: profiles.d/params.yaml:9:35: (via devices.p1) parameters.wait.default: parameter wait is DURATION: expected a duration such as 500ms, got the number 5
# expect: profiles.d/params.yaml:14:50: (via devices.p1) segments.st.fields.a.scale: unknown parameter 'gian' (did you mean gain?)
# expect: profiles.d/params.yaml:15:50: (via devices.p1) segments.st.fields.b.scale: 'x${gain}': a parameter reference must be the whole value, as '${name}'
# expect: profiles.d/structure.yaml:4:1: (via devices.s1) colour: unknown key 'colour'
# expect: profiles.d/structure.yaml:5:1: (via devices.s1) segmnts: unknown key 'segmnts' (did you mean segments?)
# expect: profiles.d/structure.yaml:10:30: (via devices.s1) types.Pair.members.b.offset: parameters cannot be used under types: a struct type is shared by every device using it
# expect: profiles.d/structure.yaml:10:30: (via devices.s1) types.Pair.members.b.offset: expected an integer, got the text '${width}'
# expect: profiles.d/structure.yaml:16:28: (via devices.s1) segments.cmd.fields.y.to: writes holding 19..20 of plc unit 1, which segments.cmd.fields.x.to at 15:27 also writes (holding 20) (two commands to one register would overwrite each other)
# expect: profiles.d/flow.yaml:5:79: (via devices.f1) YAML syntax error: while parsing a flow mapping, expected ',' or '}', but got '{' (inside {...} a parameter reference must be quoted: "${name}")
# expect: profiles.d/empty.yaml:1:1: (via devices.e1) the profile is empty (it needs segments:)
# expect: profile_errors.yaml:10:27: devices.u1.profile: unknown profile 'wigdet' (did you mean widget?)
# expect: profile_errors.yaml:11:27: devices.n1.profile: unknown profile 'nothing_like_it' (profiles are read from profiles.d/, gatewayd/profiles/)
