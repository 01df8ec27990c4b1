# The demo map: the battery's BMS on a UART, a conveyor PLC and a Yaskawa HC10 arm (Modbus TCP), two I/O modules
# on an RS-485 line, and the robot's two CANopen wheel drives, all simulated (tools/sim) on loopback and ptys.
#
# Every key is documented in docs/config.md; the register maps are docs/devices/conveyor.md and
# docs/devices/hc10.md. Addresses are ZERO-BASED Modbus protocol addresses (holding 10 is "40011" in manuals
# that count from 1).
#
# gatewayd is not a safety-rated component. The safe values below are what the gateway writes when it stops,
# when a ROS writer stops refreshing a deadman-guarded segment, and when a lost link comes back; they are a
# convenience on top of the machines' own safety functions (e-stop circuits, the robot controller's
# functional safety), never a replacement for them.

gateway:
  # Segments (and their .meta sidecars and semaphores) are created with this mode and group. The demo runs
  # everything as one user, so no group is needed; lock_timeout is how long a semaphore may be held before
  # its holder is presumed dead and the lock is recovered.
  shm: {mode: "0660", group: null, lock_timeout: 50ms}
  # control_socket stays at its default (/run/gatewayd/control.sock); the demo script passes its own.

buses:
  # One TCP connection per bus, shared by every unit id behind it. timeout is per request; after a failure
  # the daemon reconnects with exponential backoff and jitter between backoff.min and backoff.max.
  plc: {kind: modbus_tcp, host: 127.0.0.1, port: 1502, timeout: 500ms, backoff: {min: 100ms, max: 5s}}
  arm: {kind: modbus_tcp, host: 127.0.0.1, port: 1503, timeout: 500ms, backoff: {min: 100ms, max: 5s}}
  # An RS-485 line (Modbus RTU) with two I/O modules on it. On the robot `device` is the UART, e.g. /dev/ttyS4;
  # the demo's simulator puts a pseudo-terminal behind this path. Devices on one line take turns, earliest
  # deadline first; `gatewayctl status` shows the line's utilisation, and `validate` warns when the polls below
  # could not fit at this baud rate.
  rs485: {kind: modbus_rtu, device: /tmp/gatewayd-demo/rs485, baudrate: 115200, parity: N, stopbits: 1, timeout: 200ms}
  # The wheel drives: CiA 402 servos on CANopen, gatewayd the NMT master sending its heartbeat every 100ms (each
  # drive watches it and stops by itself if gatewayd dies). On the robot: interface socketcan, channel can0; the
  # demo's drive simulator (python -m tools.sim.cia402) is a USB-CAN adapter speaking slcan on this pty.
  can0: {kind: canopen, interface: slcan, channel: /tmp/gatewayd-demo/can0, bitrate: 1000000, heartbeat: 100ms}
  # The battery's BMS on a plain UART (JBD protocol, 9600 8N1). On the robot e.g. /dev/ttyS1 or a USB adapter's
  # /dev/serial/by-id/... path; the demo's `python -m tools.sim.bms` puts a pseudo-terminal behind this path.
  bms_uart: {kind: serial, device: /tmp/gatewayd-demo/bms, baudrate: 9600}

devices:
  # -- The battery: a 16-cell LiFePO4 pack behind a JBD BMS (docs/devices/bms.md). ------------------------
  # gatewayd builds the segment bms_state itself (sensor_msgs/BatteryState plus cells, protections, FETs,
  # balancing, the over-current alarm and the energy used); `gatewayctl dump bms` shows it as a table.
  bms:
    bus: bms_uart
    protocol: jbd
    poll: 1s
    cells: 16
    temperatures: 3
    segment: bms_state
    overcurrent: 60        # A
    technology: life

  # -- The conveyor PLC: part sensors, belt drive, motor temperature, the packing handshake. -------------
  conveyor:
    bus: plc
    unit_id: 1
    poll: 100ms
    segments:
      # Device -> ROS. One shm segment and semaphore called conveyor_state, also the ROS topic name.
      conveyor_state:
        direction: to_ros
        fields:
          part_present:   {type: BOOL,  from: {coil: 0}}
          belt_speed:     {type: REAL,  from: {holding: 10, encoding: float32, word_order: big}, unit: m/s}
          parts_count:    {type: UDINT, from: {input: 4, encoding: uint32}}
          temperature:    {type: LREAL, from: {holding: 20, encoding: int16}, scale: 0.1, offset: -40, unit: degC}
          label:          {type: "STRING[16]", from: {holding: 30, count: 8}}
      # ROS -> device. With a deadman, a writer that stops advancing the writer sequence for 500 ms gets the
      # safe values written: the belt stops. packing_done is a pulse (once): written when ROS changes it,
      # never replayed after a reconnect, so a handshake is never repeated by the gateway.
      conveyor_cmd:
        direction: to_device
        deadman: 500ms
        fields:
          packing_done:   {type: BOOL, to: {coil: 5}, once: true, safe: false}
          speed_setpoint: {type: REAL, to: {holding: 40, encoding: float32}, min: 0, max: 2.5, on_range: clamp, safe: 0}

  # -- The HC10 arm, through the simulator's own register map (not Yaskawa's: see docs/devices/hc10.md). ---
  hc10:
    bus: arm
    unit_id: 1
    poll: 50ms
    segments:
      # Device -> ROS: joint state and the controller status, one read of input registers 0..28.
      hc10_state:
        direction: to_ros
        fields:
          joints:         {type: "ARRAY[0..5] OF REAL", from: {input: 0, encoding: float32}, unit: rad}
          velocities:     {type: "ARRAY[0..5] OF REAL", from: {input: 12, encoding: float32}, unit: rad/s}
          status_word:    {type: UINT, from: {input: 24, encoding: uint16}}
          servo_on:       {type: BOOL, from: {input: 24, bit: 0}}
          running:        {type: BOOL, from: {input: 24, bit: 1}}
          alarm:          {type: BOOL, from: {input: 24, bit: 2}}
          estop:          {type: BOOL, from: {input: 24, bit: 3}}
          in_position:    {type: BOOL, from: {input: 24, bit: 4}}
          remote:         {type: BOOL, from: {input: 24, bit: 5}}
          hold:           {type: BOOL, from: {input: 24, bit: 6}}
          alarm_code:     {type: UINT, from: {input: 25, encoding: uint16}}
          job:            {type: UINT, from: {input: 26, encoding: uint16}}
          speed_override: {type: UINT, from: {input: 27, encoding: uint16}, unit: "%"}
          heartbeat:      {type: UINT, from: {input: 28, encoding: uint16}}
      # ROS -> device. What is safe for an arm when its commander goes quiet or the gateway stops:
      # - hold: true and speed_override: 0 bring the arm to a controlled stop on its path and keep it there;
      # - servo_on has NO safe value: switching servos off mid-motion drops the brakes in (an abrupt,
      #   uncontrolled stop) and is the robot controller's and its safety functions' call, not the gateway's;
      # - start_job/alarm_reset are edges (once): the safe value false just takes the request back;
      # - job_number and target have no safe value: nothing moves while held with override 0.
      # After a deadman or a reconnect, a ROS node must explicitly release hold and raise the override.
      hc10_cmd:
        direction: to_device
        deadman: 500ms
        fields:
          servo_on:       {type: BOOL, to: {holding: 100, encoding: uint16}}
          start_job:      {type: BOOL, to: {holding: 101, encoding: uint16}, once: true, safe: false}
          job_number:     {type: UINT, to: {holding: 102, encoding: uint16}, min: 0, max: 3, on_range: refuse}
          speed_override: {type: UINT, to: {holding: 103, encoding: uint16}, unit: "%", min: 0, max: 100, on_range: clamp, safe: 0}
          alarm_reset:    {type: BOOL, to: {holding: 104, encoding: uint16}, once: true, safe: false}
          hold:           {type: BOOL, to: {holding: 105, encoding: uint16}, safe: true}
          target:         {type: "ARRAY[0..5] OF REAL", to: {holding: 110, encoding: float32}, unit: rad, min: -3.14, max: 3.14, on_range: refuse}

  # -- Two modules on the RS-485 line, each from a shipped device profile (gatewayctl profiles; docs/profiles.md).
  # The profile brings the segments (io1_io_state/io1_io_cmd, zones_zone_state/zones_zone_request via `prefix`),
  # the module's communication watchdog (written at startup and after every loss of contact, so the outputs drop
  # if gatewayd dies), safe values and a deadman. `gatewayctl validate --expand` shows the expanded map.
  io1:   {bus: rs485, unit_id: 3, profile: modbus_io_8di8do, poll: 50ms, prefix: io1_}
  # Requests a laser-scanner field set. NOT a safety function: the scanner and the safety controller enforce
  # safety; this only asks for a field, and falls back to the largest when ROS goes quiet.
  zones: {bus: rs485, unit_id: 4, profile: safety_zone_selector, prefix: zones_}

  # -- The wheels: two CiA 402 drives (nodes 2 and 3) as one differential drive (docs/devices/canopen.md). --
  # Three segments: wheel_cmd (ROS -> drives: linear/angular velocity, guarded by the deadman: zero velocity and
  # quick stop when the writer goes quiet), wheel_ctl (enable, disable, quick_stop, fault_reset: pulses) and
  # wheel_state (velocities, positions, CiA 402 states, faults). The right drive is mounted mirrored: `invert`
  # hides that from ROS in both directions. Motion is never enabled, or a fault reset, without a wheel_ctl command.
  wheels:
    bus: can0
    profile: diff_drive
    drives: {left: {node: 2}, right: {node: 3, invert: true}}
    wheel_radius: 0.1      # m
    track_width: 0.5       # m
    gear_ratio: 20
    encoder_cpr: 4096
    deadman: 200ms
