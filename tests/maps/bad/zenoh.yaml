# The zenoh section: every mistake located, with the hint that says which rmw_zenoh release needs which.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
zenoh:
  mode: router
  connect: [tcp/127.0.0.1:7447, udp/10.0.0.1:7447, tcp/host:0]
  listen: tcp/0.0.0.0:7447
  ros2: {domain_id: 300, node: gate/way, namespace: robot1, distro: foxy, attachment: short}
  fleet: {robot: "robot 1"}
  config: missing.json5
  multicast: true
# expect: 13:9: zenoh.mode: mode 'router' is not one of client, peer
# expect: 14:33: zenoh.connect[1]: 'udp/10.0.0.1:7447' is not a zenoh locator (write tcp/HOST:PORT or tls/HOST:PORT (an IPv6 host in brackets))
# expect: 14:52: zenoh.connect[2]: port 0 is out of range 1..65535
# expect: 15:11: warning: zenoh.listen: gatewayd will accept zenoh connections from the network on tcp/0.0.0.0:7447 (use TLS and access control (see docs/zenoh.md), or listen on 127.0.0.1 only)
# expect: 16:21: zenoh.ros2.domain_id: domain_id 300 is out of range 0..232
# expect: 16:32: zenoh.ros2.node: 'gate/way' is not a ROS node name (letters, digits and _, not starting with a digit; the namespace goes in namespace:)
# expect: 16:53: zenoh.ros2.namespace: 'robot1' is not an absolute ROS namespace (write /robot1 or /site/robot1: names of letters, digits and _ after each /)
# expect: 16:69: zenoh.ros2.distro: distro 'foxy' is not one of humble, iron, jazzy, kilted, lyrical, rolling
# expect: 16:87: zenoh.ros2.attachment: attachment 'short' is not one of compact, keyed (compact (33 bytes) for Jazzy >= 0.2.4, Kilted, Lyrical, Rolling >= 0.6.0 and Humble >= 0.1.2; keyed (77 bytes) for Jazzy 0.2.0-0.2.3, Rolling 0.3.0-0.5.0 and Humble 0.1.0-0.1.1 (the wrong one crashes ROS subscribers))
# expect: 17:18: zenoh.fleet.robot: 'robot 1' cannot name a robot in zenoh keys (letters, digits, _ . - only (it becomes one chunk of gatewayd/<robot>/...))
# expect: 18:11: zenoh.config: no zenoh config file 'missing.json5' (a JSON5 file, absolute or relative to the map's directory)
# expect: 19:3: zenoh.multicast: unknown key 'multicast'
