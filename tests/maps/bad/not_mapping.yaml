# The top level must be a mapping.
- buses
- devices
# expect: 2:1: expected a mapping, got a list
