# Each anchor nests the one before: 8 lists of 10 levels make 80 through aliases.
x-l0: &l0 [[[[[[[[[[0]]]]]]]]]]
x-l1: &l1 [[[[[[[[[[*l0]]]]]]]]]]
x-l2: &l2 [[[[[[[[[[*l1]]]]]]]]]]
x-l3: &l3 [[[[[[[[[[*l2]]]]]]]]]]
x-l4: &l4 [[[[[[[[[[*l3]]]]]]]]]]
x-l5: &l5 [[[[[[[[[[*l4]]]]]]]]]]
x-l6: &l6 [[[[[[[[[[*l5]]]]]]]]]]
x-l7: &l7 [[[[[[[[[[*l6]]]]]]]]]]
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
# expect: 8:21: x-l6[0][0][0][0][0][0][0][0][0][0]: this alias nests the map deeper than 64 levels
