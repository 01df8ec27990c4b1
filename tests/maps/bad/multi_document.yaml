# One YAML document per map.
buses: {}
---
devices: {}
# expect: 3:1: YAML syntax error: expected a single document in the stream, but found another document
