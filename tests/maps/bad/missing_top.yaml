# A map without buses: and devices:.
gateway:
  control_socket: /run/gatewayd/control.sock
# expect: 2:1: missing required key 'buses'
# expect: 2:1: missing required key 'devices'
