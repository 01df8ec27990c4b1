# python-can's udp_multicast interface is refused: it would send CAN frames as IP multicast onto the machine's
# network. An unknown interface is refused with a hint.
buses:
  can0: {kind: canopen, interface: udp_multicast, channel: 239.0.0.1}
  can1: {kind: can, interface: socketcn, channel: can1}
devices:
  charger:
    bus: can1
    dbc: ../../data/charger.dbc
    segments:
      charger_state: {direction: to_ros, messages: [ChargerStatus]}
# expect: 4:36: buses.can0.interface: interface udp_multicast sends CAN frames as IP multicast onto the machine's network (use socketcan, slcan, or virtual (in one process))
# expect: 5:32: buses.can1.interface: unknown python-can interface 'socketcn' (did you mean socketcan?)
