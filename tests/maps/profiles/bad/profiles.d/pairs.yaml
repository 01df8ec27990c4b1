# Declares a struct type that device_errors.yaml declares too.
types:
  Pair:
    members:
      a: {type: INT, offset: 0}
segments:
  pair_state:
    direction: to_ros
    fields:
      p: {type: Pair, from: {input: 0}}
