# Mistakes in jbd and daly devices on serial buses.
buses:
  uart: {kind: serial, device: /dev/ttyS1}
  uart2: {kind: serial, device: /dev/ttyS2}
devices:
  nocells:
    bus: uart
    protocol: jbd
    segment: first_bms
  wrong:
    bus: uart
    protocol: jdb
    cells: 4
  many:
    bus: uart
    protocol: jbd
    cells: 40
    temperatures: 0
    overcurrent: -5
    technology: lead_acid
    location: "a location that is far too long for the segment"
    frame: {end: "\n"}
    pol: 1s
  daly1:
    bus: uart2
    protocol: daly
    cells: 16
    segment: "bad-name"
    poll: 100
  daly2:
    bus: uart2
    protocol: daly
    cells: 8
    segment: first_bms
  daly3:
    bus: uart2
    protocol: [daly]
# expect: 7:5: devices.nocells: missing required key 'cells'
# expect: 12:15: devices.wrong.protocol: protocol 'jdb' is not one of jbd, daly, frames (did you mean jbd?)
# expect: 17:12: devices.many.cells: cells 40 is out of range 1..32
# expect: 18:19: devices.many.temperatures: temperatures 0 is out of range 1..16
# expect: 19:18: devices.many.overcurrent: overcurrent -5 must be above 0
# expect: 20:17: devices.many.technology: technology 'lead_acid' is not one of unknown, nimh, lion, lipo, life, nicd, limn
# expect: 21:15: devices.many.location: location is 47 bytes long, at most 32 fit
# expect: 22:5: devices.many.frame: 'frame' applies to frames devices
# expect: 23:5: devices.many.pol: unknown key 'pol' (did you mean poll?)
# expect: 28:14: devices.daly1.segment: segment name 'bad-name' is not a C identifier (segment names become shm, semaphore, C struct and ROS topic names: letters, digits and _, not starting with a digit, at most 200 characters)
# expect: 29:11: devices.daly1.poll: duration 100 has no unit (write 100ms)
# expect: 34:14: devices.daly2.segment: segment name 'first_bms' is already used by devices.nocells.segment at 9:14 (a segment name is a shm, semaphore and topic name: unique across all devices)
# expect: 37:15: devices.daly3.protocol: expected one of jbd, daly, frames, got a list
