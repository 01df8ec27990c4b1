# Two segments on one ROS topic: an explicit topic equal to another segment's name, and two explicit topics.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      belt:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 0}}
      belt_raw:
        direction: to_ros
        ros: {topic: /belt}
        fields:
          speed: {type: REAL, from: {holding: 2}}
      line_a:
        direction: to_ros
        ros: {topic: line/state, type: std_msgs/Float64MultiArray}
        fields:
          speed: {type: REAL, from: {holding: 4}}
      line_b:
        direction: to_ros
        ros: {topic: /line/state, type: std_msgs/Float64MultiArray}
        fields:
          speed: {type: REAL, from: {holding: 6}}
# expect: 12:7: devices.conveyor.segments.belt_raw: segment 'belt_raw' is on ROS topic '/belt', which segment 'belt' already uses (give one of them its own `ros: {topic: ...}`)
# expect: 22:7: devices.conveyor.segments.line_b: segment 'line_b' is on ROS topic '/line/state', which segment 'line_a' already uses (give one of them its own `ros: {topic: ...}`)
