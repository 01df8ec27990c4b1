# A good profile, used by device_errors.yaml with mistakes on the map's side.
parameters:
  span_max: {type: REAL, default: 10, unit: bar, min: 0}
  wait: {type: DURATION, description: how long commands may go quiet}
  channel: {type: UINT, default: 0, max: 7}
poll: 100ms
segments:
  widget_state:
    direction: to_ros
    fields:
      pressure: {type: REAL, from: {input: 0}, unit: bar}
      ok: {type: BOOL, from: {discrete: 0}}
  widget_cmd:
    direction: to_device
    deadman: ${wait}
    fields:
      setpoint: {type: REAL, to: {holding: 10}, min: 0, max: "${span_max}", safe: 0}
      select: {type: UINT, to: {holding: 65533}, max: 7, safe: "${channel}"}
