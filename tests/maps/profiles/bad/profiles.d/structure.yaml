# Unknown top-level keys, a parameter under types:, and two commands to one register.
parameters:
  width: {type: UINT, default: 2}
colour: red
segmnts: {}
types:
  Pair:
    members:
      a: {type: INT, offset: 0}
      b: {type: INT, offset: "${width}"}
segments:
  cmd:
    direction: to_device
    fields:
      x: {type: UINT, to: {holding: 20}}
      y: {type: UDINT, to: {holding: 19}}
