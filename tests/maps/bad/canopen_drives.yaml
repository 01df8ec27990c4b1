# CiA 402 devices: EDS files missing, unreadable or lacking objects; bad drives, modes, options and profiles.
buses:
  can0: {kind: canopen, interface: virtual, channel: t_bad_can0}
devices:
  wheels:
    bus: can0
    profile: diff_drive
    drives: {left: {node: 2, eds: ../../data/no_velocity.eds}, right: {node: 2, eds: ../../data/acme_servo402.eds, invrt: true}}
    gear_ratio: 0
    mode: 1
    command: twits
    heartbeat: 100ms
    heartbeat_timeout: 50ms
  arm:
    bus: can0
    profile: diff_drive
    drives: {left: {node: 200, eds: missing/servo.eds}}
    sdo: {volts: {drive: middle, index: 0x6079, type: REALL}}
  spindle:
    bus: can0
    profile: cia402_drive
    node: 9
    eds: ../../data/garbage.eds
    wheel_radius: 0.1
  other:
    bus: can0
    profile: difdrive
  twins:
    bus: can0
    profile: diff_drive
    drives: {left: {node: 4}, right: {node: 4}}
    prefix: twin
  named:
    bus: can0
    profile: diff_drive
    drives: {left: {node: 5}, right: {node: 6}}
    prefix: named
    joints: {left: "a joint name that is far too long for it", rihgt: x}
  same:
    bus: can0
    profile: diff_drive
    drives: {left: {node: 7}, right: {node: 8}}
    prefix: same
    joints: {left: wheel, right: wheel}
# expect: 8:35: devices.wheels.drives.left.eds: EDS file '../../data/no_velocity.eds' has no object 0x606C (velocity actual value) (the CiA 402 driver writes or maps it)
# expect: 8:35: devices.wheels.drives.left.eds: EDS file '../../data/no_velocity.eds' has no object 0x60FF (target velocity) (the CiA 402 driver writes or maps it)
# expect: 8:116: devices.wheels.drives.right.invrt: unknown key 'invrt' (did you mean invert?)
# expect: 9:17: devices.wheels.gear_ratio: gear_ratio 0 is out of range 1e-06..1e+06
# expect: 10:11: devices.wheels.mode: mode 1 is not a velocity mode (3 (profile velocity) or 9 (cyclic synchronous velocity))
# expect: 11:14: devices.wheels.command: command 'twits' is not one of twist, wheels (did you mean twist?)
# expect: 13:24: devices.wheels.heartbeat_timeout: heartbeat_timeout 0.05 s must be longer than the drives' heartbeat 0.1 s
# expect: 17:13: devices.arm.drives: missing required key 'right' (a differential drive has a left and a right drive)
# expect: 17:27: devices.arm.drives.left.node: node 200 is out of range 1..127
# expect: 17:37: devices.arm.drives.left.eds: EDS file 'missing/servo.eds' not found (paths are relative to the map's directory)
# expect: 18:26: devices.arm.sdo.volts.drive: drive 'middle' is not one of left, right
# expect: 18:55: devices.arm.sdo.volts.type: type 'REALL' is not one of BOOL, BYTE, SINT, USINT, INT, UINT, DINT, UDINT, LINT, ULINT, REAL, LREAL, CHAR (did you mean REAL?)
# expect: 23:10: devices.spindle.eds: cannot read EDS file 'garbage.eds': MissingSectionHeaderError: File contains no section headers.
# expect: 24:5: devices.spindle.wheel_radius: unknown key 'wheel_radius'
# expect: 27:14: devices.other.profile: unknown CANopen profile 'difdrive' (did you mean diff_drive?)
# expect: 31:45: devices.twins.drives.right.node: node 4 is also the left drive's (every CANopen node has its own id)
# expect: 38:20: devices.named.joints.left: joint name 'a joint name that is far too long for it' must be 1..32 printable ASCII characters (the name of the joint in the robot description (URDF), e.g. left_wheel_joint)
# expect: 38:64: devices.named.joints.rihgt: unknown key 'rihgt' (did you mean right?)
# expect: 44:34: devices.same.joints.right: both wheels are named 'wheel': JointState needs one name per joint
