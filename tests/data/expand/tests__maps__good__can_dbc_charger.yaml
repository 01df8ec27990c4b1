# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
buses:
  can1: {kind: can, interface: socketcan, channel: can1, bitrate: 500000, timeout: 500ms, backoff: {min: 500ms, max: 10s}}
devices:
  charger:
    bus: can1
    dbc: <ROOT>/tests/data/charger.dbc
    poll: 100ms
    segments:
      charger_state:
        direction: to_ros
        messages:
        - ChargerStatus
        stale_after: 1s
        signals:
          ChargerStatus.OutputVoltage:
            name: OutputVoltage
            type: REAL
          ChargerStatus.OutputCurrent:
            name: OutputCurrent
            type: REAL
          ChargerStatus.Temperature:
            name: Temperature
            type: INT
          ChargerStatus.State:
            name: State
            type: USINT
          ChargerStatus.Fault:
            name: Fault
            type: BOOL
          ChargerStatus.Counter:
            name: Counter
            type: USINT
          ChargerStatus.AcVoltage:
            name: AcVoltage
            type: REAL
      charger_cmd:
        direction: to_device
        messages:
        - ChargerControl
        cycle: 100ms
        signals:
          ChargerControl.Enable:
            name: Enable
            type: BOOL
            safe: false
          ChargerControl.Mode:
            name: Mode
            type: USINT
            safe: 0
          ChargerControl.VoltageLimit:
            name: VoltageLimit
            type: REAL
            safe: 0.0
          ChargerControl.CurrentLimit:
            name: CurrentLimit
            type: REAL
            safe: 0.0
      charger_info:
        direction: to_ros
        messages:
        - ChargerInfo
        - ElconStatus
        signals:
          ChargerInfo.Page:
            name: info_page
            type: USINT
          ChargerInfo.SerialNumber:
            name: SerialNumber
            type: UDINT
          ChargerInfo.FirmwareMajor:
            name: FirmwareMajor
            type: USINT
          ChargerInfo.Efficiency:
            name: Efficiency
            type: REAL
          ChargerInfo.FirmwareMinor:
            name: FirmwareMinor
            type: USINT
          ChargerInfo.CellTemperature:
            name: CellTemperature
            type: REAL
          ElconStatus.PackVoltage:
            name: PackVoltage
            type: REAL
          ElconStatus.PackCurrent:
            name: PackCurrent
            type: REAL
          ElconStatus.StatusFlags:
            name: StatusFlags
            type: USINT
          ElconStatus.Energy:
            name: Energy
            type: LREAL
