# Mistakes in segments' ros: mappings, each located at the message field, the segment field or the type.
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 1502}
devices:
  pack:
    bus: plc
    unit_id: 1
    poll: 100ms
    segments:
      pack_state:
        direction: to_ros
        ros:
          topic: /battery/state
          type: sensor_msgs/BatteryState
          fields: {voltag: volts, current: label, percentage: sox, cell_voltage: volts, "cells[0]": volts}
        fields:
          volts: {type: REAL, from: {holding: 0, encoding: float32}, unit: V}
          label: {type: "STRING[8]", from: {holding: 10, count: 4}}
          cells: {type: "ARRAY[0..3] OF REAL", from: {holding: 20, encoding: float32}}
      pack_more:
        direction: to_ros
        ros:
          type: sensor_msgs/BatteryState
          fields:
            cell_voltage: volts
            header.stamp.secs: count
            temperature: cells
            location.x: label
            "cell_temperature[1]": volts
            "cell_temperature[1]x": volts
            power_supply_status: count
        fields:
          volts: {type: REAL, from: {holding: 0, encoding: float32}}
          count: {type: UDINT, from: {input: 4, encoding: uint32}}
          label: {type: "STRING[8]", from: {holding: 10, count: 4}}
          cells: {type: "ARRAY[0..3] OF REAL", from: {holding: 20, encoding: float32}}
      typo_type:
        direction: to_ros
        ros: {type: sensor_msgs/BateryState, topic: "/bad//topic"}
        fields:
          volts: {type: REAL, from: {holding: 0, encoding: float32}}
      not_a_type:
        direction: to_ros
        ros: {type: BatteryState, qos: {depth: 0, durability: latched, histroy: 3}}
        fields:
          volts: {type: REAL, from: {holding: 0, encoding: float32}}
      no_type_fields:
        direction: to_ros
        ros: {fields: {data: volts}}
        fields:
          volts: {type: REAL, from: {holding: 0, encoding: float32}}
      by_name:
        direction: to_ros
        ros: {type: geometry_msgs/Vector3}
        fields:
          x: {type: REAL, from: {holding: 0, encoding: float32}}
          w: {type: REAL, from: {holding: 2, encoding: float32}}
      strings_only:
        direction: to_ros
        ros: {type: std_msgs/Int16MultiArray}
        fields:
          label: {type: "STRING[8]", from: {holding: 10, count: 4}}
      wide:
        direction: to_ros
        ros: {type: std_msgs/Int16MultiArray}
        fields:
          big: {type: UDINT, from: {input: 4, encoding: uint32}}
          speed: {type: REAL, from: {holding: 0, encoding: float32}}
      cmd:
        direction: to_device
        ros: {type: geometry_msgs/Twist, fields: {linear.x: speed, angular: speed2, linear.y: mode, angular.z: speed}}
        fields:
          speed: {type: REAL, to: {holding: 40, encoding: float32}}
          speed2: {type: REAL, to: {holding: 44, encoding: float32}}
          mode: {type: UINT, to: {holding: 42}}
      ros1_only:
        direction: to_ros
        ros: {type: std_msgs/Header, fields: {seq: count, frame_id: label}}
        fields:
          count: {type: UDINT, from: {input: 4, encoding: uint32}}
          label: {type: "STRING[8]", from: {holding: 10, count: 4}}
# expect: 15:20: devices.pack.segments.pack_state.ros.fields.voltag: sensor_msgs/msg/BatteryState has no field voltag (did you mean voltage?)
# expect: 15:35: devices.pack.segments.pack_state.ros.fields.current: current is float32, label is STRING[8]: a STRING does not fit float32
# expect: 15:63: devices.pack.segments.pack_state.ros.fields.percentage: segment pack_state has no field sox
# expect: 15:68: devices.pack.segments.pack_state.ros.fields.cell_voltage: cell_voltage is float32[], volts is REAL: a single value does not fill an array (map one element, cell_voltage[0], or use an ARRAY field)
# expect: 15:89: devices.pack.segments.pack_state.ros.fields.cells[0]: sensor_msgs/msg/BatteryState has no field cells (fields: header, voltage, temperature, current, charge, capacity, design_capacity, percentage, power_supply_status, power_supply_health, power_supply_technology, present, cell_voltage, cell_temperature, location, serial_number)
# expect: 25:13: devices.pack.segments.pack_more.ros.fields.cell_voltage: cell_voltage is float32[], volts is REAL: a single value does not fill an array (map one element, cell_voltage[0], or use an ARRAY field)
# expect: 26:13: devices.pack.segments.pack_more.ros.fields.header.stamp.secs: header.stamp is time, it has no fields
# expect: 27:13: devices.pack.segments.pack_more.ros.fields.temperature: temperature is float32, cells is ARRAY[0..3] OF REAL: an array does not fit a single value
# expect: 28:13: devices.pack.segments.pack_more.ros.fields.location.x: location is string, it has no fields
# expect: 30:13: devices.pack.segments.pack_more.ros.fields.cell_temperature[1]x: 'cell_temperature[1]x' is not a message field path (write name, name.sub or name[i]; an index only on the last name)
# expect: 31:13: devices.pack.segments.pack_more.ros.fields.power_supply_status: power_supply_status is uint8, count is UDINT: 0..4294967295 does not fit in 0..255
# expect: 39:21: devices.pack.segments.typo_type.ros.type: unknown message type sensor_msgs/BateryState (did you mean sensor_msgs/BatteryState?)
# expect: 39:53: devices.pack.segments.typo_type.ros.topic: '/bad//topic' is not a ROS topic name (letters, digits and _ in /-separated names, each starting with a letter or _, the first with a letter; no __)
# expect: 44:21: devices.pack.segments.not_a_type.ros.type: 'BatteryState' is not a message type (write it as pkg/Name, e.g. sensor_msgs/BatteryState)
# expect: 44:48: devices.pack.segments.not_a_type.ros.qos.depth: depth 0 is out of range 1..10000
# expect: 44:63: devices.pack.segments.not_a_type.ros.qos.durability: durability 'latched' is not one of volatile, transient_local
# expect: 44:72: devices.pack.segments.not_a_type.ros.qos.histroy: unknown key 'histroy'
# expect: 49:15: devices.pack.segments.no_type_fields.ros.fields: fields: maps onto a message type, and this mapping has no type: (without type: the segment gets a generated message carrying every field by name)
# expect: 54:21: devices.pack.segments.by_name.ros.type: geometry_msgs/msg/Vector3 has no field w of segment by_name (map them with fields: {message field: segment field})
# expect: 60:21: devices.pack.segments.strings_only.ros.type: segment strings_only has no numeric field for a MultiArray
# expect: 65:21: devices.pack.segments.wide.ros.type: data is int16[], big is UDINT: 0..4294967295 does not fit in -32768..32767
# expect: 65:21: devices.pack.segments.wide.ros.type: data is int16[], speed is REAL: a floating-point value would lose its fraction in an integer
# expect: 71:68: devices.pack.segments.cmd.ros.fields.angular: angular is geometry_msgs/msg/Vector3, speed2 is REAL: a REAL does not fit geometry_msgs/msg/Vector3 (map one of angular.x, angular.y, angular.z)
# expect: 71:85: devices.pack.segments.cmd.ros.fields.linear.y: linear.y is float64, mode is UINT: a floating-point value would lose its fraction in an integer
# expect: 71:112: devices.pack.segments.cmd.ros.fields.angular.z: speed is already taken from linear.x: a command field can have one source only
# expect: 78:47: warning: devices.pack.segments.ros1_only.ros.fields.seq: ROS 2 jazzy: std_msgs/msg/Header has no field seq; codegen ros2 will refuse this segment (fields: stamp, frame_id)
