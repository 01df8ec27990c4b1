# Device profile: requests a laser scanner's protective field set through a Modbus I/O module that is
# dedicated to it (the 8 DI / 8 DO module of docs/devices/modbus_io_8di8do.md).
#
# THIS IS NOT A SAFETY FUNCTION. It only *requests* a field set; the scanner and the safety controller
# decide what is active and enforce it. gatewayd is not a safety-rated component. docs/devices/
# safety_zone_selector.md explains the wiring and why code 0 must select the largest field.
description: requests a laser-scanner field set through an 8 DI / 8 DO module (requests only, not a safety function)
parameters:
  max_field:
    type: UINT
    default: 3
    min: 1
    max: 7
    description: highest field-set code the scanner is configured for (codes are binary on DO0..DO2)
  largest_field:
    type: UINT
    default: 0
    max: 7
    description: code of the largest field, requested when commands stop (wire the scanner so 0 is the largest)
  watchdog_ms:
    type: UINT
    default: 300
    unit: ms
    min: 1
    max: 60000
    description: the module's outputs (and so the code) drop to 0 when no request reaches it for this long
  deadman:
    type: DURATION
    default: 300ms
    description: without a writer advance for this long the largest field is requested
poll: 50ms
segments:
  # ROS -> device: the requested field-set code, written to the module's output image (DO0..DO7 at once).
  zone_request:
    direction: to_device
    deadman: ${deadman}
    fields:
      field:       {type: UINT, to: {holding: 0}, min: 0, max: "${max_field}", on_range: refuse, safe: "${largest_field}"}
      watchdog_ms: {type: UINT, to: {holding: 16}, value: "${watchdog_ms}", unit: ms}
  # Device -> ROS: what the outputs request now, and the scanner's signals wired to DI0..DI2.
  zone_state:
    direction: to_ros
    fields:
      requested_field:  {type: UINT, from: {input: 2}}
      protective_clear: {type: BOOL, from: {input: 0, bit: 0}}
      warning_clear:    {type: BOOL, from: {input: 0, bit: 1}}
      scanner_ok:       {type: BOOL, from: {input: 0, bit: 2}}
      watchdog_expired: {type: BOOL, from: {input: 1, bit: 0}, restores_outputs: true}
