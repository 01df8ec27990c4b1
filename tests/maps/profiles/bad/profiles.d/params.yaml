# Mistakes in parameter declarations and references.
parameters:
  poll: {type: UINT}
  count: {type: UNIT, default: 3}
  label: {type: STRING, min: 1}
  limit: {type: INT, default: 70000}
  gain: {type: REAL, default: 2, unit: V/V}
  "9lives": {type: BOOL}
  wait: {type: DURATION, default: 5}
segments:
  st:
    direction: to_ros
    fields:
      a: {type: REAL, from: {holding: 0}, scale: "${gian}"}
      b: {type: REAL, from: {holding: 2}, scale: "x${gain}"}
      c: {type: REAL, from: {holding: 4}, scale: "${gain}"}
