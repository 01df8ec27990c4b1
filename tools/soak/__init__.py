"""A bounded soak of gatewayd on the demo devices: memory, descriptors, segment ages, command latency and
local faults over N minutes (`python -m tools.soak --minutes N`; docs/reliability.md)."""
