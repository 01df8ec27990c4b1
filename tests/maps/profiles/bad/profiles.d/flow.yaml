# An unquoted parameter reference inside a flow mapping is a YAML syntax error.
parameters:
  k: {type: REAL, default: 1}
segments:
  s: {direction: to_ros, fields: {a: {type: REAL, from: {holding: 0}, scale: ${k}}}}
