# The charger of the CAN issue (kind: can, a DBC file; paths relative to this map), with a signal override.
buses:
  can1: {kind: can, interface: socketcan, channel: can1, bitrate: 500000}
devices:
  charger:
    bus: can1
    dbc: ../../data/charger.dbc
    segments:
      charger_state: {direction: to_ros, messages: [ChargerStatus], stale_after: 1s}
      charger_cmd:   {direction: to_device, messages: [ChargerControl], cycle: 100ms}
      charger_info:
        direction: to_ros
        messages: [ChargerInfo, ElconStatus]
        signals:
          Page: {name: info_page}
          ElconStatus.Energy: {type: LREAL}
