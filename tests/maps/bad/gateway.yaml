# The gateway section: mode quoting, empty group, unitless lock_timeout, wrong types.
gateway:
  shm:
    mode: 0660
    group: ""
    lock_timeout: 50
    owner: me
  control_socket: 5
buses:
  plc: {kind: modbus_tcp, host: 127.0.0.1}
devices:
  conveyor:
    bus: plc
    segments:
      state:
        direction: to_ros
        fields:
          speed: {type: REAL, from: {holding: 10}}
# expect: 4:11: gateway.shm.mode: mode must be quoted octal text (write "0660")
# expect: 5:12: gateway.shm.group: expected text, got empty text
# expect: 6:19: gateway.shm.lock_timeout: duration 50 has no unit (write 50ms)
# expect: 7:5: gateway.shm.owner: unknown key 'owner'
# expect: 8:19: gateway.control_socket: expected text, got the number 5
