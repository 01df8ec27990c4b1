# An alias inside the node it names.
x-loop: &loop [1, *loop]
buses:
  plc: {kind: modbus_tcp, host: plc.local}
devices:
  press:
    bus: plc
    segments:
      press_state:
        direction: to_ros
        fields:
          pressure: {type: REAL, from: {input: 0}}
# expect: 2:9: x-loop[1]: an alias refers to a node that contains it
