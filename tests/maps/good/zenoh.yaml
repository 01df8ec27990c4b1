# The issue's zenoh section, with a published battery and a remotely writable command segment.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  bms:
    bus: plc
    segments:
      battery:
        direction: to_ros
        fields:
          volts: {type: REAL, from: {holding: 0}}
          amps: {type: REAL, from: {holding: 2}}
        ros:
          type: sensor_msgs/BatteryState
          fields: {voltage: volts, current: amps}
          qos: {depth: 1, durability: transient_local}
      charge_cmd:
        direction: to_device
        remote_write: true
        fields:
          limit: {type: REAL, to: {holding: 10}}
        ros: {type: std_msgs/Float64}
zenoh:
  mode: client
  connect: [tcp/127.0.0.1:7447]
  listen: []
  ros2: {domain_id: 0, node: gatewayd, namespace: /robot1, distro: jazzy, attachment: compact}
  fleet: {robot: robot1}
