# The device map with every profile expanded (gatewayctl validate --expand); it parses to the same model.
gateway:
  shm: {mode: '0660', group: null, lock_timeout: 50ms}
  control_socket: /run/gatewayd/control.sock
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 502, timeout: 1s, backoff: {min: 100ms, max: 10s}}
devices:
  bms:
    bus: plc
    unit_id: 1
    poll: 1s
    segments:
      battery:
        direction: to_ros
        ros:
          type: sensor_msgs/BatteryState
          fields: {voltage: volts, current: amps}
          qos: {depth: 1, durability: transient_local, reliability: reliable}
        fields:
          volts: {type: REAL, from: {holding: 0, encoding: float32}}
          amps: {type: REAL, from: {holding: 2, encoding: float32}}
      charge_cmd:
        direction: to_device
        remote_write: true
        ros:
          type: std_msgs/Float64
        fields:
          limit: {type: REAL, to: {holding: 10, encoding: float32}}
zenoh:
  mode: client
  connect:
  - tcp/127.0.0.1:7447
  listen: []
  ros2: {domain_id: 0, node: gatewayd, namespace: /robot1, distro: jazzy, attachment: compact}
  fleet: {robot: robot1}
