# Names that cannot become C identifiers, shm names or ROS topics.
types:
  my-type:
    members:
      pos: {type: REAL, offset: 0}
  Pose:
    members:
      2x: {type: REAL, offset: 0}
      class: {type: REAL, offset: 2}
  INT:
    members:
      a: {type: REAL, offset: 0}
buses:
  plc-1: {kind: modbus_tcp, host: 127.0.0.1}
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor belt:
    bus: plc
    segments:
      conveyor/state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
  robot:
    bus: plc
    unit_id: 2
    segments:
      struct:
        direction: to_ros
        fields:
          speed.x: {type: REAL, from: {holding: 10}}
          new: {type: REAL, from: {holding: 12}}
      9lives:
        direction: to_ros
        fields:
          x: {type: REAL, from: {holding: 10}}
      _private:
        direction: to_ros
        fields:
          x: {type: REAL, from: {holding: 10}}
      a_very_long_segment_name_that_goes_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_x:
        direction: to_ros
        fields:
          x: {type: REAL, from: {holding: 10}}
# expect: 3:3: types.my-type: type name 'my-type' is not a C identifier (type names become C struct names and ROS message names: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 8:7: types.Pose.members.2x: member name '2x' is not a C identifier (member names become C struct members and ROS message fields: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 9:7: types.Pose.members.class: member name 'class' is a C or C++ keyword (member names become C struct members and ROS message fields)
# expect: 10:3: types.INT: type name 'INT' is a built-in type
# expect: 14:3: buses.plc-1: bus name 'plc-1' is not a C identifier (bus names appear in generated C and in gatewayctl commands: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 17:3: devices.conveyor belt: device name 'conveyor belt' is not a C identifier (device names appear in generated C and in gatewayctl commands: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 20:7: devices.conveyor belt.segments.conveyor/state: segment name 'conveyor/state' is not a C identifier (segment names become shm, semaphore, C struct and ROS topic names: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 28:7: devices.robot.segments.struct: segment name 'struct' is a C or C++ keyword (segment names become shm, semaphore, C struct and ROS topic names)
# expect: 31:11: devices.robot.segments.struct.fields.speed.x: field name 'speed.x' is not a C identifier (field names become C struct members and ROS message fields: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 32:11: devices.robot.segments.struct.fields.new: field name 'new' is a C or C++ keyword (field names become C struct members and ROS message fields)
# expect: 33:7: devices.robot.segments.9lives: segment name '9lives' is not a C identifier (segment names become shm, semaphore, C struct and ROS topic names: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 37:7: warning: devices.robot.segments._private: segment name '_private' does not start with a letter (ROS 1 topic names must)
# expect: 41:7: devices.robot.segments.a_very_long_segment_name_that_goes_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_x: segment name 'a_very_long_segment_name_that_goes_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_and_on_x' is not a C identifier (segment names become shm, semaphore, C struct and ROS topic names: letters, digits and _, not starting with a digit, at most 200 characters)
