# Raw-CAN devices with DBC files: every mistake located, with did-you-mean.
buses:
  can1: {kind: can, interface: virtual, channel: t_dbc_bad}
devices:
  charger:
    bus: can1
    dbc: ../../data/charger.dbc
    sample_rate: 10ms
    segments:
      state: {direction: to_ros, messages: [ChargerStatus, ChargerStats], cycle: 100ms}
      cmd:
        direction: to_device
        messages: [ChargerControl, ChargerInfo]
        stale_after: 1s
        signals:
          CurrentLimit: {type: BOOL}
          VoltLimit: {safe: 10}
          Enable: {safe: 2}
  other:
    bus: can1
    dbc: ../../data/missing.dbc
    segments:
      x: {direction: to_ros, messages: [ChargerStatus]}
# expect: 8:5: devices.charger.sample_rate: unknown key 'sample_rate'
# expect: 10:60: devices.charger.segments.state.messages[1]: unknown DBC message 'ChargerStats' (did you mean ChargerStatus?)
# expect: 10:75: devices.charger.segments.state.cycle: 'cycle' is how often gatewayd sends a command frame, so it applies to to_device segments only
# expect: 13:36: devices.charger.segments.cmd.messages[1]: message 'ChargerInfo' is multiplexed; gatewayd does not send those (receive it in a to_ros segment)
# expect: 14:9: devices.charger.segments.cmd.stale_after: 'stale_after' ages received messages, so it applies to to_ros segments only
# expect: 16:32: devices.charger.segments.cmd.signals.CurrentLimit.type: signal CurrentLimit has scale 0.1 and offset 0, so its values are not integers; BOOL cannot hold them (use REAL or LREAL; the default here is REAL)
# expect: 17:11: devices.charger.segments.cmd.signals.VoltLimit: no signal 'VoltLimit' in the listed messages (did you mean VoltageLimit?)
# expect: 18:26: devices.charger.segments.cmd.signals.Enable.safe: expected true or false for BOOL, got the number 2
# expect: 21:10: devices.other.dbc: cannot read DBC file '../../data/missing.dbc': No such file or directory (paths in the map are relative to the map's own directory)
